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


def _dataset(train=False, fixed=False):
    images = np.stack([resize(load_photo(n), 256) for n in ("astronaut", "coffee", "rocket")])
    return RigidPairDataset(images, np.arange(3), train=train, pairs_per_image=2, mean=(0, 0, 0), std=(1, 1, 1),
                            fixed=fixed)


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


def _textured_pair_set(jitter_views, outside="black", **kw):
    """Rigid pairs of one hand-made 256 x 256 image (a gradient with a bright square), jitter on."""
    from geo_transfer.data.pairs.images import Jitter

    y, x = np.mgrid[:256, :256]
    img = np.stack([(x // 2) % 256, (y // 2) % 256, (x + y) // 4], -1).astype(np.uint8)
    img[100:140, 90:150] = 230
    return RigidPairDataset(img[None], np.zeros(4, int), mean=(0, 0, 0), std=(1, 1, 1), outside=outside,
                            jitter=Jitter(brightness=0.3, contrast=0.3, blur_prob=1.0), jitter_views=jitter_views,
                            **kw)


@pytest.mark.parametrize("outside", ["black", "source"])
def test_shared_jitter_gives_both_views_one_draw(outside):
    # No rotation or shift: the second view is the first one's pixels, so one jitter draw makes them equal.
    kw = dict(train=True, max_angle_deg=0.0, max_shift_px=0.0)

    def views(it):
        return tuple(to_uint8(it[k], (0, 0, 0), (1, 1, 1)).astype(int) for k in ("img1", "img2"))

    torch.manual_seed(0)
    a, b = views(_textured_pair_set("shared", outside, **kw)[0])
    assert np.array_equal(a, b)
    torch.manual_seed(0)
    a, b = views(_textured_pair_set("independent", outside, **kw)[0])
    assert np.abs(a - b).mean() > 1.0  # two draws of contrast and brightness in [0.7, 1.3]


def test_shared_jitter_is_applied_before_the_warp():
    # The authors jitter the crop, then warp it: the second view is exactly the warp of the (jittered) first one,
    # black where the crop does not cover it.
    ds = _textured_pair_set("shared", eval_jitter=True, train=False)
    for i in range(len(ds)):
        it = ds[i]
        img1, img2 = (to_uint8(it[k], (0, 0, 0), (1, 1, 1)) for k in ("img1", "img2"))
        angle, shift = denormalize_rigid(it["target"].double(), 30, 32)
        M = rigid_matrix(angle, shift, image_center(224)).numpy()[:2]
        warped = cv2.warpAffine(img1, M, (224, 224), flags=cv2.INTER_LINEAR)
        assert np.abs(warped.astype(int) - img2.astype(int)).max() <= 1  # float32 normalization round trip


def test_shared_jitter_is_refused_on_the_device_path():
    from geo_transfer.errors import ConfigError

    with pytest.raises(ConfigError, match="jitter_views=shared"):
        _textured_pair_set("shared", train=True, augment_on="device")


@pytest.mark.parametrize("redraw", ["crop", "all"])
def test_a_new_test_pass_redraws_the_transform_only_under_eval_redraw_all(redraw):
    ds = _textured_pair_set("independent", train=False, eval_jitter=True, eval_redraw=redraw)
    passes = []
    for seed in (2000, 2001, 2000):
        ds.crop_seed = seed
        passes.append([ds[i] for i in range(len(ds))])

    def same(p, q, k):
        return all(torch.equal(a[k], b[k]) for a, b in zip(p, q, strict=True))

    assert same(passes[0], passes[2], "target") and same(passes[0], passes[2], "img2")  # a pass is reproducible
    assert [a["meta"]["crop_xy"] for a in passes[0]] != [b["meta"]["crop_xy"] for b in passes[1]]
    assert same(passes[0], passes[1], "target") == (redraw == "crop")


def test_fixed_training_pairs_are_the_same_at_every_epoch_and_differ_between_items():
    """data.fixed_train_pairs: a training item keeps its crop and transform across epochs (what model.cache_maps
    needs), where by default it draws new ones each epoch."""
    from geo_transfer.data.pairs.base import EpochItems

    fixed, fresh = _dataset(train=True, fixed=True), _dataset(train=True)
    n = len(fixed)
    epochs = [EpochItems(fixed, 0)[e * n] for e in (0, 1)]
    for key in ("img1", "img2", "target"):
        torch.testing.assert_close(epochs[0][key], epochs[1][key], rtol=0, atol=0)
    assert epochs[0]["meta"]["crop_xy"] == epochs[1]["meta"]["crop_xy"]
    assert not torch.equal(fixed[0]["target"], fixed[1]["target"])  # one transform per item, not one for all
    drawn = [EpochItems(fresh, 0)[e * n]["target"] for e in (0, 1)]
    assert not torch.equal(*drawn)
    assert not _dataset(train=False, fixed=True).fixed  # evaluation items are seeded already
