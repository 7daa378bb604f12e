"""Planar two-view scenes (``data=sample task=fmatrix``): exact F, correspondences, crops, determinism, subsets."""

from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest
import torch

from geo_transfer.data.pairs.base import collate_pairs
from geo_transfer.data.pairs.images import to_uint8
from geo_transfer.data.planar.planar_scenes import PlanarSceneConfig
from geo_transfer.data.sample.planar_datamodule import PlanarDataModule
from geo_transfer.geometry.epipolar import symmetric_epipolar_error

POOLS = {"train_scenes": 16, "val_scenes": 6, "test_scenes": 6}
KEYS = {"img1", "img2", "F", "pts1", "pts2", "meta", "K1", "K2", "R", "t"}
MEAN, STD = (0.5, 0.5, 0.5), (0.25, 0.25, 0.25)


def planar_dm(cache_dir=None, **overrides) -> PlanarDataModule:
    kwargs = dict(train_photos=["astronaut", "camera", "brick", "rocket"], val_photos=["clock"],
                  test_photos=["coffee"], n=None, split=0, n_splits=2, scene=dict(POOLS), cache_dir=cache_dir,
                  num_workers=0, batch_size=4, mean=MEAN, std=STD)
    kwargs.update(overrides)
    dm = PlanarDataModule(**kwargs)
    dm.setup()
    return dm


@pytest.fixture(scope="module")
def dm():
    return planar_dm()


def test_items_have_the_keys_of_the_real_datasets(dm):
    item = dm.train_set[0]
    assert set(item) == KEYS
    assert item["img1"].shape == item["img2"].shape == (3, 224, 224)
    assert item["F"].shape == (3, 3) and item["F"].dtype == torch.float32
    assert item["pts1"].dtype == torch.float32 and item["pts1"].shape == item["pts2"].shape
    assert {"sequence", "frame1", "frame2", "camera1", "camera2", "crop_xy"} <= set(item["meta"])
    assert torch.linalg.matrix_norm(item["F"]).item() == pytest.approx(1.0, abs=1e-6)
    assert (len(dm.train_set), len(dm.val_set), len(dm.test_set)) == (8, 6, 6)


def test_gt_points_lie_on_their_epipolar_lines(dm):
    for ds in (dm.train_set, dm.val_set):
        for i in range(len(ds)):
            item = ds[i]
            assert len(item["pts1"]) > 100
            sed = symmetric_epipolar_error(item["F"].double(), item["pts1"].double(), item["pts2"].double())
            assert sed.max().item() < 1e-6  # px² in the 224 crops: exact up to float32 rounding
            inside = lambda p: ((p >= -0.5) & (p <= 223.5)).all()  # noqa: E731
            assert inside(item["pts1"]) and inside(item["pts2"])


def test_eight_point_on_the_correspondences_recovers_the_gt_f(dm):
    for i in range(len(dm.val_set)):
        item = dm.val_set[i]
        F8, _ = cv2.findFundamentalMat(item["pts1"].double().numpy(), item["pts2"].double().numpy(), cv2.FM_8POINT)
        gt = item["F"].double().numpy()
        cos = abs((F8 * gt).sum()) / (np.linalg.norm(F8) * np.linalg.norm(gt))
        assert cos > 0.999


def test_f_varies_across_scenes(dm):
    Fs = torch.cat([dm.train_set.fundamental_matrices(), dm.val_set.fundamental_matrices()]).double()
    for a, b in itertools.combinations(range(len(Fs)), 2):
        # distance up to sign (normalize_fundamental fixes the sign, but compare safely)
        d = min(torch.linalg.matrix_norm(Fs[a] - Fs[b]), torch.linalg.matrix_norm(Fs[a] + Fs[b]))
        assert d > 0.05


def test_items_are_consistent_crops_of_the_rendered_views(dm):
    ds = dm.train_set
    for i in range(4):
        item = ds[i]
        x0, y0 = item["meta"]["crop_xy"]
        rec = ds.records[i]
        np.testing.assert_array_equal(to_uint8(item["img1"], MEAN, STD), ds.images[rec.index1][y0 : y0 + 224, x0 : x0 + 224])
        np.testing.assert_array_equal(to_uint8(item["img2"], MEAN, STD), ds.images[rec.index2][y0 : y0 + 224, x0 : x0 + 224])
        # the crop moved the points by (x0, y0) from the full views
        full1 = torch.as_tensor(ds.points[i][0], dtype=torch.float64)
        shifted = full1 - torch.tensor([x0, y0], dtype=torch.float64)
        assert torch.isclose(shifted[:, None, :], item["pts1"][None].double(), atol=1e-4).all(-1).any(0).all()
    # photometric check: a correspondence sees the same texture point in both views
    item = dm.val_set[0]
    img1, img2 = to_uint8(item["img1"], MEAN, STD).astype(float), to_uint8(item["img2"], MEAN, STD).astype(float)
    at = lambda img, p: img[np.rint(p[:, 1]).astype(int).clip(0, 223), np.rint(p[:, 0]).astype(int).clip(0, 223)]  # noqa: E731
    p1, p2 = item["pts1"].numpy(), item["pts2"].numpy()
    same = np.median(np.abs(at(img1, p1) - at(img2, p2)))
    shuffled = np.median(np.abs(at(img1, p1) - at(img2, np.random.default_rng(0).permutation(p2))))
    assert same < 0.3 * shuffled


def test_eval_items_are_deterministic_train_crops_random(dm):
    other = planar_dm()
    for ds_a, ds_b in ((dm.val_set, other.val_set), (dm.test_set, other.test_set)):
        for i in range(len(ds_a)):
            a, b = ds_a[i], ds_b[i]
            assert a["meta"] == b["meta"] and a["meta"]["crop_xy"] == (16, 16)
            torch.testing.assert_close(a["F"], b["F"], rtol=0, atol=0)
            torch.testing.assert_close(a["pts1"], b["pts1"], rtol=0, atol=0)
            torch.testing.assert_close(a["img2"], b["img2"], rtol=0, atol=0)
    torch.manual_seed(0)
    crops = {dm.train_set[0]["meta"]["crop_xy"] for _ in range(8)}
    assert len(crops) > 1
    torch.testing.assert_close(dm.val_set.fundamental_matrices(), torch.stack([dm.val_set[i]["F"] for i in range(6)]))


def test_few_shot_subsets_nested_and_disjoint():
    def scenes(n, split):
        d = planar_dm(n=n, split=split)
        return [d.train_set.records[i].meta["frame1"] for i in range(len(d.train_set))]

    small, large = scenes(3, 0), scenes(6, 0)
    assert small == large[:3]
    assert not set(scenes(None, 0)) & set(scenes(None, 1))
    assert sorted(scenes(None, 0) + scenes(None, 1)) == list(range(POOLS["train_scenes"]))
    # a scene is the same whichever subset it appears in
    a, b = planar_dm(n=3), planar_dm(n=6)
    torch.testing.assert_close(a.train_set.fundamental_matrices(), b.train_set.fundamental_matrices()[:3])


def test_collate_pairs(dm):
    items = [dm.val_set[i] for i in range(3)]
    batch = collate_pairs(items)
    n = [len(it["pts1"]) for it in items]
    assert batch["pts1"].shape == (3, max(n), 2) and batch["pts_mask"].sum(1).tolist() == n
    assert batch["F"].shape == (3, 3, 3) and batch["img1"].shape == (3, 3, 224, 224)
    sed = symmetric_epipolar_error(batch["F"].double(), batch["pts1"].double(), batch["pts2"].double())
    assert sed[batch["pts_mask"]].max() < 1e-6


def test_image_cache_and_config_errors(tmp_path):
    first = planar_dm(cache_dir=str(tmp_path), n=2)
    files = sorted(tmp_path.glob("sample-planar-*.npy"))
    assert len(files) == 3
    again = planar_dm(cache_dir=str(tmp_path), n=2)
    assert sorted(tmp_path.glob("sample-planar-*.npy")) == files
    torch.testing.assert_close(again.val_set[0]["img1"], first.val_set[0]["img1"])
    # another scene parameter renders (and caches) other views
    planar_dm(cache_dir=str(tmp_path), n=2, scene={**POOLS, "max_rotation_deg": 3.0})
    assert len(list(tmp_path.glob("sample-planar-*.npy"))) == 6
    with pytest.raises(ValueError, match=r"unknown keys \['n_plane'\]"):
        PlanarSceneConfig.from_dict({"n_plane": 3})
    with pytest.raises(ValueError, match="in front of the background"):
        PlanarSceneConfig.from_dict({"depth": [3, 12]})


def test_ranges_given_on_the_command_line_are_read_as_from_yaml():
    """``++data.scene.focal_px=[360,640]`` reaches the data module as a ListConfig inside the composed config."""
    from omegaconf import OmegaConf

    overrides = {"focal_px": [360, 640], "depth": [3.0, 6.0], "max_rotation_deg": 15.0}
    from_config = PlanarSceneConfig.from_dict(OmegaConf.create({"scene": overrides}).scene)
    assert from_config == PlanarSceneConfig.from_dict(overrides)
    assert from_config.focal_px == (360, 640) and from_config.key() == PlanarSceneConfig.from_dict(overrides).key()
