"""The photos that ship with scikit-image: the offline source images of ``data=sample``.

Both data modules of ``data=sample`` read them here: the rigid tiles
(:class:`~geo_transfer.data.sample.sample_datamodule.SampleDataModule`) and the textures of the planar scenes
(:class:`~geo_transfer.data.sample.planar_datamodule.PlanarDataModule`). Train, val and test use disjoint photos.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from geo_transfer.data.pairs.images import as_rgb_uint8, resize
from geo_transfer.errors import ConfigError


def load_photo(name: str) -> np.ndarray:
    """A scikit-image sample photo as ``(H, W, 3)`` uint8, e.g. ``"astronaut"``, ``"motorcycle_left"``."""
    import skimage.data

    if name in ("motorcycle_left", "motorcycle_right"):
        left, right, _ = skimage.data.stereo_motorcycle()
        return as_rgb_uint8(left if name == "motorcycle_left" else right, name)
    loader = getattr(skimage.data, name, None)
    if loader is None or name.startswith("_"):
        raise ConfigError(f"unknown scikit-image photo {name!r}; see skimage.data for the names that ship offline")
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


@lru_cache(maxsize=64)
def texture_photo(name: str, max_side: int = 768) -> np.ndarray:
    """A photo as a read-only ``(H, W, 3)`` uint8 texture source, its longer side at most ``max_side`` (cached)."""
    img = load_photo(name)
    h, w = img.shape[:2]
    s = max_side / max(h, w)
    if s < 1:
        img = resize(img, (round(w * s), round(h * s)))
    img.setflags(write=False)
    return img


def photo_groups(train_photos: list[str], val_photos: list[str], test_photos: list[str]) -> dict[str, list[str]]:
    """``{"train" | "val" | "test": photo names}``, checked to be disjoint (test pairs from photos never trained on).

    Raises:
        ValueError: a photo is in two of the lists.
    """
    groups = {"train": train_photos, "val": val_photos, "test": test_photos}
    for a in groups:
        for b in groups:
            shared = set(groups[a]) & set(groups[b]) if a < b else set()
            if shared:
                raise ConfigError(f"data=sample: photos {sorted(shared)} are in both {a}_photos and {b}_photos")
    return groups
