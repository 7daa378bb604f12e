"""Pinhole cameras: projection matrices, camera poses and the relative pose of two views.

Conventions:
    - Camera frames follow OpenCV: x right, y down, z forward (points in front of a camera have z > 0).
    - Pixel coordinates: x right, y down, (0, 0) the center of the top-left pixel (see ``image_transforms``).
    - A projection matrix ``P = K [R | t]`` (3×4) maps homogeneous world points to homogeneous pixels; ``R, t``
      are world-to-camera, X_cam = R X_world + t.
    - A pose ``T_c2w`` (4×4) maps camera coordinates to world coordinates, X_world = T_c2w X_cam.
    - The relative pose ``(R, t)`` of two views maps camera-1 coordinates to camera-2: X2 = R X1 + t.
    - Lengths (t, camera centres, baselines) are in the world units of the input (metres for KITTI, Blender
      units for SceneFlow).

All torch functions broadcast over leading dims ``(...)`` and work in float32 and float64.
"""

from __future__ import annotations

import numpy as np
import torch


def skew(v: torch.Tensor) -> torch.Tensor:
    """The cross-product matrix [v]×, with [v]× w = v × w.

    Args:
        v: ``(..., 3)``.

    Returns:
        ``(..., 3, 3)`` antisymmetric.
    """
    if v.shape[-1:] != (3,):
        raise ValueError(f"v must be a (..., 3) tensor, got shape {tuple(v.shape)}")
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    rows = [zero, -z, y, z, zero, -x, -y, x, zero]
    return torch.stack(rows, dim=-1).reshape(*v.shape[:-1], 3, 3)


def _check_projection(P: torch.Tensor) -> None:
    if P.shape[-2:] != (3, 4):
        raise ValueError(f"P must be a (..., 3, 4) projection matrix, got shape {tuple(P.shape)}")


def decompose_projection(P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Split a finite projection matrix into intrinsics and world-to-camera extrinsics, P ∝ K [R | t].

    The left 3×3 block is factored by an RQ decomposition. Its signs are fixed so that diag(K) > 0 and
    det(R) = +1, which also resolves the overall sign of P (P and −P give the same K, R, t), and K is scaled to
    K[2, 2] = 1. For KITTI's rectified P0..P3 this gives R = I and t = K⁻¹ P[:, 3]; for P1,
    t = (P1[0, 3] / fx, 0, 0) = (−baseline, 0, 0).

    Args:
        P: ``(..., 3, 4)`` projection matrices, any nonzero scale, mapping world units to pixels.

    Returns:
        K: ``(..., 3, 3)`` upper-triangular intrinsics in pixels, positive diagonal, K[2, 2] = 1.
        R: ``(..., 3, 3)`` world-to-camera rotation, det +1.
        t: ``(..., 3)`` world-to-camera translation in world units.

    Raises:
        ValueError: if the shape is wrong or the left 3×3 block is singular (a camera at infinity).
    """
    _check_projection(P)
    M = P[..., :3]
    det = torch.linalg.det(M)
    if not bool((det != 0).all() and det.isfinite().all()):
        raise ValueError(
            f"P's left 3x3 block must be invertible (a finite camera); its determinants are {det}"
        )
    # P and −P are the same camera; with det(M) > 0 the RQ factors below have det(R) = +1.
    P = P * torch.sign(det)[..., None, None]
    M = P[..., :3]

    # RQ from QR: with J the row-reversal, (J M)ᵀ = Q U gives M = (J Uᵀ J)(J Qᵀ), upper-triangular times orthogonal.
    flip = torch.arange(2, -1, -1, device=P.device)
    Q, U = torch.linalg.qr(M[..., flip, :].mT)
    K = U.mT[..., flip, :][..., :, flip]
    R = Q.mT[..., flip, :]
    # K D and D R with D = diag(sign(diag K)) keep the product and make diag(K) positive.
    d = torch.sign(torch.diagonal(K, dim1=-2, dim2=-1))
    K = K * d[..., None, :]
    R = R * d[..., :, None]
    t = torch.linalg.solve(K, P[..., 3:]).squeeze(-1)
    return K / K[..., 2:, 2:], R, t


def camera_center(P: torch.Tensor) -> torch.Tensor:
    """The camera centre C of a finite projection matrix, P [C; 1] = 0.

    Args:
        P: ``(..., 3, 4)``, any nonzero scale.

    Returns:
        ``(..., 3)`` in world units.
    """
    _check_projection(P)
    return -torch.linalg.solve(P[..., :3], P[..., 3:]).squeeze(-1)


def stereo_baseline(P0: torch.Tensor, P1: torch.Tensor) -> torch.Tensor:
    """The distance between the centres of two cameras given by their projection matrices.

    For KITTI's rectified ``P0`` and ``P1`` this is b = −P1[0, 3] / P1[0, 0].

    Args:
        P0, P1: ``(..., 3, 4)`` projection matrices in the same world frame.

    Returns:
        ``(...)`` baseline in world units.
    """
    return torch.linalg.vector_norm(camera_center(P1) - camera_center(P0), dim=-1)


def pose_to_matrix(P34: torch.Tensor) -> torch.Tensor:
    """Complete a 3×4 rigid transform [R | t] (e.g. a row of KITTI ``poses/NN.txt``) to a 4×4 matrix.

    Args:
        P34: ``(..., 3, 4)``.

    Returns:
        ``(..., 4, 4)`` with last row (0, 0, 0, 1).
    """
    if P34.shape[-2:] != (3, 4):
        raise ValueError(f"P34 must be a (..., 3, 4) tensor, got shape {tuple(P34.shape)}")
    last = torch.zeros_like(P34[..., :1, :])
    last[..., 0, 3] = 1
    return torch.cat([P34, last], dim=-2)


def _check_pose(T: torch.Tensor, name: str) -> None:
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must be a (..., 4, 4) pose matrix, got shape {tuple(T.shape)}")


def relative_pose(T1_c2w: torch.Tensor, T2_c2w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The relative pose of view 2 with respect to view 1 from their camera-to-world poses.

    With X_world = T1 X1 = T2 X2, camera-1 coordinates map to camera-2 by X2 = T2⁻¹ T1 X1 = R X1 + t. For KITTI,
    the poses are the rows of ``poses/NN.txt`` (camera-0-to-world, OpenCV frames) completed by
    :func:`pose_to_matrix`.

    Args:
        T1_c2w, T2_c2w: ``(..., 4, 4)`` rigid camera-to-world poses (orthonormal rotation part).

    Returns:
        R: ``(..., 3, 3)`` rotation from camera 1 to camera 2.
        t: ``(..., 3)`` translation in world units; the centre of camera 1 seen from camera 2.
    """
    _check_pose(T1_c2w, "T1_c2w")
    _check_pose(T2_c2w, "T2_c2w")
    R1, t1 = T1_c2w[..., :3, :3], T1_c2w[..., :3, 3]
    R2, t2 = T2_c2w[..., :3, :3], T2_c2w[..., :3, 3]
    # The inverse of a rigid transform is [R2ᵀ | −R2ᵀ t2]; transposing avoids a general matrix inverse.
    R = R2.mT @ R1
    t = ((t1 - t2)[..., None, :] @ R2).squeeze(-2)
    return R, t


# Blender cameras look down their −z axis with y up; OpenCV cameras look down +z with y down. Both have x right,
# so the OpenCV axes are Blender's (x, −y, −z).
def stereo_relative_pose(
    cam1: tuple[np.ndarray, np.ndarray, np.ndarray], cam2: tuple[np.ndarray, np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` with X2 = R X1 + t from two world-to-camera cameras ``(K, R_i, t_i)`` of one frame.

    Args:
        cam1, cam2: ``(K, R, t)`` of each camera, ``(3, 3)``, ``(3, 3)``, ``(3,)`` float64 numpy arrays
            (:func:`decompose_projection` of a rig's projection matrices); the intrinsics are not used.

    Returns:
        ``(3, 3)`` R = R2 R1ᵀ and ``(3,)`` t = t2 − R t1, in the world units of the inputs.
    """
    (_, R1, t1), (_, R2, t2) = cam1, cam2
    R = R2 @ R1.T
    return R, t2 - R @ t1


_BLENDER_TO_OPENCV = (1.0, -1.0, -1.0, 1.0)


def blender_to_opencv(T_c2w: torch.Tensor) -> torch.Tensor:
    """Convert a camera-to-world pose from Blender's camera frame to OpenCV's.

    SceneFlow's ``camera_data.txt`` stores 4×4 camera-to-world matrices of Blender cameras (x right, y up, looking
    down −z). The columns of a camera-to-world rotation are the camera axes in world coordinates, so the OpenCV
    camera (x right, y down, z forward) at the same place is obtained by negating the y and z columns, i.e. by
    right-multiplying diag(1, −1, −1, 1). The world frame and the camera centre are unchanged.

    Args:
        T_c2w: ``(..., 4, 4)`` Blender camera-to-world pose.

    Returns:
        ``(..., 4, 4)`` OpenCV camera-to-world pose of the same camera.
    """
    _check_pose(T_c2w, "T_c2w")
    flip = T_c2w.new_tensor(_BLENDER_TO_OPENCV)
    return T_c2w * flip
