"""Rigid-transform pairs: an image crop and the same image rotated and shifted.

Sign conventions are those of :mod:`geo_transfer.geometry.rigid`: ``img2`` is ``img1`` rotated by
``angle`` degrees counter-clockwise (as displayed) about the crop centre, then shifted by
``(tx, ty)`` pixels, so ``cv2.warpAffine(img1, rigid_matrix(angle, t, c)[:2], (224, 224))``
reproduces ``img2`` wherever the source covers it.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from geo_transfer.data.pairs.base import (
    JITTER_VIEWS,
    PairDataModule,
    check_choice,
    crop_origin,
    eval_crop_rng,
    item_rng,
    pass_seed,
)
from geo_transfer.data.pairs.device_augment import (
    BATCH_KEY,
    RigidDeviceAugment,
    check_augment_on,
    jitter_params,
    source_tensor,
)
from geo_transfer.data.pairs.images import Jitter, build_image_array, to_tensor
from geo_transfer.data.pairs.subsets import random_parts, subset_indices
from geo_transfer.errors import ConfigError
from geo_transfer.geometry.rigid import image_center, normalize_rigid, rigid_matrix

OUTSIDE = ("source", "black")

log = logging.getLogger(__name__)


class RigidPairDataset(Dataset):
    """Pairs ``(original crop, rotated and shifted crop)`` from square source images.

    Args:
        images: ``(M, S, S, 3)`` uint8 source images (already resized to ``S``, e.g. 256).
        indices: which sources this dataset uses.
        train: random crop, fresh transform and jitter per access; else centre crop, seeded transform.
        fixed: training items only: one seeded crop and transform per item (seeded by ``eval_seed`` and its
            index, as an evaluation item), the same at every epoch: ``n`` training pairs, not ``n`` images with a
            new transform each epoch (``data.fixed_train_pairs``).
        pairs_per_image: evaluation pairs made from each source (different seeded transforms).
        crop_size: network input side (224).
        max_angle_deg, max_shift_px: angle ~ U[-max, max] degrees, tx, ty ~ U[-max, max] pixels.
        jitter: training augmentation; ``None`` disables it.
        mean, std: backbone normalization.
        eval_seed: seed of the deterministic evaluation pairs.
        names: identity of each source for ``meta``.
        outside: what the transformed crop shows where the transform brings in pixels from outside the
            original crop: ``source`` (the rest of the ``S`` x ``S`` source image, black only beyond it)
            or ``black`` (the original crop alone is warped, so every uncovered pixel is black).
        augment_on: ``worker`` renders each training pair here; ``device`` returns the uint8 source and
            the item's random parameters, rendered batched on the training device by
            :class:`geo_transfer.data.pairs.device_augment.RigidDeviceAugment` (evaluation items are always
            rendered here: they carry no jitter and are made once per pass).
        jitter_views: ``independent``: each view jittered with its own draw, after the warp; ``shared`` (the
            authors' ``CustomDataset``: one transform of the original, then ``TF.affine``): one draw jitters the
            crop, which ``outside=black`` then warps; with ``outside=source`` the draw jitters the whole source
            before the crop and the warp. Training items on ``augment_on=device`` need ``independent``.
        eval_redraw: ``all``: an evaluation item's angle, shift and jitter are drawn again for each crop seed
            (each test pass), as its crop is; ``crop``: they stay the item's own.

    Items: ``img1``, ``img2`` ``(3, crop, crop)`` float; ``target`` ``(3,)`` = (angle, tx, ty)
    normalized to [-1, 1]; ``angle_deg`` ``()``; ``shift_px`` ``(2,)``; ``meta``.
    """

    def __init__(
        self,
        images: np.ndarray,
        indices: np.ndarray,
        *,
        train: bool,
        pairs_per_image: int = 1,
        crop_size: int = 224,
        max_angle_deg: float = 30.0,
        max_shift_px: float = 32.0,
        jitter: Jitter | None = None,
        mean=(0.485, 0.456, 0.406),
        std=(0.229, 0.224, 0.225),
        eval_seed: int = 1234,
        names: list[str] | None = None,
        outside: str = "source",
        augment_on: str = "worker",
        eval_jitter: bool = False,
        crop_seed: int | None = None,
        jitter_views: str = "independent",
        eval_redraw: str = "crop",
        fixed: bool = False,
    ) -> None:
        self.augment_on = check_augment_on(augment_on)
        self.fixed = bool(fixed and train)
        self.jitter_views, self.eval_redraw = check_choice("jitter_views", jitter_views, JITTER_VIEWS), eval_redraw
        if train and augment_on == "device" and jitter_views == "shared" and jitter is not None:
            raise ConfigError("data.jitter_views=shared jitters the crop before the warp, which data.augment_on=device "
                              "does not render: use data.augment_on=worker, or data.jitter_views=independent")
        if outside not in OUTSIDE:
            raise ConfigError(f"data.outside={outside!r} is unknown; choose one of {', '.join(OUTSIDE)}")
        self.outside = outside
        self.crop_seed = crop_seed  # evaluation: None = centre crops; a seed = seeded random crops
        self.eval_jitter = eval_jitter  # evaluation items jittered as training ones (seeded per item)
        self.images, self.indices = images, np.asarray(indices)
        self.train, self.pairs_per_image = train, 1 if train else pairs_per_image
        self.crop_size, self.max_angle_deg, self.max_shift_px = crop_size, max_angle_deg, max_shift_px
        self.jitter, self.mean, self.std, self.eval_seed = jitter, mean, std, eval_seed
        self.names = names
        self.device_augment = RigidDeviceAugment(crop_size, outside, tuple(mean), tuple(std),
                                                 jitter.blur_kernel if jitter else None, jitter is not None)

    def __len__(self) -> int:
        return len(self.indices) * self.pairs_per_image

    def __getitem__(self, i: int) -> dict:
        src_index = int(self.indices[i // self.pairs_per_image])
        src = np.asarray(self.images[src_index])
        rng = item_rng(self.train and not self.fixed, self.eval_seed, i,
                       pass_seed(self.eval_redraw, None if self.train else self.crop_seed))
        x0, y0 = crop_origin(src.shape[0], self.crop_size, rng if self.train else eval_crop_rng(self.crop_seed, i))
        angle = torch.tensor(rng.uniform(-self.max_angle_deg, self.max_angle_deg), dtype=torch.float64)
        shift = torch.tensor(rng.uniform(-self.max_shift_px, self.max_shift_px, size=2), dtype=torch.float64)

        target = normalize_rigid(angle, shift, self.max_angle_deg, self.max_shift_px).float()
        name = self.names[src_index] if self.names else str(src_index)
        meta = {"source": name, "crop_xy": (x0, y0), "index": i}
        if self.train and self.augment_on == "device":
            # The same draws, in the same order, as the rendering below: both paths see one set of parameters.
            return {
                "src": source_tensor(src),
                "crop_xy": torch.tensor([x0, y0]),
                "jitter": jitter_params(self.jitter, rng),
                "target": target,
                "angle_deg": angle.float(),
                "shift_px": shift.float(),
                "meta": meta,
                BATCH_KEY: self.device_augment,
            }

        c = self.crop_size
        jittered = self.jitter is not None and (self.train or self.eval_jitter)
        shared = jittered and self.jitter_views == "shared"
        if shared:  # one draw; the views are made from the jittered image
            params = self.jitter.draw(rng)
            src = self.jitter.apply(src, params) if self.outside == "source" else src
        img1 = src[y0 : y0 + c, x0 : x0 + c]
        if shared and self.outside == "black":
            img1 = self.jitter.apply(img1, params)
        M = rigid_matrix(angle, shift, image_center(c)).numpy()
        if self.outside == "source":
            # One warp renders the transformed crop straight from the full source, so pixels that the
            # transform brings in from outside the crop are real image content rather than border.
            to_crop = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], dtype=np.float64)
            img2 = cv2.warpAffine(src, (M @ to_crop)[:2], (c, c), flags=cv2.INTER_LINEAR)
        else:
            img2 = cv2.warpAffine(img1, M[:2], (c, c), flags=cv2.INTER_LINEAR)
        if jittered and not shared:
            img1, img2 = self.jitter(img1, rng), self.jitter(img2, rng)

        return {
            "img1": to_tensor(img1, self.mean, self.std),
            "img2": to_tensor(img2, self.mean, self.std),
            "target": target,
            "angle_deg": angle.float(),
            "shift_px": shift.float(),
            "meta": meta,
        }


class RigidDataModule(PairDataModule):
    """Base of the rigid-task data modules; subclasses say where the source images come from.

    Args (beyond :class:`PairDataModule`):
        max_angle_deg, max_shift_px: transform ranges (paper: 30 degrees, 32; it gives the shift no unit:
            pixels, as its errors).
        jitter: keyword arguments of :class:`Jitter`, or ``None`` for no augmentation.
        val_pairs_per_image, test_pairs_per_image: seeded evaluation transforms per source image.
        outside, augment_on: see :class:`RigidPairDataset`.
        fixed_train_pairs: each training pair keeps one seeded crop and transform at every epoch
            (:class:`RigidPairDataset` ``fixed``); False (the default): a new one each epoch.
    """

    def __init__(
        self,
        *,
        max_angle_deg: float = 30.0,
        max_shift_px: float = 32.0,
        jitter: dict | None = None,
        val_pairs_per_image: int = 1,
        test_pairs_per_image: int = 1,
        outside: str = "source",
        augment_on: str = "worker",
        fixed_train_pairs: bool = False,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.outside, self.fixed_train_pairs = outside, bool(fixed_train_pairs)
        self.augment_on = check_augment_on(augment_on)
        self.max_angle_deg, self.max_shift_px = max_angle_deg, max_shift_px
        self.jitter = Jitter.from_config(jitter)
        self.val_pairs_per_image, self.test_pairs_per_image = val_pairs_per_image, test_pairs_per_image
        #: images setup decoded and images it read from the cache
        self.cache_stats: dict[str, int] = {}

    def sources(self) -> dict[str, tuple[list, list[str]]]:
        """``{"train"|"val"|"test": (loaders, names)}``: one zero-argument image loader per source."""
        raise NotImplementedError

    def build_datasets(self):
        sets = []
        self.cache_stats = {"images_decoded": 0, "images_loaded": 0}
        for stage, (loaders, names) in self.sources().items():
            images = build_image_array(loaders, names, self.image_size, self.cache_dir, f"{self.name}-{stage}",
                                       self.grayscale, stats=self.cache_stats)
            if stage == "train":
                indices = subset_indices(self.train_subset(random_parts(len(images), self.n_splits, self.subset_seed)))
            else:
                indices = np.arange(len(images))
            per_image = {"train": 1, "val": self.val_pairs_per_image, "test": self.test_pairs_per_image}[stage]
            sets.append(
                RigidPairDataset(
                    images,
                    indices,
                    train=stage == "train",
                    pairs_per_image=per_image,
                    crop_size=self.crop_size,
                    max_angle_deg=self.max_angle_deg,
                    max_shift_px=self.max_shift_px,
                    jitter=self.jitter,
                    mean=self.mean,
                    std=self.std,
                    eval_seed=self.eval_seed + {"val": 0, "test": 1, "train": 2}[stage],  # train: fixed pairs only
                    names=[str(n) for n in names],
                    outside=self.outside,
                    augment_on=self.augment_on,
                    eval_jitter=self.eval_jitter,
                    crop_seed=None if stage == "train" else self.eval_crop_seed(stage),
                    jitter_views=self.jitter_views,
                    eval_redraw=self.eval_redraw,
                    fixed=stage == "train" and self.fixed_train_pairs,
                )
            )
        log.info("data=%s caches in %s: images decoded %d, loaded %d", self.name, self.cache_dir,
                 self.cache_stats["images_decoded"], self.cache_stats["images_loaded"])
        return tuple(sets)
