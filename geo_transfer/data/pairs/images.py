"""Decoding, resizing and caching of source images, and conversion to network input.

Every source image is decoded and resized once (to ``size`` x ``size`` RGB uint8) and kept in a
memory-mapped ``.npy`` cache, so the per-step work of a data loader is cropping, warping and
jitter only.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields
from pathlib import Path

import cv2
import numpy as np
import torch
from PIL import Image
from torch import Tensor

from geo_transfer.data.pairs.build_lock import FULL_CACHE_FIX, BuildLock
from geo_transfer.errors import ConfigError, DataError, DataNotFoundError, is_no_space, no_space_error

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Jitter:
    """Photometric augmentation of a training image (the two images of a pair are jittered independently, or,
    for rigid pairs with ``data.jitter_views=shared``, with one draw).

    Attributes:
        brightness, contrast: maximal relative change (factor drawn in ``[1 - b, 1 + b]``).
        blur_prob: probability of a Gaussian blur with sigma drawn in ``blur_sigma`` (pixels).
        blur_kernel: odd side of the blur kernel (the authors': 3); ``None`` sizes it from sigma.
    """

    brightness: float = 0.3
    contrast: float = 0.3
    blur_prob: float = 1.0
    blur_sigma: tuple[float, float] = (0.1, 0.35)
    blur_kernel: int | None = 3

    def __post_init__(self) -> None:
        if self.blur_kernel is not None and (self.blur_kernel < 1 or self.blur_kernel % 2 == 0):
            raise ConfigError(f"data.jitter.blur_kernel={self.blur_kernel}: expected an odd positive size, or null")
        if not 0 <= self.blur_prob <= 1 or len(self.blur_sigma) != 2 or not 0 < self.blur_sigma[0] <= self.blur_sigma[1]:
            raise ConfigError(
                f"data.jitter: expected 0 <= blur_prob <= 1 and blur_sigma = [lo, hi] with 0 < lo <= hi, got "
                f"blur_prob={self.blur_prob}, blur_sigma={list(self.blur_sigma)}"
            )

    @classmethod
    def from_config(cls, cfg: Mapping | None) -> Jitter | None:
        """Build from the ``data.jitter`` mapping; ``None`` or empty disables the augmentation. Unknown keys raise."""
        if not cfg:
            return None
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(f"data.jitter: unknown keys {unknown}; expected some of {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in dict(cfg).items()})

    def draw(self, rng: np.random.Generator) -> tuple[float, float, float]:
        """The random parameters of one image, drawn from ``rng``: ``(contrast, brightness, blur sigma)``.

        Factors are 1 and sigma 0 (no blur) where the augmentation is off; the draws are in the order
        :meth:`__call__` makes them, so both paths (worker and device) see the same parameters.
        """
        c = rng.uniform(1 - self.contrast, 1 + self.contrast) if self.contrast > 0 else 1.0
        b = rng.uniform(1 - self.brightness, 1 + self.brightness) if self.brightness > 0 else 1.0
        sigma = 0.0
        if self.blur_prob > 0 and rng.random() < self.blur_prob:
            sigma = rng.uniform(*self.blur_sigma)
        return c, b, sigma  # numpy scalars, as the worker path has always multiplied by them

    def __call__(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``(H, W, 3)`` uint8 -> jittered ``(H, W, 3)`` uint8, drawn from ``rng``."""
        return self.apply(img, self.draw(rng))

    def apply(self, img: np.ndarray, params: tuple[float, float, float]) -> np.ndarray:
        """``(H, W, 3)`` uint8 -> ``(H, W, 3)`` uint8 jittered with the ``(contrast, brightness, blur sigma)`` of
        :meth:`draw` (one draw applied to several images gives them the same jitter)."""
        c, b, sigma = params
        x = img.astype(np.float32)
        if self.contrast > 0:
            x = (x - x.mean()) * c + x.mean()
        if self.brightness > 0:
            x = x * b
        if sigma > 0:
            k = (0, 0) if self.blur_kernel is None else (self.blur_kernel, self.blur_kernel)
            x = cv2.GaussianBlur(x, k, sigmaX=float(sigma))
        return np.clip(x, 0, 255).astype(np.uint8)


IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".ppm", ".tif", ".tiff", ".webp")


def read_image(path: str | Path) -> np.ndarray:
    """Read an image file as ``(H, W, 3)`` RGB uint8 (gray images are replicated to three channels).

    Raises:
        FileNotFoundError: the file does not exist.
        DataError: the file exists but cannot be decoded as an image, or not completely (see
            :func:`check_complete`).
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"image not found: {path}")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"cannot decode image {path}: not a readable image file")
    check_complete(path)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_image_size(path: str | Path) -> tuple[int, int]:
    """``(W, H)`` of an image file from its header, without decoding the pixels."""
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"image not found: {path}")
    try:
        with Image.open(path) as im:
            return im.size
    except OSError as e:
        raise DataError(f"cannot read the image header of {path}: {e}") from None


def check_complete(path: str | Path) -> None:
    """Make sure the whole of an image file decodes, whatever its format.

    OpenCV decodes a truncated JPEG with only a libjpeg warning, filling the missing part with gray;
    Pillow's decoder reports it. A JPEG is decoded at 1/8 scale here (DCT scaling still reads the
    whole compressed stream), so the check costs a fraction of the full decode.

    Raises:
        DataError: the file is truncated or damaged; the message names it.
    """
    try:
        with Image.open(path) as im:
            if im.format == "JPEG":
                im.draft(im.mode, (max(1, im.width // 8), max(1, im.height // 8)))
            im.load()
    except (OSError, SyntaxError, ValueError, Image.DecompressionBombError) as e:
        raise DataError(f"cannot decode image {path} completely: {e} (a truncated or damaged file; "
                        f"replace it with a complete copy)") from None


def read_gray(path: str | Path) -> np.ndarray:
    """Read an image file at full resolution as ``(H, W)`` uint8 gray."""
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is not None:
        check_complete(path)
    if img is None:
        if not Path(path).is_file():
            raise DataNotFoundError(f"image not found: {path}")
        raise DataError(f"cannot decode image {path}: not a readable image file")
    return img


def as_rgb_uint8(img: np.ndarray, name: str = "image") -> np.ndarray:
    """Convert a gray, RGB, RGBA or boolean array to ``(H, W, 3)`` uint8."""
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.dtype != np.uint8:
        raise DataError(f"{name}: expected uint8 pixels, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.ndim != 3 or img.shape[2] != 3:
        raise DataError(f"{name}: expected an (H, W), (H, W, 3) or (H, W, 4) image, got shape {img.shape}")
    return np.ascontiguousarray(img)


def resize(img: np.ndarray, size: int | tuple[int, int]) -> np.ndarray:
    """Resize ``(H, W, 3)`` to ``size`` (an int for square output, or ``(W, H)``), area filter when shrinking."""
    w, h = (size, size) if isinstance(size, int) else size
    shrink = w < img.shape[1] or h < img.shape[0]
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def cache_key(items: Sequence[str], **params) -> str:
    """Stable hash of the item identities (paths with size and mtime, or names) and processing params."""
    h = hashlib.sha1()
    for item in items:
        p = Path(item)
        stamp = f"{item}|{p.stat().st_size}|{p.stat().st_mtime_ns}" if p.is_file() else str(item)
        h.update(stamp.encode())
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest()[:16]


#: The content digest every ``.npy`` cache carries beside it (``<file>.sha256``): SHA-256, the fastest of hashlib's
#: digests on CPUs with SHA extensions (about the speed of reading the file; benchmarks/cache_digest.py).
CACHE_DIGEST = "sha256"
#: ``{(path, size, mtime, ctime, inode): digest}`` of the cache files this process has checked or written: a file
#: loaded again (train, then test) is hashed once; any write to it changes its ctime.
_checked: dict[tuple, str] = {}


def digest_path(path: Path) -> Path:
    """The file beside a ``.npy`` cache that holds its content digest."""
    return path.with_name(f"{path.name}.{CACHE_DIGEST}")


def _stamp(path: Path) -> tuple:
    st = path.stat()
    return str(path), st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino


class _Hashing:
    """A write-only file that hashes what passes through it (``np.save`` then writes the array in chunks)."""

    def __init__(self, f, h) -> None:
        self.f, self.h = f, h

    def write(self, data) -> int:
        self.h.update(data)
        return self.f.write(data)


def atomic_save_npy(path: Path, array: np.ndarray) -> None:
    """Write ``array`` to ``path`` through a temporary file, so a crash never leaves a half-written cache, with its
    content digest beside it (:func:`digest_path`, hashed while writing), which :func:`_load_cached` checks.

    The digest is written first: a crash between the two leaves a digest that the old file fails, so it is
    rebuilt, never trusted."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    side = digest_path(path)
    side_tmp = side.with_name(f".{side.name}.{os.getpid()}.tmp")
    h = hashlib.new(CACHE_DIGEST)
    try:
        with open(tmp, "wb") as f:
            np.save(_Hashing(f, h), array)
        side_tmp.write_text(h.hexdigest() + "\n")
        os.replace(side_tmp, side)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        side_tmp.unlink(missing_ok=True)
        raise
    _checked[_stamp(path)] = h.hexdigest()


class AtomicNpyWriter:
    """:func:`atomic_save_npy` of an array written in parts, never held whole: ``shape`` and ``dtype`` up front,
    then :meth:`write` of consecutive blocks of rows, in order; on a clean exit from the ``with`` block the file
    (the bytes ``np.save`` writes for that array) and its digest are put in place as :func:`atomic_save_npy`
    does; on an exception, or if fewer rows were written than ``shape`` says, nothing is."""

    def __init__(self, path: Path, shape: tuple[int, ...], dtype) -> None:
        self.path, self.shape, self.dtype = path, tuple(shape), np.dtype(dtype)
        self.rows = 0

    def __enter__(self) -> AtomicNpyWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.h = hashlib.new(CACHE_DIGEST)
        self.f = open(self.tmp, "wb")  # noqa: SIM115 - closed in __exit__
        header = {"descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False, "shape": self.shape}
        np.lib.format.write_array_header_1_0(_Hashing(self.f, self.h), header)
        return self

    def write(self, block: np.ndarray) -> None:
        block = np.ascontiguousarray(block, dtype=self.dtype)
        if block.shape[1:] != self.shape[1:] or self.rows + len(block) > self.shape[0]:
            raise ValueError(f"{self.path}: a block of shape {block.shape} after {self.rows} rows does not fit "
                             f"an array of shape {self.shape}")
        _Hashing(self.f, self.h).write(memoryview(block).cast("B"))
        self.rows += len(block)

    def __exit__(self, kind, value, tb) -> None:
        self.f.close()
        side = digest_path(self.path)
        side_tmp = side.with_name(f".{side.name}.{os.getpid()}.tmp")
        try:
            if kind is None and self.rows != self.shape[0]:
                raise ValueError(f"{self.path}: {self.rows} rows written of {self.shape[0]}")
            if kind is None:
                side_tmp.write_text(self.h.hexdigest() + "\n")
                os.replace(side_tmp, side)
                os.replace(self.tmp, self.path)
                _checked[_stamp(self.path)] = self.h.hexdigest()
        finally:
            self.tmp.unlink(missing_ok=True)
            side_tmp.unlink(missing_ok=True)


def gray3(img: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB as gray in all three channels: torchvision's ``Grayscale(num_output_channels=3)``
    (ITU-R 601 weights 0.299, 0.587, 0.114, rounded), the first transform of the authors' ``get_transform``."""
    gray = img[..., 0] * 0.299 + img[..., 1] * 0.587 + img[..., 2] * 0.114
    return np.repeat(np.clip(gray + 0.5, 0, 255).astype(np.uint8)[..., None], 3, axis=2)


def available_cpus() -> int:
    """CPUs this process may run on (the job's allocation under SLURM, not the whole node)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _load_cached(path: Path, shape: tuple[int, ...]) -> np.ndarray | None:
    """The cached array at ``path`` if it is readable and of ``shape`` uint8, else ``None`` (it will be rebuilt)."""
    if not path.is_file():
        return None
    try:
        cached = np.load(path, mmap_mode="r")
    except (OSError, ValueError, EOFError) as e:  # e.g. a file cut short: rebuilt, never trusted
        log.warning("ignoring unreadable image cache %s (%s); it will be rebuilt", path, e)
        return None
    if cached.shape != shape or cached.dtype != np.uint8:
        log.warning("ignoring image cache %s of shape %s %s, expected %s uint8; it will be rebuilt",
                    path, cached.shape, cached.dtype, shape)
        return None
    problem = _content_problem(path)
    if problem:
        log.warning("ignoring image cache %s: %s; it will be rebuilt", path, problem)
        return None
    return cached


def _content_problem(path: Path) -> str | None:
    """Why the content of the cache file ``path`` is not the one written with it (its digest, see
    :func:`atomic_save_npy`), or ``None`` when it is."""
    stamp = _stamp(path)
    if stamp in _checked:
        return None
    try:
        recorded = digest_path(path).read_text().strip()
    except OSError:
        return f"no content digest beside it ({digest_path(path).name})"
    h = hashlib.new(CACHE_DIGEST)
    with open(path, "rb") as f:  # hashlib.file_digest is Python 3.11+
        for chunk in iter(lambda: f.read(1 << 22), b""):
            h.update(chunk)
    actual = h.hexdigest()
    if actual != recorded:
        return f"its content is not the one written with it ({CACHE_DIGEST} {actual[:12]}..., recorded {recorded[:12]}...)"
    _checked[stamp] = actual
    return None


def build_image_array(
    loaders: Sequence, names: Sequence[str], size: int, cache_dir: str | Path | None, tag: str,
    grayscale: bool = False, threads: int = 1, stats: dict[str, int] | None = None,
) -> np.ndarray:
    """Decode and resize every source once into an ``(M, size, size, 3)`` uint8 array.

    With a cache folder the array is built under a :class:`~geo_transfer.data.pairs.build_lock.BuildLock`, so a run that
    needs an array another process is building waits for it and reads it instead of decoding the same images.

    Args:
        loaders: one zero-argument callable per image returning an ``(H, W[, C])`` array.
        names: identity of each image (a file path or a name) used for the cache key and messages.
        size: output side in pixels.
        cache_dir: where the ``.npy`` cache is kept; ``None`` keeps the array in memory only.
        tag: short prefix of the cache file name.
        grayscale: store every image as gray in its three channels (:func:`gray3`; ``data.grayscale``).
        threads: images decoded at once; only for loaders that are independent of each other (files; OpenCV and
            Pillow release the GIL while decoding).
        stats: if given, ``images_decoded`` and ``images_loaded`` are increased by the images of this array.

    Returns:
        The array, memory-mapped read-only when it comes from the cache.
    """
    shape = (len(loaders), size, size, 3)
    stats = {} if stats is None else stats
    for key in ("images_decoded", "images_loaded"):
        stats.setdefault(key, 0)
    params = {"size": size, **({"grayscale": True} if grayscale else {})}  # colour keeps its earlier key
    path = None if cache_dir is None else Path(cache_dir) / f"{tag}-{cache_key(names, **params)}.npy"
    if path is not None and (cached := _load_cached(path, shape)) is not None:
        stats["images_loaded"] += len(loaders)
        return cached
    lock = None if path is None else BuildLock(path.with_name(f".{path.name}.lock"), what=f"the image cache {path}")
    with lock if lock is not None else contextlib.nullcontext():
        if path is not None and (cached := _load_cached(path, shape)) is not None:  # built while this run waited
            stats["images_loaded"] += len(loaders)
            return cached
        out = np.empty(shape, dtype=np.uint8)

        def fill(i: int) -> None:
            img = resize(as_rgb_uint8(loaders[i](), names[i]), size)
            out[i] = gray3(img) if grayscale else img
            if lock is not None:
                lock.beat()

        if threads > 1 and len(loaders) > 1:
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(fill, range(len(loaders))))
        else:
            for i in range(len(loaders)):
                fill(i)
        stats["images_decoded"] += len(loaders)
        if path is None:
            return out
        try:
            atomic_save_npy(path, out)
        except OSError as e:
            if not is_no_space(e):
                raise
            raise no_space_error(path, "the image cache", out.nbytes, FULL_CACHE_FIX) from None
    return np.load(path, mmap_mode="r")


def to_tensor(img: np.ndarray, mean: Sequence[float], std: Sequence[float]) -> Tensor:
    """``(H, W, 3)`` uint8 RGB -> ``(3, H, W)`` float32 normalized with the backbone's ``mean``/``std``."""
    x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div_(255.0)
    m = torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32).view(3, 1, 1)
    return x.sub_(m).div_(s)


def to_uint8(x: Tensor, mean: Sequence[float], std: Sequence[float]) -> np.ndarray:
    """Inverse of :func:`to_tensor` for display: ``(3, H, W)`` normalized -> ``(H, W, 3)`` uint8."""
    m = torch.tensor(mean, dtype=x.dtype, device=x.device).view(3, 1, 1)
    s = torch.tensor(std, dtype=x.dtype, device=x.device).view(3, 1, 1)
    img = (x * s + m).clamp(0, 1).mul(255).round().byte()
    return img.permute(1, 2, 0).cpu().numpy()


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
