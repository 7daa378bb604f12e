"""Training losses of the two tasks (paper: the loss functions of the rigid and F sections, Appendix A)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from geo_transfer.errors import ConfigError
from geo_transfer.geometry.epipolar import symmetric_epipolar_error
from geo_transfer.geometry.fundamental import normalize_fundamental, to_normalized_frame

#: ``task.loss.frame``: the coordinates the MSE and Huber terms compare F in. ``normalized``: Hartley's
#: (:func:`~geo_transfer.geometry.fundamental.hartley_matrix`), where the nine entries of a real F are of similar
#: size; ``pixel``: pixels of the input (the authors'), where the unit-norm F is almost all third row and column
#: (the upper-left 2 × 2 block, ~1/f² of F33, weighs ~1e-4 in the squared error).
LOSS_FRAMES = ("normalized", "pixel")
#: ``task.loss.sign``: ``align``: each target's sign is flipped to the prediction's (F and −F are one geometry, so
#: the terms are min(‖F̂ − F‖, ‖F̂ + F‖)); ``fixed``: both keep the sign of
#: :func:`~geo_transfer.geometry.fundamental.normalize_fundamental` (the pixel-frame rule; in the normalized
#: frame its reference flips the sign of F's whose epipoles lie near the image centre).
LOSS_SIGNS = ("align", "fixed")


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
    frame: str = "pixel",
    sign: str = "fixed",
    image_size: int | None = None,
) -> dict[str, Tensor]:
    """``L = MSE(F_hat, F) + alpha * Huber(F_hat, F) + beta * SED(F_hat; pts)``.

    Args:
        F_pred, F_true: ``(B, 3, 3)`` normalized fundamental matrices in pixels of the input (same sign convention).
        pts1, pts2: ``(B, N, 2)`` correspondences in pixels of the network input images.
        mask: ``(B, N)`` valid points; the SED term is averaged over valid points only.
        alpha, beta: weights (paper: 1 and 10; the authors' public code uses beta = 0.5).
        delta: Huber threshold.
        frame: one of :data:`LOSS_FRAMES`, where the MSE and Huber terms compare F (both F's are mapped there and
            normalized again); the SED term is always in pixels. Default ``pixel``, the authors' (and that of
            checkpoints written before ``task.loss.frame`` existed); ``conf/task/fmatrix.yaml`` picks ``normalized``.
        sign: one of :data:`LOSS_SIGNS` (default ``fixed``, the authors').
        image_size: side of the square input, pixels (needed by ``frame=normalized``).

    Returns:
        ``{"loss", "mse", "huber", "sed_loss"}`` scalars. ``sed_loss`` (logged ``train/sed_loss``) is the SED term
        before its weight, in squared pixels, averaged over all valid points of the batch; the metric ``val/sed``
        averages per pair first, so the two differ when pairs have different numbers of points.
    """
    if frame not in LOSS_FRAMES:
        raise ConfigError(f"task.loss.frame={frame!r} is unknown; choose one of {', '.join(LOSS_FRAMES)}")
    if sign not in LOSS_SIGNS:
        raise ConfigError(f"task.loss.sign={sign!r} is unknown; choose one of {', '.join(LOSS_SIGNS)}")
    P, G = F_pred, F_true
    if frame == "normalized":
        if image_size is None:
            raise ValueError("fundamental_loss: frame='normalized' needs image_size")
        # float64 for the change of frame: the pixel F's entries span four orders of magnitude
        P = normalize_fundamental(to_normalized_frame(P.double(), image_size)).to(F_pred.dtype)
        G = normalize_fundamental(to_normalized_frame(G.double(), image_size)).to(F_pred.dtype)
    if sign == "align":
        G = G * torch.where((P * G).sum(dim=(-2, -1), keepdim=True) < 0, -1.0, 1.0).detach()
    mse = F.mse_loss(P, G)
    huber = F.huber_loss(P, G, delta=delta)
    # Padded points are zeroed before the error, as geometry.epipolar does for its masked means, so
    # whatever they hold can never send a NaN gradient back to F.
    valid = mask[..., None]
    err = symmetric_epipolar_error(F_pred, torch.where(valid, pts1, 0.0), torch.where(valid, pts2, 0.0))
    sed = torch.where(mask, err, torch.zeros_like(err)).sum() / mask.sum().clamp_min(1)
    return {"loss": mse + alpha * huber + beta * sed, "mse": mse, "huber": huber, "sed_loss": sed}


def pose_loss(R: Tensor, t: Tensor, R_true: Tensor, t_true: Tensor) -> dict[str, Tensor]:
    """The pose terms of a head that predicts one (``task.head.parametrization=pose``): ``rot_loss`` =
    mean ‖R̂ − R‖²_F / 2 = 2 (1 − cos θ) ≈ θ² (radians², θ the angle of R̂ᵀ R); ``t_loss`` = mean 1 − |cos| of the
    angle between t̂ and t (the direction only, either sign: F fixes neither the scale nor the sign of t).

    Args:
        R, R_true: ``(B, 3, 3)`` rotations from camera 1 to camera 2.
        t, t_true: ``(B, 3)`` translations, any scale (X2 = R X1 + t).
    """
    rot = ((R - R_true) ** 2).sum(dim=(-2, -1)) / 2
    cos = (F.normalize(t, dim=-1) * F.normalize(t_true, dim=-1)).sum(-1).abs()
    return {"rot_loss": rot.mean(), "t_loss": (1 - cos).mean()}
