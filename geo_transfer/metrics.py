"""Evaluation metrics as ``torchmetrics.Metric`` classes, safe under DDP.

Each metric keeps a sum and a count that are summed across processes, so the value over a
distributed test set equals the value on one process. The per-sample values come from the pure
functions in :mod:`geo_transfer.geometry`.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from geo_transfer.geometry.epipolar import (
    algebraic_distance,
    algebraic_error,
    re1_error,
    sampson_distance,
    symmetric_epipolar_distance,
    symmetric_epipolar_error,
)
from geo_transfer.geometry.pose import AUC_THRESHOLDS_DEG, pose_auc, pose_errors
from geo_transfer.geometry.rigid import angle_error_deg, shift_error_px


class MeanOf(Metric):
    """Mean of per-sample values; NaN samples (e.g. a pair without correspondences) are skipped and counted."""

    full_state_update = False
    higher_is_better = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("total", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")
        self.add_state("skipped", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def values(self, *args) -> Tensor:
        raise NotImplementedError

    def update(self, *args) -> None:
        v = self.values(*args).detach().double().flatten()
        ok = torch.isfinite(v)
        self.total += v[ok].sum()
        self.count += ok.sum()
        self.skipped += (~ok).sum()

    def compute(self) -> Tensor:
        if self.count == 0:
            return torch.tensor(float("nan"), dtype=torch.float64)
        return self.total / self.count


class ShiftL2Px(MeanOf):
    """Mean Euclidean error of the predicted shift, in pixels; ``update(pred (B, 2), true (B, 2))``."""

    def values(self, pred: Tensor, true: Tensor) -> Tensor:
        return shift_error_px(pred, true)


class AngleMAEDeg(MeanOf):
    """Mean absolute angle error in degrees; ``update(pred (B,), true (B,))``."""

    def values(self, pred: Tensor, true: Tensor) -> Tensor:
        return angle_error_deg(pred, true)


class _EpipolarMetric(MeanOf):
    """``update(F (B, 3, 3), pts1 (B, N, 2), pts2 (B, N, 2), mask (B, N))``: per pair, mean over its valid points."""

    fn: staticmethod

    def values(self, F: Tensor, pts1: Tensor, pts2: Tensor, mask: Tensor) -> Tensor:
        return type(self).fn(F.double(), pts1.double(), pts2.double(), mask)


class SED(_EpipolarMetric):
    """Symmetric epipolar distance (squared, pixels^2 of the network input), mean over pairs."""

    fn = staticmethod(symmetric_epipolar_distance)


class AlgebraicDistance(_EpipolarMetric):
    """Algebraic distance ``|x2^T F x1|`` (F Frobenius-normalized), mean over pairs."""

    fn = staticmethod(algebraic_distance)


class SampsonDistance(_EpipolarMetric):
    """Sampson error (squared, pixels^2), mean over pairs."""

    fn = staticmethod(sampson_distance)


# --- relative-pose metrics (geometry.pose) --------------------------------------------------------------------


class MeanDeg(MeanOf):
    """Mean of per-pair pose errors in degrees, ``update(errors (B,))``; inf/NaN pairs are skipped and counted."""

    def values(self, errors: Tensor) -> Tensor:
        return errors


class CountOf(Metric):
    """Number of pairs flagged, ``update(flags (B,) bool)``, summed over processes (e.g. pairs without a GT pose)."""

    full_state_update = False
    higher_is_better = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, flags: Tensor) -> None:
        self.count += flags.detach().bool().sum().to(self.count.device)

    def compute(self) -> Tensor:
        return self.count.double()


class PoseAUC(Metric):
    """SuperGlue's pose AUC up to ``threshold_deg`` of per-pair errors, ``update(errors (B,))`` (inf = failure).

    Keeps every error (concatenated across processes), since the AUC is not a mean of per-pair values.
    NaN errors (pairs without a GT pose) must be dropped before :meth:`update`.
    """

    full_state_update = False
    higher_is_better = True

    def __init__(self, threshold_deg: float, **kwargs) -> None:
        super().__init__(**kwargs)
        self.threshold_deg = float(threshold_deg)
        self.add_state("errors", default=[], dist_reduce_fx="cat")

    def update(self, errors: Tensor) -> None:
        # on the metric's device: the states are gathered there across processes (NCCL needs CUDA tensors)
        self.errors.append(errors.detach().double().flatten().to(self.device))

    def compute(self) -> Tensor:
        errors = dim_zero_cat(self.errors) if len(self.errors) else torch.zeros(0, dtype=torch.float64)
        auc = pose_auc(errors.cpu().numpy(), [self.threshold_deg])[0]
        return torch.tensor(auc, dtype=torch.float64, device=self.device)


def pose_metrics(thresholds_deg=AUC_THRESHOLDS_DEG) -> dict[str, Metric]:
    """The pose metrics of an F estimate, by ``metrics.json`` key (fed by :func:`update_pose_metrics`)."""
    out: dict[str, Metric] = {"rot_err_deg": MeanDeg(), "t_err_deg": MeanDeg()}
    out.update({f"pose_auc@{t:g}": PoseAUC(t) for t in thresholds_deg})
    out.update({"pose_failed": CountOf(), "pose_skipped_small_t": CountOf()})
    return out


#: The keys of :func:`pose_metrics`.
POSE_METRIC_KEYS = frozenset(pose_metrics())


def update_pose_metrics(metrics, F: Tensor, batch: dict) -> None:
    """Recover each pair's pose from ``F`` ``(B, 3, 3)`` and update the :func:`pose_metrics` in ``metrics``.

    ``batch`` holds ``K1``, ``K2``, ``R``, ``t``, ``pts1``, ``pts2``, ``pts_mask`` (see
    :mod:`~geo_transfer.data.pairs.fmatrix_dataset`). A pair whose GT translation is zero has no direction to compare
    with: it is left out of ``t_err_deg`` and the AUCs and counted in ``pose_skipped_small_t``. A pair whose
    pose cannot be recovered (a failed estimate) is counted in ``pose_failed`` and enters the AUCs with an
    infinite error.
    """
    rot, trans = pose_errors(F, batch["K1"], batch["K2"], batch["R"], batch["t"], batch["pts1"], batch["pts2"],
                             batch["pts_mask"])
    no_direction = torch.linalg.vector_norm(batch["t"].detach().double().cpu(), dim=-1) == 0
    trans = trans.masked_fill(no_direction, float("nan"))
    metrics["rot_err_deg"].update(rot)
    metrics["t_err_deg"].update(trans)
    worst = torch.maximum(rot, trans)[~no_direction]
    for name, m in metrics.items():
        if name.startswith("pose_auc@"):
            m.update(worst)
    metrics["pose_failed"].update(torch.isinf(rot))
    metrics["pose_skipped_small_t"].update(no_direction)


# --- point-pooled epipolar errors (the authors' aggregation) ---------------------------------------


def pooled_batch_mean(per_point: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``per_point`` ``(B, N)`` over every valid point of the batch (``mask`` ``(B, N)``): one number.

    NaN when the batch has no valid point. Pairs with many points weigh more than pairs with few, as in the
    authors' code, which averages the per-point distances of a batch and then the batch values.
    """
    valid = mask & torch.isfinite(per_point)
    if not valid.any():
        return torch.tensor(float("nan"), dtype=torch.float64, device=per_point.device)
    return per_point.double()[valid].mean()


class _PooledEpipolarMetric(Metric):
    """``update(F (B, 3, 3), pts1 (B, N, 2), pts2 (B, N, 2), mask (B, N))``: mean over the points of each batch,
    then mean over batches (``sed_pooled``, ``ad_pooled``, ``re1``); :class:`SED` and friends average per pair instead.

    The value depends on how the test pairs are batched (``data.batch_size``; under DDP each rank's batches).
    """

    full_state_update = False
    higher_is_better = False
    error: staticmethod

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("total", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def update(self, F: Tensor, pts1: Tensor, pts2: Tensor, mask: Tensor) -> None:
        F, pts1, pts2 = F.detach().double(), pts1.detach().double(), pts2.detach().double()
        valid = mask[..., None]
        pts1 = torch.where(valid, pts1, torch.zeros_like(pts1))
        pts2 = torch.where(valid, pts2, torch.zeros_like(pts2))
        value = pooled_batch_mean(type(self).error(F, pts1, pts2), mask)
        if torch.isfinite(value):
            self.total += value
            self.count += 1

    def compute(self) -> Tensor:
        if self.count == 0:
            return torch.tensor(float("nan"), dtype=torch.float64)
        return self.total / self.count


class SEDPooled(_PooledEpipolarMetric):
    """Squared SED (pixels² of the network input), mean over the points of a batch, then over batches."""

    error = staticmethod(symmetric_epipolar_error)


class AlgebraicPooled(_PooledEpipolarMetric):
    """``|x2^T F x1|`` (F Frobenius-normalized), mean over the points of a batch, then over batches."""

    error = staticmethod(algebraic_error)


class RE1Pooled(_PooledEpipolarMetric):
    """The authors' RE1 (:func:`~geo_transfer.geometry.epipolar.re1_error`, ≈ (x2ᵀ F x1)² / 2 with F of unit
    Frobenius norm), mean over the points of a batch, then over batches: the value their not-learning check reads."""

    error = staticmethod(re1_error)
