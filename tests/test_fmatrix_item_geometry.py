"""An F item's geometry (F, points, mask, K, R, t of the crop) against the plain torch composition of the geometry
functions: crop @ resize maps, ``transform_fundamental`` + ``normalize_fundamental``, ``transform_points``.

The dataset computes the same maps in closed form in numpy (cheap enough for a loader worker); the points and the
points kept are the same float64 numbers, so they match exactly; F and K match up to float32 rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geo_transfer.data.pairs.fmatrix_dataset import FundamentalPairDataset
from geo_transfer.geometry.fundamental import (
    normalize_fundamental,
    normalize_fundamental_array,
    transform_fundamental,
)
from geo_transfer.geometry.image_transforms import crop_matrix, resize_matrix, transform_points

EPS32 = float(torch.finfo(torch.float32).eps)


def reference_item(ds: FundamentalPairDataset, i: int, x0: int, y0: int) -> dict[str, torch.Tensor]:
    """Item ``i``'s geometry for the crop at ``(x0, y0)``, composed from the geometry functions in float64 torch."""
    rec, size, c = ds.records[i], ds.size, ds.crop_size
    crop = crop_matrix(x0, y0, dtype=torch.float64)
    A1 = crop @ resize_matrix(rec.wh1, (size, size), dtype=torch.float64)
    A2 = crop @ resize_matrix(rec.wh2, (size, size), dtype=torch.float64)
    F = normalize_fundamental(transform_fundamental(torch.from_numpy(np.asarray(rec.F, np.float64)), A1, A2),
                              strict=True)
    src1, src2 = ds.points[i]
    pts1 = transform_points(A1, torch.as_tensor(np.asarray(src1), dtype=torch.float64).reshape(-1, 2))
    pts2 = transform_points(A2, torch.as_tensor(np.asarray(src2), dtype=torch.float64).reshape(-1, 2))
    inside = lambda p: ((p >= -0.5) & (p <= c - 0.5)).all(dim=-1)  # noqa: E731
    keep = inside(pts1) & inside(pts2)
    out = {"F": F.float(), "pts1": pts1[keep].float(), "pts2": pts2[keep].float(), "n_src": len(pts1)}
    if rec.K1 is not None:
        f64 = lambda a: torch.as_tensor(a, dtype=torch.float64)  # noqa: E731
        out |= {"K1": (A1 @ f64(rec.K1)).float(), "K2": (A2 @ f64(rec.K2)).float(), "R": f64(rec.R).float(),
                "t": f64(rec.t).reshape(3).float()}
    return out


def assert_items_match_reference(ds: FundamentalPairDataset, passes: int) -> set[tuple[int, int]]:
    """Every item ``passes`` times (a training set draws a new crop each time); returns the crops seen."""
    exact = dict(rtol=0.0, atol=0.0)
    crops = set()
    for _ in range(passes):
        for i in range(len(ds)):
            item = ds[i]
            x0, y0 = item["meta"]["crop_xy"]
            crops.add((x0, y0))
            ref = reference_item(ds, i, x0, y0)
            torch.testing.assert_close(item["F"], ref["F"], rtol=0.0, atol=EPS32)  # unit norm: float32 rounding
            torch.testing.assert_close(item["pts1"], ref["pts1"], **exact)  # the same mask, the same numbers
            torch.testing.assert_close(item["pts2"], ref["pts2"], **exact)
            assert 0 < len(ref["pts1"]) <= ref["n_src"]
            assert ("K1" in item) == ("K1" in ref)
            if "K1" in ref:
                for k in ("K1", "K2"):  # pixels: float32 rounding relative to the entry
                    torch.testing.assert_close(item[k], ref[k], rtol=EPS32, atol=0.0)
                torch.testing.assert_close(item["R"], ref["R"], **exact)
                torch.testing.assert_close(item["t"], ref["t"], **exact)
    return crops


def test_planar_items_match_the_reference(planar_dm):
    torch.manual_seed(0)  # training items read directly draw their generator from torch's
    crops = assert_items_match_reference(planar_dm.train_set, passes=3)
    assert len(crops) > 20  # random crops: many origins, not one
    assert assert_items_match_reference(planar_dm.val_set, passes=1) == {(16, 16)}  # centred, 256 -> 224


def test_planar_items_outside_the_crop_are_dropped(planar_dm):
    """A crop in the corner keeps fewer points than the whole set: the mask is exercised, not all-true."""
    ds = planar_dm.val_set
    ds.crop_seed = 3  # seeded random crops, as test-time crop passes use
    try:
        assert_items_match_reference(ds, passes=1)
        item, ref = ds[0], reference_item(ds, 0, *ds[0]["meta"]["crop_xy"])
        assert len(item["pts1"]) < ref["n_src"]
    finally:
        ds.crop_seed = None


@pytest.mark.realdata
def test_kitti_items_match_the_reference(shared_data, tmp_path):
    """The real slice: 1241x376 views resized to 256 (non-uniform), SIFT points, calibrated cameras."""
    from geo_transfer.data.kitti.kitti_datamodule import KittiDataModule

    dm = KittiDataModule(root=str(shared_data / "kitti_odometry"), train_sequences=["01"], val_sequences=["01"],
                         test_sequences=["01"], frame_range=[0, 12], n_splits=1, val_size=2, test_size=2,
                         batch_size=4, num_workers=0, cache_dir=str(tmp_path))
    dm.setup()
    assert dm.train_set.records[0].wh1 != (dm.train_set.size, dm.train_set.size)
    torch.manual_seed(0)
    assert len(assert_items_match_reference(dm.train_set, passes=3)) > 5
    assert_items_match_reference(dm.val_set, passes=1)


def test_normalize_fundamental_array_matches_the_torch_normalization():
    g = torch.Generator().manual_seed(0)
    for F in [*torch.randn(20, 3, 3, generator=g, dtype=torch.float64) * 1e-4,
              torch.tensor([[0, 0, 0], [0, 0, -1.0], [0, 1, 0]], dtype=torch.float64) * -3]:
        got = normalize_fundamental_array(F.numpy())
        torch.testing.assert_close(torch.from_numpy(got), normalize_fundamental(F, strict=True), rtol=0, atol=1e-15)


def test_normalize_fundamental_array_rejects_a_zero_baseline():
    with pytest.raises(ValueError, match="zero baseline"):
        normalize_fundamental_array(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        normalize_fundamental_array(np.zeros((2, 3, 3)))
