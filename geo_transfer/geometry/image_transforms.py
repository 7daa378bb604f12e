"""Pixel-coordinate maps of image resizes and crops, as 3×3 matrices.

Conventions:
    - Pixel coordinates: x right, y down, (0, 0) the *center* of the top-left pixel; an image of width W spans
      x in [-0.5, W - 0.5].
    - Resizing W×H → W'×H' maps x' = (x + 0.5)·W'/W − 0.5 and y' = (y + 0.5)·H'/H − 0.5, the sampling grid of
      ``cv2.resize`` and ``torch.nn.functional.interpolate(..., align_corners=False)``.
    - Cropping with top-left pixel (x0, y0) maps x' = x − x0, y' = y − y0.
    - A map is a 3×3 matrix ``A`` acting on homogeneous pixels, x' ∝ A x. Maps compose by matrix product, the
      later map on the left: resize then crop is ``crop_matrix(...) @ resize_matrix(...)``.
    - Intrinsics follow the same map: an image mapped by ``A`` has intrinsics ``A @ K``.

Every torch function accepts Python numbers or tensors; tensor inputs broadcast over leading dims ``(...)``. The
``numpy`` closed forms at the end (:func:`resize_crop_map` and its kin) serve the per-item work of a data loader,
where a ``(3, 3)`` float64 map of an axis-aligned resize-then-crop is applied without a matrix inverse.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import torch

Scalar = float | int | torch.Tensor


def _as_tensor(value, dtype: torch.dtype | None, device: torch.device | str | None) -> torch.Tensor:
    """A tensor of ``value``; tensors keep their dtype/device unless these are given (floating point always)."""
    if isinstance(value, torch.Tensor):
        if dtype is None and not value.is_floating_point():
            dtype = torch.get_default_dtype()
        return value.to(dtype=dtype or value.dtype, device=device or value.device)
    return torch.as_tensor(value, dtype=dtype or torch.get_default_dtype(), device=device)


def _affine_matrix(sx: torch.Tensor, sy: torch.Tensor, tx: torch.Tensor, ty: torch.Tensor) -> torch.Tensor:
    """The maps x' = sx·x + tx, y' = sy·y + ty as ``(..., 3, 3)``; the four inputs broadcast to ``(...)``."""
    sx, sy, tx, ty = torch.broadcast_tensors(sx, sy, tx, ty)
    zero, one = torch.zeros_like(sx), torch.ones_like(sx)
    rows = [sx, zero, tx, zero, sy, ty, zero, zero, one]
    return torch.stack(rows, dim=-1).reshape(*sx.shape, 3, 3)


def resize_matrix(
    src_wh: Sequence[Scalar] | torch.Tensor,
    dst_wh: Sequence[Scalar] | torch.Tensor,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The pixel map of resizing an image of size ``src_wh`` to ``dst_wh`` (half-pixel-centred grid).

    Args:
        src_wh: source size (W, H) in pixels: a pair of numbers or a tensor ``(..., 2)``.
        dst_wh: destination size (W', H') in pixels, same forms; broadcasts with ``src_wh``.
        dtype, device: of the result; by default those of a tensor input, else the default float dtype on CPU.

    Returns:
        ``(..., 3, 3)`` (``(3, 3)`` for plain pairs) with x' = (x + 0.5)·W'/W − 0.5, y' likewise with H.

    Raises:
        ValueError: if a size is not a pair or not positive.
    """
    src = _as_tensor(src_wh, dtype, device)
    dst = _as_tensor(dst_wh, dtype, device).to(src)
    for name, size in (("src_wh", src), ("dst_wh", dst)):
        if size.shape[-1:] != (2,):
            raise ValueError(f"{name} must be (W, H) or a (..., 2) tensor, got shape {tuple(size.shape)}")
        if not bool((size > 0).all()):
            raise ValueError(f"{name} must be positive sizes in pixels, got {size.tolist()}")
    scale = dst / src
    shift = 0.5 * scale - 0.5
    return _affine_matrix(scale[..., 0], scale[..., 1], shift[..., 0], shift[..., 1])


def crop_matrix(
    x0: Scalar,
    y0: Scalar,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """The pixel map of cropping an image so that source pixel (x0, y0) becomes the new (0, 0).

    Args:
        x0, y0: top-left pixel of the crop in source pixels: numbers or tensors ``(...)`` that broadcast.
        dtype, device: of the result; by default those of a tensor input, else the default float dtype on CPU.

    Returns:
        ``(..., 3, 3)`` with x' = x − x0, y' = y − y0.
    """
    x0 = _as_tensor(x0, dtype, device)
    y0 = _as_tensor(y0, dtype, device).to(x0)
    one = torch.ones_like(x0)
    return _affine_matrix(one, one, -x0, -y0)


def transform_points(A: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Map pixel points by a 3×3 matrix in homogeneous coordinates.

    Args:
        A: ``(..., 3, 3)`` pixel map, e.g. from :func:`resize_matrix` / :func:`crop_matrix`; a projective A
            (last row not (0, 0, 1)) is handled by dividing by the third coordinate.
        pts: ``(..., N, 2)`` pixel points (x, y) of the source image; leading dims broadcast with ``A``'s.

    Returns:
        ``(..., N, 2)`` the same points in pixels of the mapped image.
    """
    if A.shape[-2:] != (3, 3):
        raise ValueError(f"A must be a (..., 3, 3) tensor, got shape {tuple(A.shape)}")
    if pts.shape[-1:] != (2,):
        raise ValueError(f"pts must be a (..., N, 2) tensor, got shape {tuple(pts.shape)}")
    mapped = pts @ A[..., :2, :2].mT + A[..., None, :2, 2]
    w = pts @ A[..., 2:, :2].mT + A[..., None, 2:, 2]
    return mapped / w


@lru_cache(maxsize=256)
def _resize_map(wh: tuple[int, int], size: int) -> np.ndarray:
    """``(3, 3)`` float64 :func:`resize_matrix` of ``wh`` to ``size`` x ``size`` (a dataset has few source sizes)."""
    A = resize_matrix(wh, (size, size), dtype=torch.float64).numpy()
    A.flags.writeable = False  # shared by every call with these sizes
    return A


def resize_crop_map(wh: tuple[int, int], size: int, x0: int, y0: int) -> np.ndarray:
    """``(3, 3)`` float64 map from a ``wh`` = ``(W, H)`` image to the crop at ``(x0, y0)`` of its ``size`` resize.

    ``crop_matrix(x0, y0) @ resize_matrix(wh, (size, size))``: the resize's scale and its shift minus ``(x0, y0)``,
    the same numbers as that product.
    """
    A = _resize_map(tuple(wh), size).copy()
    A[0, 2] -= x0
    A[1, 2] -= y0
    return A


def inverse_axis_map(A: np.ndarray) -> np.ndarray:
    """``(3, 3)`` inverse of an axis-aligned pixel map x' = sx·x + tx, y' = sy·y + ty (a resize then a crop)."""
    sx, sy = A[0, 0], A[1, 1]
    return np.array([[1.0 / sx, 0.0, -A[0, 2] / sx], [0.0, 1.0 / sy, -A[1, 2] / sy], [0.0, 0.0, 1.0]])


def map_points(A: np.ndarray, pts: np.ndarray | Sequence) -> np.ndarray:
    """``(N, 2)`` float64 pixels mapped by an axis-aligned map (:func:`resize_crop_map`): x' = sx·x + tx,
    y' = sy·y + ty, the same operations (and so the same float64 numbers) as :func:`transform_points` for such
    a map."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
    return pts * A[(0, 1), (0, 1)] + A[:2, 2]


def points_in_crop(pts1: np.ndarray, pts2: np.ndarray, crop_size: int) -> np.ndarray:
    """``(N,)`` bool: both points inside a ``crop_size`` image (pixel centres span [-0.5, crop_size - 0.5])."""
    both = np.concatenate([pts1, pts2], axis=-1)  # (N, 4): one pass over both views' coordinates
    return ((both >= -0.5) & (both <= crop_size - 0.5)).all(axis=-1)
