"""The essential matrix and the relative pose: E from (R, t), F from (K1, K2, R, t), E from F, and (R, t) from E.

Conventions (as :mod:`~geo_transfer.geometry.fundamental`):
    - ``x2ᵀ F x1 = 0`` for homogeneous pixels x1 of image 1 and x2 of image 2.
    - ``x̂2ᵀ E x̂1 = 0`` for normalized camera coordinates x̂ = K⁻¹ x.
    - The relative pose (R, t) maps camera-1 coordinates to camera-2, X2 = R X1 + t (OpenCV camera frames).

An F estimate with known intrinsics gives E = K2ᵀ F K1, which decomposes into four (R, t) candidates; the one
that puts the pair's correspondences in front of both cameras (cheirality) is the recovered pose
(:func:`recover_pose`, ``cv2.recoverPose``).
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from geo_transfer.geometry.camera import skew
from geo_transfer.geometry.fundamental import check_3x3
from geo_transfer.geometry.image_transforms import transform_points

#: Fewest correspondences the cheirality check is run on (E has five degrees of freedom).
MIN_POSE_POINTS = 5


def essential_from_pose(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """The essential matrix E = [t]× R of the relative pose X2 = R X1 + t.

    Args:
        R: ``(..., 3, 3)`` rotation from camera 1 to camera 2.
        t: ``(..., 3)`` translation, world units; only its direction matters for the epipolar constraint.

    Returns:
        ``(..., 3, 3)`` E, with ‖E‖_F = √2 ‖t‖ (not normalized).
    """
    check_3x3(R, "R")
    return skew(t) @ R


def fundamental_from_pose(
    K1: torch.Tensor, K2: torch.Tensor, R: torch.Tensor, t: torch.Tensor
) -> torch.Tensor:
    """The fundamental matrix F = K2⁻ᵀ [t]× R K1⁻¹ of two calibrated views.

    A zero translation gives F = 0 (no epipolar geometry); see :func:`~geo_transfer.geometry.fundamental.check_nondegenerate`.

    Args:
        K1, K2: ``(..., 3, 3)`` intrinsics of image 1 and image 2, pixels.
        R: ``(..., 3, 3)`` rotation from camera 1 to camera 2.
        t: ``(..., 3)`` translation from camera 1 to camera 2, X2 = R X1 + t.

    Returns:
        ``(..., 3, 3)`` F in pixels of the two images, not normalized.
    """
    check_3x3(K1, "K1")
    check_3x3(K2, "K2")
    return torch.linalg.inv(K2).mT @ essential_from_pose(R, t) @ torch.linalg.inv(K1)


def essential_from_fundamental(F: Tensor, K1: Tensor, K2: Tensor) -> Tensor:
    """E = K2ᵀ F K1: the essential matrix of normalized camera coordinates x̂ = K⁻¹ x.

    Args:
        F: ``(..., 3, 3)`` in pixels of the two images, any scale.
        K1, K2: ``(..., 3, 3)`` intrinsics of those images, pixels (for a crop of a resize: A_i K_i).

    Returns:
        ``(..., 3, 3)`` E, the scale of F.
    """
    return K2.mT @ F @ K1


def recover_pose(
    F: np.ndarray | Tensor, K1: np.ndarray | Tensor, K2: np.ndarray | Tensor, pts1: np.ndarray | Tensor,
    pts2: np.ndarray | Tensor,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The relative pose of one pair from its F, intrinsics and correspondences.

    The points are mapped to normalized camera coordinates with their own K, so K1 and K2 may differ (the two
    crops of a non-uniform resize, or two cameras); ``cv2.recoverPose`` then picks, of the four decompositions
    of E, the one with the most triangulated points in front of both cameras.

    Args:
        F: ``(3, 3)`` in pixels, x2ᵀ F x1 = 0, any scale.
        K1, K2: ``(3, 3)`` intrinsics, pixels.
        pts1, pts2: ``(N, 2)`` correspondences in pixels of image 1 and image 2, N >= :data:`MIN_POSE_POINTS`.

    Returns:
        ``(R, t)``: ``(3, 3)`` rotation and ``(3,)`` unit translation direction, X2 = R X1 + t (up to the scale
        of t); ``None`` when F is not finite or zero, or there are too few points.
    """
    F, K1, K2, pts1, pts2 = (torch.as_tensor(np.asarray(a) if not isinstance(a, Tensor) else a).double().cpu()
                              for a in (F, K1, K2, pts1, pts2))
    if len(pts1) < MIN_POSE_POINTS or not bool(torch.isfinite(F).all()) or float(F.abs().max()) == 0:
        return None
    E = essential_from_fundamental(F, K1, K2)
    E = E / torch.linalg.matrix_norm(E)
    x1 = transform_points(torch.linalg.inv(K1), pts1).numpy()
    x2 = transform_points(torch.linalg.inv(K2), pts2).numpy()
    _, R, t, _ = cv2.recoverPose(E.numpy(), x1, x2, np.eye(3))
    return R, t.reshape(3)
