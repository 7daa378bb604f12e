"""The pose errors two-view evaluations report, of the relative pose an F estimate gives.

The pose of an F is recovered by :func:`~geo_transfer.geometry.essential.recover_pose` (E = K2ᵀ F K1 and the
cheirality check). The errors are those of SuperGlue, LoFTR and LightGlue evaluations:

- rotation error: the angle of R_estᵀ R_gt, degrees;
- translation error: the angle between the directions of t_est and t_gt, degrees, sign-agnostic (min(θ, 180° − θ)),
  since E fixes t only up to scale and sign;
- pose AUC at a threshold τ: the area under the recall curve of max(rotation, translation) error on [0, τ],
  divided by τ (1 when every error is 0, 0 when none is below τ).

Conventions follow :mod:`~geo_transfer.geometry.fundamental`: x2ᵀ F x1 = 0 in pixels, X2 = R X1 + t.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor

from geo_transfer.geometry.essential import recover_pose

#: Thresholds (degrees) of the pose AUCs every F run reports (SuperGlue's).
AUC_THRESHOLDS_DEG = (5, 10, 20)


def rotation_error_deg(R_est: Tensor, R_gt: Tensor) -> Tensor:
    """Angle of the rotation R_estᵀ R_gt, degrees in [0, 180].

    Computed as atan2(‖axis·sin θ‖, cos θ) from the antisymmetric part and the trace, which stays accurate for
    tiny angles where arccos((tr − 1) / 2) loses half the digits.

    Args:
        R_est, R_gt: ``(..., 3, 3)`` rotations.

    Returns:
        ``(...)`` degrees.
    """
    D = R_est.mT @ R_gt
    cos = (D.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    w = torch.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]], -1)
    sin = torch.linalg.vector_norm(w, dim=-1) / 2
    return torch.rad2deg(torch.atan2(sin, cos))


def translation_error_deg(t_est: Tensor, t_gt: Tensor) -> Tensor:
    """Sign-agnostic angle between two translation directions, degrees in [0, 90].

    Args:
        t_est, t_gt: ``(..., 3)``, any nonzero length (a zero vector gives NaN).

    Returns:
        ``(...)`` degrees, min(θ, 180° − θ) for the angle θ between the vectors.
    """
    cross = torch.linalg.vector_norm(torch.linalg.cross(t_est, t_gt, dim=-1), dim=-1)
    dot = (t_est * t_gt).sum(-1).abs()
    angle = torch.rad2deg(torch.atan2(cross, dot))
    zero = (torch.linalg.vector_norm(t_est, dim=-1) == 0) | (torch.linalg.vector_norm(t_gt, dim=-1) == 0)
    return angle.masked_fill(zero, float("nan"))


def pose_errors(
    F: Tensor, K1: Tensor, K2: Tensor, R_gt: Tensor, t_gt: Tensor, pts1: Tensor, pts2: Tensor,
    mask: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Rotation and translation-direction errors of the poses recovered from a batch of F estimates.

    Args:
        F: ``(B, 3, 3)`` estimates in pixels of the two images (a NaN F is a failed estimate).
        K1, K2: ``(B, 3, 3)`` intrinsics of those images, pixels.
        R_gt, t_gt: ``(B, 3, 3)``, ``(B, 3)`` ground-truth relative pose, X2 = R X1 + t (t in world units).
        pts1, pts2: ``(B, N, 2)`` correspondences in pixels, used for the cheirality check only.
        mask: ``(B, N)`` bool, the valid (unpadded) points; ``None`` = all.

    Returns:
        rot_err, t_err: ``(B,)`` float64 degrees; ``inf`` for a pair whose pose could not be recovered (failed
        estimate, fewer than :data:`~geo_transfer.geometry.essential.MIN_POSE_POINTS` points), NaN for t_err where t_gt is zero.
    """
    B = len(F)
    if mask is None:
        mask = torch.ones(pts1.shape[:2], dtype=torch.bool, device=pts1.device)
    rot = torch.full((B,), float("inf"), dtype=torch.float64)
    trans = torch.full((B,), float("inf"), dtype=torch.float64)
    R_gt, t_gt = R_gt.detach().double().cpu(), t_gt.detach().double().cpu()
    for i in range(B):
        m = mask[i].cpu()
        pose = recover_pose(F[i].detach(), K1[i], K2[i], pts1[i].cpu()[m], pts2[i].cpu()[m])
        if pose is None:
            continue
        R, t = (torch.from_numpy(a) for a in pose)
        rot[i] = rotation_error_deg(R, R_gt[i])
        trans[i] = translation_error_deg(t, t_gt[i])
    return rot, trans


def pose_auc(errors: Sequence[float] | np.ndarray | Tensor, thresholds: Sequence[float] = AUC_THRESHOLDS_DEG) -> list[float]:
    """Area under the recall curve of pose errors up to each threshold, normalized by it (SuperGlue's).

    The recall at error e is the fraction of pairs with an error <= e; the curve is the step function through
    the sorted errors, joined linearly as in SuperGlue's ``pose_auc`` (trapezoids between consecutive errors).
    A failed pair counts with an infinite error: it lowers every AUC.

    Args:
        errors: ``(M,)`` degrees, ``inf`` allowed, no NaN.
        thresholds: degrees.

    Returns:
        One AUC in [0, 1] per threshold; NaN for every threshold when ``errors`` is empty.
    """
    e = np.sort(np.asarray(errors, dtype=np.float64).reshape(-1))
    if np.isnan(e).any():
        raise ValueError("pose_auc: errors contain NaN; drop the pairs without a pose error first")
    if len(e) == 0:
        return [float("nan")] * len(thresholds)
    recall = np.arange(1, len(e) + 1) / len(e)
    e, recall = np.r_[0.0, e], np.r_[0.0, recall]
    out = []
    for thr in thresholds:
        last = int(np.searchsorted(e, thr))
        r = np.r_[recall[:last], recall[last - 1]]
        x = np.r_[e[:last], thr]
        out.append(float(np.trapezoid(r, x) / thr))
    return out
