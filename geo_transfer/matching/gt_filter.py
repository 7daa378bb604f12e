"""Filtering matches by a ground-truth F: the symmetric epipolar distance of each match under the known geometry."""

from __future__ import annotations

import numpy as np
import torch

from geo_transfer.geometry.epipolar import symmetric_epipolar_error
from geo_transfer.geometry.fundamental import normalize_fundamental, transform_fundamental
from geo_transfer.geometry.image_transforms import transform_points
from geo_transfer.matching.features import Points


def filter_by_gt(
    F: np.ndarray | torch.Tensor,
    pts1: np.ndarray,
    pts2: np.ndarray,
    threshold: float,
    A1: np.ndarray | torch.Tensor | None = None,
    A2: np.ndarray | torch.Tensor | None = None,
) -> Points:
    """Keep the matches whose squared symmetric epipolar distance under the GT F is below ``threshold``.

    Args:
        F: ``(3, 3)`` ground-truth F of the images the points are in, x2ᵀ F x1 = 0.
        pts1, pts2: ``(N, 2)`` pixels of image 1 and image 2.
        threshold: largest kept squared SED, pixels² of the images mapped by ``A1``/``A2`` (of the original
            images when they are ``None``).
        A1, A2: optional ``(3, 3)`` pixel maps (e.g. :func:`resize_matrix` to 256 x 256) under which the
            distance is measured, so that one threshold means the same at any source resolution.

    Returns:
        The kept ``pts1``, ``pts2`` (unmapped, in the input's order and dtype).
    """
    if len(pts1) != len(pts2):
        raise ValueError(f"pts1 and pts2 must have the same length, got {len(pts1)} and {len(pts2)}")
    if len(pts1) == 0:
        return pts1, pts2
    F = torch.as_tensor(F, dtype=torch.float64)
    p1 = torch.as_tensor(np.asarray(pts1), dtype=torch.float64)
    p2 = torch.as_tensor(np.asarray(pts2), dtype=torch.float64)
    if A1 is not None or A2 is not None:
        A1 = torch.eye(3, dtype=torch.float64) if A1 is None else torch.as_tensor(A1, dtype=torch.float64)
        A2 = torch.eye(3, dtype=torch.float64) if A2 is None else torch.as_tensor(A2, dtype=torch.float64)
        F = transform_fundamental(F, A1, A2)
        p1, p2 = transform_points(A1, p1), transform_points(A2, p2)
    # Unit norm first: the distance's eps guard is sized for a normalized F, and a raw F can be ~1e-6.
    keep = (symmetric_epipolar_error(normalize_fundamental(F), p1, p2) < threshold).numpy()
    return pts1[keep], pts2[keep]
