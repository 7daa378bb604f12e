"""Baselines: the constant F, the GT floor and SIFT + RANSAC, scored like the model."""

import numpy as np
import pytest
import torch

from geo_transfer.baselines import score_baselines
from geo_transfer.baselines.sift_ransac import estimate_fundamental
from geo_transfer.baselines.simple import mean_fundamental
from geo_transfer.geometry.epipolar import symmetric_epipolar_distance
from geo_transfer.geometry.fundamental import normalize_fundamental
from geo_transfer.models.tasks import FundamentalTask


def test_mean_fundamental_aligns_signs():
    rng = np.random.default_rng(0)
    F = normalize_fundamental(torch.tensor(rng.normal(size=(3, 3))))
    noisy = F + 0.01 * torch.tensor(rng.normal(size=(6, 3, 3)))
    signs = torch.tensor([1, -1, 1, -1, -1, 1.0], dtype=F.dtype)[:, None, None]
    mean = mean_fundamental(noisy * signs)  # raw sign flips must not cancel out
    assert torch.allclose(mean, F, atol=0.02)


def test_baselines_on_planar_scenes(planar_dm):
    task = FundamentalTask()
    out = score_baselines(task, planar_dm, ["constant", "gt", "sift_ransac"])
    assert out["gt"]["sed"] < 1e-6  # correspondences are exact by construction
    # Real images, real SIFT: a few px^2 at most, far below a constant F for varying camera motion.
    assert out["sift_ransac"]["sed"] < 0.1 * out["constant"]["sed"]
    assert out["sift_ransac"]["failed_pairs"] == 0


def test_estimate_fundamental_agrees_with_gt_points(planar_dm):
    it = planar_dm.test_set[0]
    from geo_transfer.data.pairs.images import to_uint8

    a = to_uint8(it["img1"], planar_dm.mean, planar_dm.std)
    b = to_uint8(it["img2"], planar_dm.mean, planar_dm.std)
    F = normalize_fundamental(torch.from_numpy(estimate_fundamental(a, b)))
    sed = symmetric_epipolar_distance(F, it["pts1"].double(), it["pts2"].double())
    assert float(sed) < 5.0
    assert estimate_fundamental(np.zeros((224, 224), np.uint8), np.zeros((224, 224), np.uint8)) is None


@pytest.mark.realdata
@pytest.mark.parametrize("pairing", ["stereo", "sequential"])
def test_baselines_on_the_kitti_slice(shared_data, tmp_path, pairing):
    from geo_transfer.data.kitti.kitti_datamodule import KittiDataModule

    dm = KittiDataModule(root=str(shared_data / "kitti_odometry"), train_sequences=["01"], val_sequences=["01"],
                         test_sequences=["01"], frame_range=[0, 21], pairing=pairing, n_splits=1, num_workers=0,
                         batch_size=8, cache_dir=str(tmp_path))
    dm.setup()
    out = score_baselines(FundamentalTask(), dm, ["constant", "gt", "sift_ransac", "sift_ransac_full"])
    # GT points were kept for SED < 0.01 at the 256 scale: the floor is tiny.
    assert out["gt"]["sed"] < 0.02
    for name in ("sift_ransac", "sift_ransac_full"):
        assert 0 < out[name]["sed"] < 50 and out[name]["failed_pairs"] == 0, (name, out[name])
    # Full-resolution matching sees more texture than the 224x224 crops.
    assert out["sift_ransac_full"]["sed"] < out["sift_ransac"]["sed"] * 1.5
    if pairing == "stereo":  # one F for every stereo pair: the constant predictor is at the floor
        assert out["constant"]["sed"] < 0.02
