"""The embedded default data (``data=sample``): photos that ship with scikit-image, no download.

For ``task=rigid`` each photo is resized (shorter side ``photo_size``) and cut into overlapping
``image_size`` tiles; the tiles of a photo all belong to one of train, val or test, so test pairs
come from photos never seen in training. For ``task=fmatrix`` the same photos texture planar
two-view scenes with known cameras (:mod:`geo_transfer.data.planar_scenes`).
"""

from __future__ import annotations

from functools import partial

import numpy as np

from geo_transfer.data.images import as_rgb_uint8, resize
from geo_transfer.data.rigid_pairs import RigidDataModule


def load_photo(name: str) -> np.ndarray:
    """A scikit-image sample photo as ``(H, W, 3)`` uint8, e.g. ``"astronaut"``, ``"motorcycle_left"``."""
    import skimage.data

    if name in ("motorcycle_left", "motorcycle_right"):
        left, right, _ = skimage.data.stereo_motorcycle()
        return as_rgb_uint8(left if name == "motorcycle_left" else right, name)
    loader = getattr(skimage.data, name, None)
    if loader is None or name.startswith("_"):
        raise ValueError(f"unknown scikit-image photo {name!r}; see skimage.data for the names that ship offline")
    return as_rgb_uint8(loader(), name)


def photo_tiles(img: np.ndarray, tile: int, short_side: int, stride: int) -> list[np.ndarray]:
    """Resize ``img`` to the given shorter side and cut it into ``tile`` x ``tile`` windows every ``stride`` pixels."""
    h, w = img.shape[:2]
    s = short_side / min(h, w)
    img = resize(img, (max(tile, round(w * s)), max(tile, round(h * s))))
    h, w = img.shape[:2]
    return [
        img[y : y + tile, x : x + tile]
        for y in range(0, h - tile + 1, stride)
        for x in range(0, w - tile + 1, stride)
    ]


class SampleDataModule(RigidDataModule):
    """Scikit-image photos as a small, offline dataset for both tasks.

    Args (beyond :class:`RigidDataModule`):
        task: ``rigid`` or ``fmatrix``.
        train_photos, val_photos, test_photos: disjoint lists of ``skimage.data`` names.
        photo_size: shorter side the photos are resized to before tiling.
        tile_stride: stride of the tiles in pixels.
        scene: keyword arguments of the planar two-view scenes (``task=fmatrix``).
    """

    name = "sample"

    def __init__(
        self,
        *,
        task: str = "rigid",
        train_photos: list[str],
        val_photos: list[str],
        test_photos: list[str],
        photo_size: int = 384,
        tile_stride: int = 64,
        scene: dict | None = None,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if task not in ("rigid", "fmatrix"):
            raise ValueError(f"data=sample: unknown task {task!r}; expected 'rigid' or 'fmatrix'")
        groups = {"train": train_photos, "val": val_photos, "test": test_photos}
        for a in groups:
            for b in groups:
                shared = set(groups[a]) & set(groups[b]) if a < b else set()
                if shared:
                    raise ValueError(f"data=sample: photos {sorted(shared)} are in both {a}_photos and {b}_photos")
        self.task, self.groups = task, groups
        self.photo_size, self.tile_stride, self.scene = photo_size, tile_stride, dict(scene or {})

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

    def build_datasets(self):
        if self.task == "rigid":
            return super().build_datasets()
        from geo_transfer.data.planar_scenes import build_planar_scene_datasets

        return build_planar_scene_datasets(self)
