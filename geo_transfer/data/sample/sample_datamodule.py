"""The embedded default data (``data=sample``): photos that ship with scikit-image, no download.

For ``task=rigid`` (:class:`SampleDataModule`) each photo is resized (shorter side ``photo_size``) and cut into
overlapping ``image_size`` tiles; the tiles of a photo all belong to one of train, val or test, so test pairs
come from photos never seen in training. For ``task=fmatrix`` the same photos texture planar two-view scenes
with known cameras (:class:`~geo_transfer.data.sample.planar_datamodule.PlanarDataModule`).

One config serves both tasks: conf/data/sample.yaml's ``_target_`` is ``SampleData.<task.name>``, resolved when
the data module is built, so the data module always follows the run's task (also when ``evaluate.py`` takes
the task from a checkpoint).
"""

from __future__ import annotations

from functools import partial

import numpy as np

from geo_transfer.data.pairs.rigid_pairs import RigidDataModule
from geo_transfer.data.sample.photos import load_photo, photo_groups, photo_tiles
from geo_transfer.data.sample.planar_datamodule import PlanarDataModule


class SampleDataModule(RigidDataModule):
    """Rigid pairs from tiles of the scikit-image photos: a small, offline dataset.

    Args (beyond :class:`~geo_transfer.data.pairs.rigid_pairs.RigidDataModule`):
        train_photos, val_photos, test_photos: disjoint lists of ``skimage.data`` names.
        photo_size: shorter side the photos are resized to before tiling.
        tile_stride: stride of the tiles in pixels.
        scene: the planar-scene settings of ``task=fmatrix`` (one config serves both tasks); not used here.
    """

    name = "sample"

    def __init__(
        self,
        *,
        train_photos: list[str],
        val_photos: list[str],
        test_photos: list[str],
        photo_size: int = 384,
        tile_stride: int = 64,
        scene: dict | None = None,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        self.groups = photo_groups(train_photos, val_photos, test_photos)
        self.photo_size, self.tile_stride = photo_size, tile_stride

    def sources(self):
        out = {}
        for stage, photos in self.groups.items():
            tiles, names = [], []
            for p in photos:
                for k, t in enumerate(photo_tiles(load_photo(p), self.image_size, self.photo_size, self.tile_stride)):
                    tiles.append(t)
                    names.append(f"{p}#{k}")
            out[stage] = ([partial(np.asarray, t) for t in tiles], names)
        return out


class SampleData:
    """The data module of ``data=sample`` for each task, named by ``task.name``."""

    rigid = SampleDataModule
    fmatrix = PlanarDataModule
