"""Fundamental-matrix items: the dataset shared by KITTI, FlyingThings3D and the planar scenes.

Every item is two views resized to ``image_size`` x ``image_size`` (non-uniformly: aspect ratios change) and
cropped to ``crop_size`` with the *same* window in both images (random for training, centred for evaluation).
Its GT F is the source F mapped by exactly that transform, F' = A2⁻ᵀ F A1⁻¹ with A_i = crop @ resize_i (the maps
and their closed forms are in :mod:`geo_transfer.geometry.image_transforms` and
:mod:`geo_transfer.geometry.fundamental`), and normalized (:func:`~geo_transfer.geometry.fundamental.normalize_fundamental`). Items:

- ``img1``, ``img2``: ``(3, crop, crop)`` float32, normalized with the data module's mean/std;
- ``F``: ``(3, 3)`` float32, x2ᵀ F x1 = 0 in pixels of the two crops, unit Frobenius norm, fixed sign;
- ``pts1``, ``pts2``: ``(N, 2)`` float32 correspondences in pixels of the crops (those that fall outside either
  crop are dropped; N may differ between items, :func:`~geo_transfer.data.pairs.base.collate_pairs` pads them);
- ``meta``: ``sequence``, ``frame1``, ``frame2``, ``camera1``, ``camera2``, ``crop_xy`` (top-left of the crop in
  the ``image_size`` images) and ``index``;
- ``K1``, ``K2``: ``(3, 3)`` float32 intrinsics in pixels of the two crops, A_i K_i (upper triangular, fx ≠ fy
  after the non-uniform resize), so that F ∝ K2⁻ᵀ [t]× R K1⁻¹;
- ``R``, ``t``: ``(3, 3)``, ``(3,)`` float32 GT relative pose from the dataset's cameras, X2 = R X1 + t (t in
  world units), for the pose metrics (:mod:`~geo_transfer.geometry.pose`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from geo_transfer.data.pairs.base import crop_origin, eval_crop_rng, item_rng, pass_seed
from geo_transfer.data.pairs.correspondences import Points
from geo_transfer.data.pairs.device_augment import (
    BATCH_KEY,
    FundamentalDeviceAugment,
    ViewsFile,
    check_augment_on,
    jitter_params,
    source_tensor,
)
from geo_transfer.data.pairs.images import Jitter, to_tensor
from geo_transfer.geometry.fundamental import (
    normalize_fundamental,
    normalize_fundamental_array,
    transform_fundamental,
    transform_fundamental_axis_aligned,
)
from geo_transfer.geometry.image_transforms import map_points, points_in_crop, resize_crop_map


@dataclass(frozen=True, eq=False)
class PairRecord:
    """One item of a :class:`FundamentalPairDataset`.

    Attributes:
        index1, index2: rows of the dataset's image array holding the two views.
        F: ``(3, 3)`` float64 F in pixels of the *source* images (before the resize), x2ᵀ F x1 = 0.
        wh1, wh2: ``(W, H)`` of the source images; the array rows are these resized to ``S`` x ``S``.
        meta: copied into the item's ``meta``.
        K1, K2, R, t: the pair's cameras (:class:`~geo_transfer.data.pairs.view_pairs.ViewPair`'s, in pixels of the source images), from which the
            item's crop intrinsics and GT relative pose are given; ``None`` when unknown (the item then has none).
    """

    index1: int
    index2: int
    F: np.ndarray
    wh1: tuple[int, int]
    wh2: tuple[int, int]
    meta: dict[str, Any] = field(default_factory=dict)
    K1: np.ndarray | None = None
    K2: np.ndarray | None = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None


def pair_maps(record: PairRecord, size: int, x0: int, y0: int) -> tuple[np.ndarray, np.ndarray]:
    """``(3, 3)`` float64 pixel maps A1, A2 from the record's source images to the crop at ``(x0, y0)`` of their
    ``size`` resize (:func:`~geo_transfer.geometry.image_transforms.resize_crop_map` of each view)."""
    return resize_crop_map(record.wh1, size, x0, y0), resize_crop_map(record.wh2, size, x0, y0)


def crop_fundamental(record: PairRecord, A1: np.ndarray, A2: np.ndarray) -> Tensor:
    """``(3, 3)`` float32 normalized F of the crops, A2⁻ᵀ F A1⁻¹ for the maps of :func:`pair_maps`
    (:func:`~geo_transfer.geometry.fundamental.transform_fundamental_axis_aligned`), normalized as
    :func:`~geo_transfer.geometry.fundamental.normalize_fundamental` with ``strict=True``."""
    F = transform_fundamental_axis_aligned(record.F, A1, A2)
    return torch.from_numpy(normalize_fundamental_array(F).astype(np.float32))


def pair_cameras(record: PairRecord, A1: np.ndarray, A2: np.ndarray) -> dict[str, Tensor]:
    """``K1``, ``K2`` (the record's intrinsics mapped by the pixel maps ``A1``, ``A2``), ``R``, ``t``; float32.

    Empty when the record carries no cameras. A pixel map acts on projections, A K [R | t] X, so the crop's
    intrinsics are A K; the relative pose does not change with a resize or crop.
    """
    if record.K1 is None:
        return {}
    f64 = partial(np.asarray, dtype=np.float64)
    f32 = lambda a: torch.from_numpy(np.array(a, dtype=np.float32))  # noqa: E731  (a copy: items own their arrays)
    return {
        "K1": f32(A1 @ f64(record.K1)),
        "K2": f32(A2 @ f64(record.K2)),
        "R": f32(f64(record.R)),
        "t": f32(f64(record.t).reshape(3)),
    }


class FundamentalPairDataset(Dataset):
    """Pairs of views with their GT F and correspondences, cropped as described in the module docstring.

    Args:
        images: ``(M, S, S, 3)`` uint8 views resized to ``S`` = ``image_size`` (may be memory-mapped).
        records: one :class:`PairRecord` per item.
        points: per item, full-resolution ``(pts1, pts2)`` (``(N, 2)`` pixels of the source images); a list, or
            anything indexable such as :class:`~geo_transfer.data.pairs.correspondences.LiveCorrespondences`.
        train: training items take a random crop (if ``random_crop``) drawn with :func:`item_rng`; else centred.
        random_crop: crop mode of training items (``data.crop: random``); evaluation is always centred.
        crop_size: side of the network input (224).
        mean, std: backbone normalization.
        eval_seed: seed of evaluation items (only used by random choices; crops of evaluation items are centred).
        jitter: photometric augmentation of training items (each view independently), and of evaluation items
            too with ``eval_jitter`` (seeded by ``(eval_seed, index)``). It changes pixel values only, so ``F`` and
            the points are those of the crop.
        eval_jitter: jitter evaluation items as training ones (the authors'; ``data.eval_jitter``).
        crop_seed: evaluation crops: ``None`` centred, a seed for seeded random crops (``data.eval_crop=random``).
        eval_redraw: ``all``: an evaluation item's jitter is drawn again for each crop seed (each test pass), as
            its crop is (the authors'); ``crop``: it stays the item's own (``data.eval_redraw``).
        augment_on: ``worker`` crops and jitters each training item here; ``device`` returns instead of
            ``img1``/``img2`` the rows of the two views ``views`` ``(2,)`` and the crop's corner ``crop_xy``
            ``(2,)`` when ``images`` is a memory-mapped file (the image cache's; the renderer reads the windows
            from it, :class:`~geo_transfer.data.pairs.device_augment.ViewsFile`), else the crop windows of the
            two uint8 views ``src1``, ``src2`` ``(crop, crop, 3)`` and ``crop_xy`` zero (the origin of the crop in
            those windows; ``meta`` has the crop's), and the
            jitter draws ``jitter`` ``(2, 3)``, drawn in the same order, rendered batched on the training device
            by :class:`geo_transfer.data.pairs.device_augment.FundamentalDeviceAugment` (every other key, the geometry,
            is computed here on both paths; evaluation items are always rendered here).
    """

    def __init__(
        self,
        images: np.ndarray,
        records: Sequence[PairRecord],
        points: Sequence[Points],
        *,
        train: bool,
        random_crop: bool = True,
        crop_size: int = 224,
        mean: Sequence[float] = (0.485, 0.456, 0.406),
        std: Sequence[float] = (0.229, 0.224, 0.225),
        eval_seed: int = 1234,
        jitter: Jitter | None = None,
        augment_on: str = "worker",
        eval_jitter: bool = False,
        crop_seed: int | None = None,
        eval_redraw: str = "crop",
    ) -> None:
        self.augment_on = check_augment_on(augment_on)
        if len(records) != len(points):
            raise ValueError(f"{len(records)} pair records but {len(points)} point sets")
        if images.ndim != 4 or images.shape[1] != images.shape[2] or images.shape[3] != 3:
            raise ValueError(f"images must be (M, S, S, 3), got shape {images.shape}")
        self.images, self.records, self.points = images, list(records), points
        self.size = images.shape[1]
        self.train, self.random_crop, self.crop_size = train, random_crop, crop_size
        self.mean, self.std, self.eval_seed = tuple(mean), tuple(std), eval_seed
        self.jitter, self.eval_jitter = jitter, eval_jitter
        views = ViewsFile.of(images) if self.augment_on == "device" else None
        self.device_augment = FundamentalDeviceAugment(crop_size, self.mean, self.std,
                                                       jitter.blur_kernel if jitter else None, jitter is not None,
                                                       views)
        crop_origin(self.size, crop_size, None)  # rejects crop_size > image_size now rather than in a worker
        self.crop_seed = crop_seed  # evaluation: None = centre crops; a seed = seeded random crops
        self.eval_redraw = eval_redraw  # all: an evaluation item's jitter drawn again for each crop seed (test pass)

    def __len__(self) -> int:
        return len(self.records)

    def crop_xy(self, i: int, rng: np.random.Generator | None = None) -> tuple[int, int]:
        """Top-left corner of item ``i``'s crop in the ``S`` x ``S`` images (``rng``: a training item's generator)."""
        if self.train:
            if rng is None:
                rng = item_rng(True, self.eval_seed, i)
            return crop_origin(self.size, self.crop_size, rng if self.random_crop else None)
        return crop_origin(self.size, self.crop_size, eval_crop_rng(self.crop_seed, i))

    def __getitem__(self, i: int) -> dict[str, Any]:
        return self.item(i)

    def item(self, i: int, images: bool = True) -> dict[str, Any]:
        """Item ``i``; without its images (``images=False``: no image read) for a run on stored maps."""
        rec = self.records[i]
        jittered = self.jitter is not None and (self.train or self.eval_jitter)
        rng = item_rng(True, self.eval_seed, i) if self.train else (
            item_rng(False, self.eval_seed, i, pass_seed(self.eval_redraw, self.crop_seed)) if jittered else None)
        x0, y0 = self.crop_xy(i, rng)
        A1, A2 = pair_maps(rec, self.size, x0, y0)
        F = crop_fundamental(rec, A1, A2)
        c = self.crop_size
        window = (slice(y0, y0 + c), slice(x0, x0 + c))
        if not images:
            pixels = {}
        elif self.train and self.augment_on == "device":
            # The same draws, in the same order, as the rendering below: both paths see one set of parameters.
            # Views in a file travel as their rows and the crop's corner, and the renderer reads the windows
            # where the batch lands (a loader worker's rate was bound by the 301 KB of pixels a pair it sent);
            # views in memory as their crop windows, which the renderer crops at (0, 0), the identity.
            if self.device_augment.views is not None:
                pixels = {"views": torch.from_numpy(np.array([rec.index1, rec.index2], dtype=np.int64)),
                          "crop_xy": torch.from_numpy(np.array([x0, y0], dtype=np.int64))}
            else:
                pixels = {"src1": source_tensor(self.images[rec.index1][window]),
                          "src2": source_tensor(self.images[rec.index2][window]),
                          "crop_xy": torch.zeros(2, dtype=torch.int64)}
            pixels.update({"jitter": jitter_params(self.jitter, rng), BATCH_KEY: self.device_augment})
        else:
            img1, img2 = np.asarray(self.images[rec.index1][window]), np.asarray(self.images[rec.index2][window])
            if jittered:
                img1, img2 = self.jitter(img1, rng), self.jitter(img2, rng)
            pixels = {"img1": to_tensor(img1, self.mean, self.std), "img2": to_tensor(img2, self.mean, self.std)}
        src1, src2 = self.points[i]
        pts1, pts2 = map_points(A1, src1), map_points(A2, src2)
        keep = points_in_crop(pts1, pts2, c)
        item = {
            **pixels,
            "F": F,
            "pts1": torch.from_numpy(pts1[keep].astype(np.float32)),
            "pts2": torch.from_numpy(pts2[keep].astype(np.float32)),
            "meta": {**rec.meta, "crop_xy": (x0, y0), "index": i},
        }
        item.update(pair_cameras(rec, A1, A2))
        return item

    def fundamental_matrices(self) -> Tensor:
        """``(len, 3, 3)`` float32: every item's normalized GT F under the centre crop, without decoding images."""
        if not self.records:
            return torch.zeros(0, 3, 3)
        x0, y0 = crop_origin(self.size, self.crop_size, None)
        maps = [pair_maps(r, self.size, x0, y0) for r in self.records]
        A1 = torch.from_numpy(np.stack([a for a, _ in maps]))
        A2 = torch.from_numpy(np.stack([b for _, b in maps]))
        F = torch.from_numpy(np.stack([r.F for r in self.records]))
        return normalize_fundamental(transform_fundamental(F, A1, A2)).float()
