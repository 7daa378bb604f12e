"""Imagenette rigid-transform pairs (``data=imagenette``).

Layout under ``root`` (the imagenette2 one): ``train/<wnid>/*.JPEG`` and ``val/<wnid>/*.JPEG``.
Imagenette has no test split, so its ``val`` folder is divided, by a seeded permutation, into a
validation part (``val_size`` images) and a test part (the rest).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from geo_transfer.data.pairs.images import list_images, read_image
from geo_transfer.data.pairs.rigid_pairs import RigidDataModule
from geo_transfer.errors import ConfigError, DataNotFoundError

LAYOUT = "<root>/{train,val}/<wnid>/*.JPEG (the imagenette2 layout)"


def find_imagenette_root(root: str | Path) -> Path:
    """The folder holding ``train/`` and ``val/``: ``root`` itself or torchvision's ``root/imagenette2*``."""
    root = Path(root).expanduser()
    if not root.is_dir():
        raise DataNotFoundError(
            f"data.root={root} does not exist; expected {LAYOUT}. "
            "Point data.root at an extracted imagenette2 folder, or set data.download=true (needs the internet)."
        )
    candidates = [root, *sorted(root.glob("imagenette2*"))]
    for c in candidates:
        if (c / "train").is_dir() and (c / "val").is_dir():
            return c
    raise DataNotFoundError(f"data.root={root} has no train/ and val/ folders; expected {LAYOUT}")


def class_images(folder: Path) -> list[Path]:
    """All images of all class sub-folders of ``folder``, in a stable order (by class, then name)."""
    classes = sorted(p for p in folder.iterdir() if p.is_dir())
    files = [f for c in classes for f in list_images(c)]
    if not files:
        raise DataNotFoundError(f"no images found in {folder}/<class>/; expected {LAYOUT}")
    return files


class ImagenetteDataModule(RigidDataModule):
    """Rigid pairs from Imagenette photos.

    Args (beyond :class:`RigidDataModule`):
        root: dataset folder (see module docstring).
        download: fetch imagenette2 with torchvision's downloader in :meth:`prepare_data` (online only).
        val_size: images of the ``val`` folder used for validation; the rest are the test set.
    """

    name = "imagenette"

    def __init__(self, *, root: str, download: bool = False, val_size: int = 500, **kwargs) -> None:
        super().__init__(**kwargs)
        self.root, self.download, self.val_size = root, download, val_size

    def prepare_data(self) -> None:
        if not self.download:
            return
        from torchvision.datasets import Imagenette

        Path(self.root).mkdir(parents=True, exist_ok=True)
        for split in ("train", "val"):
            try:
                Imagenette(self.root, split=split, size="full", download=True)
            except RuntimeError as e:  # torchvision refuses when the archive folder already exists
                if "already exists" not in str(e):
                    raise

    def check_data(self):
        """The check of the tree this module reads (image headers sampled), run before setup by
        :func:`geo_transfer.data.commands.check.check_run_data`."""
        from geo_transfer.data.imagenette.imagenette_official import check_imagenette

        return check_imagenette(find_imagenette_root(self.root), headers="sample", official=False)

    def sources(self):
        root = find_imagenette_root(self.root)
        train = class_images(root / "train")
        held_out = class_images(root / "val")
        if self.val_size >= len(held_out):
            raise ConfigError(
                f"data.val_size={self.val_size} leaves no test images: {root / 'val'} has {len(held_out)} images"
            )
        perm = np.random.default_rng([self.eval_seed, 7]).permutation(len(held_out))
        val = [held_out[i] for i in sorted(perm[: self.val_size])]
        test = [held_out[i] for i in sorted(perm[self.val_size :])]
        return {
            stage: ([partial(read_image, f) for f in files], [str(f) for f in files])
            for stage, files in (("train", train), ("val", val), ("test", test))
        }
