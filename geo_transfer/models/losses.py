"""Training losses of the two tasks (paper Sec. 3)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from geo_transfer.geometry.epipolar import symmetric_epipolar_error


def rigid_loss(pred: Tensor, target: Tensor, alpha: float = 10.0, delta: float = 1.0) -> dict[str, Tensor]:
    """``L = MSE(theta) + Huber(theta) + alpha * (MSE(s) + Huber(s))`` on normalized parameters.

    Args:
        pred, target: ``(B, 3)`` normalized (angle, tx, ty) in [-1, 1].
        alpha: weight of the shift terms (paper: 10).
        delta: Huber threshold, in normalized units.

    Returns:
        ``{"loss", "angle", "shift"}`` scalars.
    """
    angle = F.mse_loss(pred[:, 0], target[:, 0]) + F.huber_loss(pred[:, 0], target[:, 0], delta=delta)
    shift = F.mse_loss(pred[:, 1:], target[:, 1:]) + F.huber_loss(pred[:, 1:], target[:, 1:], delta=delta)
    return {"loss": angle + alpha * shift, "angle": angle, "shift": shift}


def fundamental_loss(
    F_pred: Tensor,
    F_true: Tensor,
    pts1: Tensor,
    pts2: Tensor,
    mask: Tensor,
    alpha: float = 1.0,
    beta: float = 10.0,
    delta: float = 1.0,
) -> dict[str, Tensor]:
    """``L = MSE(F_hat, F) + alpha * Huber(F_hat, F) + beta * SED(F_hat; pts)``.

    Args:
        F_pred, F_true: ``(B, 3, 3)`` normalized fundamental matrices (same sign convention).
        pts1, pts2: ``(B, N, 2)`` correspondences in pixels of the network input images.
        mask: ``(B, N)`` valid points; the SED term is averaged over valid points only.
        alpha, beta: weights (paper: 1 and 10; the authors' public code uses beta = 0.5).
        delta: Huber threshold.

    Returns:
        ``{"loss", "mse", "huber", "sed_loss"}`` scalars. ``sed_loss`` (logged ``train/sed_loss``) is the SED term
        before its weight, in squared pixels, averaged over all valid points of the batch; the metric ``val/sed``
        averages per pair first, so the two differ when pairs have different numbers of points.
    """
    mse = F.mse_loss(F_pred, F_true)
    huber = F.huber_loss(F_pred, F_true, delta=delta)
    # Padded points are zeroed before the error, as geometry.epipolar does for its masked means, so
    # whatever they hold can never send a NaN gradient back to F.
    valid = mask[..., None]
    err = symmetric_epipolar_error(F_pred, torch.where(valid, pts1, 0.0), torch.where(valid, pts2, 0.0))
    sed = torch.where(mask, err, torch.zeros_like(err)).sum() / mask.sum().clamp_min(1)
    return {"loss": mse + alpha * huber + beta * sed, "mse": mse, "huber": huber, "sed_loss": sed}
