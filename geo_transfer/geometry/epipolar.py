"""Epipolar errors of point correspondences under a fundamental matrix, per point and averaged per pair.

Conventions:
    - ``x2ᵀ F x1 = 0``: ``pts1`` are in image 1, ``pts2`` in image 2, the matrix comes first in every signature.
    - Points are ``(..., N, 2)`` pixels (x right, y down, (0, 0) the centre of the top-left pixel), used as
      homogeneous (x, y, 1).
    - Errors are in the pixels of the images the points are in (for the network: its 224×224 input); the squared
      errors (SED, Sampson) are pixels².
    - With l2 = F x1 = (a2, b2, c2), the epipolar line of x1 in image 2, and l1 = Fᵀ x2 = (a1, b1, c1) and
      r = x2ᵀ F x1, the squared distance of x2 to l2 is r² / (a2² + b2²) and that of x1 to l1 is r² / (a1² + b1²).
    - ``eps`` is added to the squared line norms a² + b², which are in the units of F²: with F of unit
      Frobenius norm on images of a few hundred pixels, a² + b² is ~1e-5 or more except for points within a few
      pixels of an epipole (where the line is undefined), so the default 1e-8 is a guard, not a bias.

Per-pair distances average over the valid points of each pair (``mask``); a pair without a valid point is NaN,
which callers must skip. They are differentiable w.r.t. F and the points, and masked points (even NaN ones) and
empty pairs give zero, never NaN, gradients.
"""

from __future__ import annotations

import torch


def _epipolar_terms(
    F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Residual r = x2ᵀ F x1 ``(..., N)`` and the squared line norms a² + b² of Fᵀx2 and F x1 ``(..., N)``."""
    if F.shape[-2:] != (3, 3):
        raise ValueError(f"F must be a (..., 3, 3) tensor, got shape {tuple(F.shape)}")
    for name, pts in (("pts1", pts1), ("pts2", pts2)):
        if pts.shape[-1:] != (2,):
            raise ValueError(f"{name} must be a (..., N, 2) tensor of pixels, got shape {tuple(pts.shape)}")
    x1 = torch.cat([pts1, torch.ones_like(pts1[..., :1])], dim=-1)
    x2 = torch.cat([pts2, torch.ones_like(pts2[..., :1])], dim=-1)
    line2 = x1 @ F.mT  # rows are F x1: lines in image 2
    line1 = x2 @ F  # rows are Fᵀ x2: lines in image 1
    r = (x2 * line2).sum(dim=-1)
    return r, line1[..., :2].square().sum(dim=-1), line2[..., :2].square().sum(dim=-1)


def epipolar_residual(F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor) -> torch.Tensor:
    """The signed algebraic residual x2ᵀ F x1 of each correspondence.

    Args:
        F: ``(..., 3, 3)`` fundamental matrix, x2ᵀ F x1 = 0.
        pts1: ``(..., N, 2)`` pixels in image 1.
        pts2: ``(..., N, 2)`` pixels in image 2.

    Returns:
        ``(..., N)`` in the units of F times pixels²; depends on the scale of F.
    """
    return _epipolar_terms(F, pts1, pts2)[0]


def algebraic_error(F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor) -> torch.Tensor:
    """|x2ᵀ F x1| of each correspondence; shapes as :func:`epipolar_residual`. Depends on the scale of F."""
    return epipolar_residual(F, pts1, pts2).abs()


def symmetric_epipolar_error(
    F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor, eps: float = 1e-8
) -> torch.Tensor:
    """Squared symmetric epipolar distance (SED) of each correspondence.

    r² · (1 / (‖(F x1)_{1,2}‖² + eps) + 1 / (‖(Fᵀ x2)_{1,2}‖² + eps)): the squared distance of x2 to the epipolar
    line of x1 plus that of x1 to the epipolar line of x2.

    Args:
        F: ``(..., 3, 3)`` fundamental matrix, x2ᵀ F x1 = 0.
        pts1: ``(..., N, 2)`` pixels in image 1.
        pts2: ``(..., N, 2)`` pixels in image 2.
        eps: added to each squared line norm (units of F²).

    Returns:
        ``(..., N)`` pixels².
    """
    r, norm1, norm2 = _epipolar_terms(F, pts1, pts2)
    return r.square() * (1.0 / (norm1 + eps) + 1.0 / (norm2 + eps))


def sampson_error(F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Squared Sampson distance of each correspondence, r² / (‖(F x1)_{1,2}‖² + ‖(Fᵀ x2)_{1,2}‖² + eps).

    The first-order approximation of the smallest squared displacement of both points that satisfies the
    epipolar constraint. Shapes and units as :func:`symmetric_epipolar_error`.
    """
    r, norm1, norm2 = _epipolar_terms(F, pts1, pts2)
    return r.square() / (norm1 + norm2 + eps)


def re1_error(F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """The authors' "RE1" of each correspondence: r² over the summed squared norms of the two *normalized* lines.

    Their ``EpipolarGeometry.get_RE1_distance`` divides r² = (x2ᵀ F x1)² by ‖l̂1_{1,2}‖² + ‖l̂2_{1,2}‖² + eps, where
    ``compute_epipolar_lines`` has already divided each line by √(a² + b² + eps): the denominator is 2 (less a term
    of order eps / (a² + b²)) and RE1 ≈ r² / 2, half the squared algebraic error — not the Sampson error
    (:func:`sampson_error`), which divides by the unnormalized norms. Like :func:`algebraic_error` it depends on the
    scale of F (theirs and ours: unit Frobenius norm). Shapes as :func:`symmetric_epipolar_error`; units of F² times
    pixels⁴.
    """
    r, norm1, norm2 = _epipolar_terms(F, pts1, pts2)
    unit = norm1 / (norm1 + eps) + norm2 / (norm2 + eps)  # ‖l / √(a² + b² + eps)‖² of each line, summed
    return r.square() / (unit + eps)


def _masked_mean(
    error, F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor, mask: torch.Tensor | None, **kwargs
) -> torch.Tensor:
    """Mean of the per-point ``error(F, pts1, pts2, **kwargs)`` over the valid points; NaN for an empty pair."""
    if mask is None:
        return error(F, pts1, pts2, **kwargs).mean(dim=-1)
    if mask.dtype != torch.bool:
        raise ValueError(f"mask must be a boolean (..., N) tensor, got dtype {mask.dtype}")
    # Masked points are replaced before the error is computed: torch.where alone would still pass 0 · inf = NaN
    # gradients back from invalid (e.g. NaN-filled) points.
    valid = mask[..., None]
    pts1 = torch.where(valid, pts1, torch.zeros_like(pts1))
    pts2 = torch.where(valid, pts2, torch.zeros_like(pts2))
    per_point = error(F, pts1, pts2, **kwargs)
    per_point, mask = torch.broadcast_tensors(per_point, mask)
    count = mask.sum(dim=-1)
    total = torch.where(mask, per_point, torch.zeros_like(per_point)).sum(dim=-1)
    # Dividing by at least 1 keeps the gradient of an empty pair finite; the NaN is put in afterwards.
    mean = total / count.clamp_min(1)
    return torch.where(count > 0, mean, torch.full_like(mean, float("nan")))


def symmetric_epipolar_distance(
    F: torch.Tensor,
    pts1: torch.Tensor,
    pts2: torch.Tensor,
    mask: torch.Tensor | None = None,
    eps: float = 1e-8,
) -> torch.Tensor:
    """Mean squared symmetric epipolar distance (SED) of the valid correspondences of each pair.

    Args:
        F: ``(..., 3, 3)`` fundamental matrix, x2ᵀ F x1 = 0.
        pts1: ``(..., N, 2)`` pixels in image 1.
        pts2: ``(..., N, 2)`` pixels in image 2.
        mask: optional boolean ``(..., N)``, True for valid points; masked points may hold any value.
        eps: as in :func:`symmetric_epipolar_error`.

    Returns:
        ``(...)`` pixels²; NaN for a pair without a valid point.
    """
    return _masked_mean(symmetric_epipolar_error, F, pts1, pts2, mask, eps=eps)


def sampson_distance(
    F: torch.Tensor,
    pts1: torch.Tensor,
    pts2: torch.Tensor,
    mask: torch.Tensor | None = None,
    eps: float = 1e-8,
) -> torch.Tensor:
    """Mean squared Sampson distance of the valid correspondences of each pair.

    Shapes, units and the NaN of an empty pair as :func:`symmetric_epipolar_distance`.
    """
    return _masked_mean(sampson_error, F, pts1, pts2, mask, eps=eps)


def algebraic_distance(
    F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean |x2ᵀ F x1| of the valid correspondences of each pair; depends on the scale of F.

    Shapes and the NaN of an empty pair as :func:`symmetric_epipolar_distance`.
    """
    return _masked_mean(algebraic_error, F, pts1, pts2, mask)
