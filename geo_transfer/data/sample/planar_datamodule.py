"""The F task on planar two-view scenes textured with the scikit-image photos (``data=sample task=fmatrix``).

The scenes themselves (cameras, planes, rendering, exact correspondences) are pure functions in
:mod:`geo_transfer.data.planar.planar_scenes`; this module draws the pools of each stage, takes the few-shot training
subset, renders the views once into the image cache and wraps them in the F item dataset
(:class:`~geo_transfer.data.pairs.fmatrix_dataset.FundamentalPairDataset`), so items have exactly the keys of the
KITTI and FlyingThings3D items.

Why it is built on :class:`~geo_transfer.data.pairs.base.PairDataModule` and not on the F base of the real data
sets (:class:`~geo_transfer.data.pairs.fmatrix_pairs.FundamentalDataModule`): that base is the machinery of
*files on disk* — it lists :class:`~geo_transfer.data.pairs.view_pairs.ViewPair` of image files per sequence,
drops pairs by camera baseline, cuts sequences into contiguous windows (``subset_mode``, ``ratio``), SIFT-matches
each pair and replaces pairs with too few matches. A planar scene has none of that: its views are rendered here,
its correspondences are exact by construction (nothing to match, filter or replace), and scenes are independent
draws, not frames of a sequence, so its few-shot parts are random (:func:`~geo_transfer.data.pairs.subsets.random_parts`).
What the two share is below both: the item dataset (:class:`~geo_transfer.data.pairs.fmatrix_dataset.FundamentalPairDataset`,
crops, F of the crop, points, cameras), the image cache and the subset rule of ``PairDataModule.train_subset``.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from geo_transfer.data.pairs.base import PairDataModule
from geo_transfer.data.pairs.device_augment import check_augment_on
from geo_transfer.data.pairs.fmatrix_dataset import FundamentalPairDataset, PairRecord
from geo_transfer.data.pairs.images import build_image_array
from geo_transfer.data.pairs.subsets import random_parts, subset_indices
from geo_transfer.data.planar.planar_scenes import STAGES, PlanarSceneConfig, ViewStream, stage_scenes
from geo_transfer.data.sample.photos import photo_groups, texture_photo
from geo_transfer.errors import ConfigError

#: Keys of conf/data/sample.yaml that only the rigid module reads (the two tasks share that config): accepted
#: here and unused, since planar scenes have no rigid transform, tiles or photometric jitter.
RIGID_ONLY_KEYS = ("max_angle_deg", "max_shift_px", "jitter", "val_pairs_per_image", "test_pairs_per_image",
                   "outside", "photo_size", "tile_stride")


class PlanarDataModule(PairDataModule):
    """F pairs of planar scenes over the embedded photos: exact F, cameras and correspondences, no download.

    The training pool of ``scene.train_scenes`` scenes is divided into ``n_splits`` disjoint random parts
    (:func:`~geo_transfer.data.pairs.subsets.random_parts`); :meth:`~geo_transfer.data.pairs.base.PairDataModule.train_subset`
    takes the ``n`` training scenes of ``split``. Val and test use their whole pools.

    Args (beyond :class:`~geo_transfer.data.pairs.base.PairDataModule`):
        train_photos, val_photos, test_photos: disjoint lists of ``skimage.data`` names texturing each stage.
        scene: overrides of the :class:`~geo_transfer.data.planar.planar_scenes.PlanarSceneConfig` defaults.
        augment_on: ``worker`` or ``device``: where training items are cropped (see :class:`FundamentalPairDataset`).
        The keys of :data:`RIGID_ONLY_KEYS` are accepted and not used.
    """

    name = "sample"

    def __init__(
        self,
        *,
        train_photos: list[str],
        val_photos: list[str],
        test_photos: list[str],
        scene: dict | None = None,
        augment_on: str = "worker",
        **kwargs,
    ) -> None:
        for key in RIGID_ONLY_KEYS:
            kwargs.pop(key, None)
        super().__init__(**kwargs)
        self.groups = photo_groups(train_photos, val_photos, test_photos)
        self.augment_on = check_augment_on(augment_on)
        self.scene = dict(scene or {})

    def build_datasets(self) -> tuple[FundamentalPairDataset, FundamentalPairDataset, FundamentalPairDataset]:
        cfg = PlanarSceneConfig.from_dict(self.scene)
        size = self.image_size
        datasets = []
        for stage in STAGES:
            names = list(self.groups[stage])
            if not names:
                raise ConfigError(f"data=sample task=fmatrix: no {stage}_photos to texture the {stage} scenes with")
            photos = [texture_photo(n) for n in names]
            n_pool = cfg.pool_size(stage)
            if stage == "train":
                indices = subset_indices(self.train_subset(random_parts(n_pool, self.n_splits, self.subset_seed)))
            else:
                indices = np.arange(n_pool)
            scenes, points = stage_scenes(cfg, photos, stage, indices, size)
            ident = f"{cfg.key()}|{','.join(names)}"
            loaders, view_names = [], []
            stream = ViewStream(scenes, size, photos, f"planar {stage} views")
            for k, i in enumerate(indices):
                for view in (0, 1):
                    loaders.append(partial(stream, k, view))
                    view_names.append(f"planar|{stage}|{int(i)}|{view}|{ident}")
            images = build_image_array(loaders, view_names, size, self.cache_dir, f"sample-planar-{stage}",
                                       self.grayscale)
            records = [
                PairRecord(
                    2 * k, 2 * k + 1, scene.fundamental(), (size, size), (size, size),
                    {"sequence": f"planar/{stage}", "frame1": int(i), "frame2": int(i), "camera1": "view1", "camera2": "view2"},
                    scene.K, scene.K, scene.R, scene.t,
                )
                for k, (i, scene) in enumerate(zip(indices, scenes, strict=True))
            ]
            datasets.append(
                FundamentalPairDataset(
                    images,
                    records,
                    points,
                    train=stage == "train",
                    random_crop=cfg.crop == "random",
                    crop_size=self.crop_size,
                    mean=self.mean,
                    std=self.std,
                    eval_seed=self.eval_seed + STAGES.index(stage),
                    augment_on=self.augment_on,
                    crop_seed=None if stage == "train" else self.eval_crop_seed(stage),
                )
            )
        return tuple(datasets)
