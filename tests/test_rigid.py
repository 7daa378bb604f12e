"""Rigid-transform conventions, checked against OpenCV and hand-derived cases."""

import cv2
import numpy as np
import pytest
import torch

from geo_transfer.data.pairs.images import resize, to_uint8
from geo_transfer.data.pairs.rigid_pairs import RigidPairDataset
from geo_transfer.data.sample.photos import load_photo
from geo_transfer.geometry.rigid import (
    angle_error_deg,
    denormalize_rigid,
    image_center,
    normalize_rigid,
    rigid_matrix,
)


@pytest.mark.parametrize("angle", [-30.0, -7.5, 0.0, 12.0, 30.0])
def test_rigid_matrix_matches_opencv(angle):
    c = image_center(224)
    t = torch.tensor([5.0, -17.0], dtype=torch.float64)
    M = rigid_matrix(torch.tensor(angle, dtype=torch.float64), t, c).numpy()
    ref = cv2.getRotationMatrix2D(c, angle, 1.0)
    ref[:, 2] += t.numpy()
    np.testing.assert_allclose(M[:2], ref, atol=1e-12)
    np.testing.assert_allclose(M[2], [0, 0, 1])


def test_positive_angle_is_counter_clockwise_as_displayed():
    # A point right of the centre moves up (smaller y) under +90 degrees; y points down.
    c = image_center(101)
    M = rigid_matrix(torch.tensor(90.0, dtype=torch.float64), torch.zeros(2, dtype=torch.float64), c)
    p = M @ torch.tensor([c[0] + 10, c[1], 1.0], dtype=torch.float64)
    np.testing.assert_allclose(p[:2].numpy(), [c[0], c[1] - 10], atol=1e-9)


def test_normalization_round_trip_and_angle_wrap():
    a, s = torch.tensor([30.0, -15.0]), torch.tensor([[32.0, -16.0], [0.0, 8.0]])
    p = normalize_rigid(a, s, 30, 32)
    assert p.abs().max() <= 1
    a2, s2 = denormalize_rigid(p, 30, 32)
    torch.testing.assert_close(a2, a)
    torch.testing.assert_close(s2, s)
    assert angle_error_deg(torch.tensor(179.0), torch.tensor(-179.0)) == pytest.approx(2.0)


def _dataset(train=False):
    images = np.stack([resize(load_photo(n), 256) for n in ("astronaut", "coffee", "rocket")])
    return RigidPairDataset(images, np.arange(3), train=train, pairs_per_image=2, mean=(0, 0, 0), std=(1, 1, 1))


def test_warping_the_original_by_the_target_reproduces_the_transformed_image():
    ds = _dataset()
    for i in range(len(ds)):
        it = ds[i]
        img1 = to_uint8(it["img1"], (0, 0, 0), (1, 1, 1))
        img2 = to_uint8(it["img2"], (0, 0, 0), (1, 1, 1))
        angle, shift = denormalize_rigid(it["target"].double(), 30, 32)
        M = rigid_matrix(angle, shift, image_center(224)).numpy()[:2]
        warped = cv2.warpAffine(img1, M, (224, 224), flags=cv2.INTER_LINEAR)
        # Compare where the warped crop has source content, away from its edge.
        valid = cv2.warpAffine(np.ones((224, 224), np.uint8), M, (224, 224), flags=cv2.INTER_NEAREST)
        valid = cv2.erode(valid, np.ones((5, 5), np.uint8)).astype(bool)
        assert valid.mean() > 0.3
        diff = np.abs(warped.astype(float) - img2.astype(float))[valid]
        assert diff.mean() < 1.0, (i, diff.mean())
        # The inverse check: a wrong sign of the angle does not reproduce it.
        M_wrong = rigid_matrix(-angle, shift, image_center(224)).numpy()[:2]
        wrong = cv2.warpAffine(img1, M_wrong, (224, 224))
        if abs(float(angle)) > 5:
            assert np.abs(wrong.astype(float) - img2.astype(float))[valid].mean() > 5 * max(diff.mean(), 0.5)


def test_eval_pairs_are_deterministic_and_train_pairs_are_fresh():
    ds = _dataset()
    a, b = ds[3], _dataset()[3]
    torch.testing.assert_close(a["img2"], b["img2"])
    torch.testing.assert_close(a["target"], b["target"])
    assert not torch.equal(ds[0]["target"], ds[1]["target"])  # two transforms of one source
    tr = _dataset(train=True)
    torch.manual_seed(0)
    t1 = tr[0]["target"]
    t2 = tr[0]["target"]
    assert not torch.equal(t1, t2)
    assert (t1.abs() <= 1).all()
