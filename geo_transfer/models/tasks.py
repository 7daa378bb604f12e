"""The two regression tasks: what the head predicts, its loss and its metrics (the TensorBoard panels that
draw them are in :mod:`geo_transfer.run.tensorboard`).

A task turns a batch into the quantities its metrics read, for the model and for any baseline
predictor alike, so every number in ``metrics.json`` is computed by the same code path.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from geo_transfer.errors import ConfigError, GeoTransferError
from geo_transfer.geometry.rigid import denormalize_rigid
from geo_transfer.metrics import (
    POSE_METRIC_KEYS,
    SED,
    AlgebraicDistance,
    AlgebraicPooled,
    AngleMAEDeg,
    PoseAUC,
    RE1Pooled,
    SampsonDistance,
    SEDPooled,
    ShiftL2Px,
    pose_metrics,
    update_pose_metrics,
)
from geo_transfer.models.heads import FundamentalHead, RigidHead
from geo_transfer.models.losses import fundamental_loss, pose_loss, rigid_loss


class RigidTask:
    """2D rigid transform (angle, tx, ty) between an image and its transformed copy.

    Config: ``max_angle_deg``, ``max_shift_px`` (normalization ranges), ``head`` (MLP widths),
    ``loss`` (``alpha``: shift weight, ``delta``: Huber threshold).
    """

    name = "rigid"
    metric_names = ("shift_l2_px", "angle_mae_deg")
    uses_pose = False  # the loss reads the prediction only

    def __init__(self, max_angle_deg: float = 30.0, max_shift_px: float = 32.0, head: dict | None = None,
                 loss: dict | None = None, **_: object) -> None:
        self.max_angle_deg, self.max_shift_px = max_angle_deg, max_shift_px
        self.head_cfg, self.loss_cfg = dict(head or {}), dict(loss or {})

    def make_head(self, in_dim: int, image_size: int = 224) -> nn.Module:
        return RigidHead(in_dim, **self.head_cfg)

    def loss(self, pred: Tensor, batch: dict, pose: None = None) -> dict[str, Tensor]:
        return rigid_loss(pred, batch["target"], **self.loss_cfg)

    def make_metrics(self) -> nn.ModuleDict:
        return nn.ModuleDict({"shift_l2_px": ShiftL2Px(), "angle_mae_deg": AngleMAEDeg()})

    def update_metrics(self, metrics: nn.ModuleDict, pred: Tensor, batch: dict) -> None:
        angle, shift = denormalize_rigid(pred.float(), self.max_angle_deg, self.max_shift_px)
        metrics["shift_l2_px"].update(shift, batch["shift_px"])
        metrics["angle_mae_deg"].update(angle, batch["angle_deg"])

    def zero_prediction(self, batch: dict) -> Tensor:
        """The zero-transform baseline: no rotation, no shift."""
        return torch.zeros_like(batch["target"])


class FundamentalTask:
    """Fundamental matrix between two views, ``x2^T F x1 = 0`` in pixels of the network input.

    Config: ``head`` (MLP widths, ``parametrization`` and ``frame``: :class:`FundamentalHead`), ``loss``
    (``alpha``: Huber weight, ``beta``: SED weight, ``delta``, ``frame`` and ``sign`` of the MSE/Huber terms:
    :func:`fundamental_loss`), ``pose_metrics`` (also report the relative-pose errors and AUCs of
    :func:`~geo_transfer.metrics.pose_metrics` for batches that carry the pair's intrinsics and GT pose).
    A config without ``head.parametrization`` / ``head.frame`` / ``loss.frame`` / ``loss.sign`` (a checkpoint
    written before they existed) gets the authors' layer and loss, which such checkpoints were trained with.
    """

    name = "fmatrix"
    metric_names = ("sed", "ad", "sampson")

    def __init__(self, head: dict | None = None, loss: dict | None = None, pose_metrics: bool = True,
                 **_: object) -> None:
        self.head_cfg, self.loss_cfg = dict(head or {}), dict(loss or {})
        self.pose_metrics = bool(pose_metrics)
        # the pose terms' weights (task.loss.rotation, task.loss.translation): the rest goes to fundamental_loss
        self.pose_weights = {k: float(self.loss_cfg.pop(k) or 0.0) for k in ("rotation", "translation")
                             if k in self.loss_cfg}
        if any(self.pose_weights.values()) and self.head_cfg.get("parametrization") != "pose":
            raise ConfigError(f"task.loss.rotation / translation weigh the pose the head predicts: they need "
                              f"task.head.parametrization=pose (f_head=pose), got "
                              f"{self.head_cfg.get('parametrization', 'authors')!r}")

    @property
    def uses_pose(self) -> bool:
        """Whether the loss reads the head's pose (:meth:`FundamentalHead.pose`) besides its F."""
        return any(self.pose_weights.values())

    def make_head(self, in_dim: int, image_size: int = 224) -> nn.Module:
        """The head for features of size ``in_dim`` and square inputs of side ``image_size`` pixels."""
        return FundamentalHead(in_dim, image_size=image_size, **self.head_cfg)

    def loss(self, pred: Tensor, batch: dict, pose: tuple[Tensor, Tensor] | None = None) -> dict[str, Tensor]:
        """The F terms of :func:`fundamental_loss` and, with ``task.loss.rotation`` / ``translation``, the weighted
        :func:`pose_loss` of ``pose``, the head's ``(R, t)``, against the pair's."""
        # the input's side, for the normalized frame, from the batch itself: what the network saw
        side = int(batch["img1"].shape[-1]) if "img1" in batch else int(batch["input_side"][0])
        out = fundamental_loss(pred, batch["F"], batch["pts1"], batch["pts2"], batch["pts_mask"],
                               image_size=side, **self.loss_cfg)
        if self.uses_pose:
            if pose is None or "R" not in batch:
                raise GeoTransferError("task.loss.rotation / translation: the loss needs the head's pose and the "
                                       "pairs' R and t" + ("" if "R" in batch else " (this data set's items carry "
                                                           "no R)"))
            terms = pose_loss(*pose, batch["R"].to(pose[0]), batch["t"].to(pose[1]))
            out.update(terms)
            out["loss"] = (out["loss"] + self.pose_weights.get("rotation", 0.0) * terms["rot_loss"]
                           + self.pose_weights.get("translation", 0.0) * terms["t_loss"])
        return out

    def make_metrics(self) -> nn.ModuleDict:
        metrics = {"sed": SED(), "ad": AlgebraicDistance(), "sampson": SampsonDistance(), **pooled_metrics()}
        if self.pose_metrics:
            metrics.update(pose_metrics())
        return nn.ModuleDict(metrics)

    def update_metrics(self, metrics: nn.ModuleDict, pred: Tensor, batch: dict) -> None:
        for name, m in metrics.items():
            if name not in POSE_METRIC_KEYS:  # the pose metrics are fed below, from one pose recovery per pair
                m.update(pred, batch["pts1"], batch["pts2"], batch["pts_mask"])
        if "rot_err_deg" in metrics and "K1" in batch:
            update_pose_metrics(metrics, pred, batch)


def pooled_metrics() -> dict[str, nn.Module]:
    """``sed_pooled``, ``ad_pooled`` and ``re1``: SED, AD and the authors' RE1 averaged as the authors do (points of
    a batch, then batches), reported beside the per-pair ``sed`` and ``ad`` for the model and every baseline."""
    return {"sed_pooled": SEDPooled(), "ad_pooled": AlgebraicPooled(), "re1": RE1Pooled()}


TASKS = {"rigid": RigidTask, "fmatrix": FundamentalTask}


def make_task(cfg: dict) -> RigidTask | FundamentalTask:
    """Build the task named ``cfg["name"]`` with the rest of ``cfg`` as its settings."""
    name = cfg.get("name")
    if name not in TASKS:
        raise ConfigError(f"task={name!r} is unknown; choose one of {', '.join(TASKS)}")
    return TASKS[name](**{k: v for k, v in cfg.items() if k != "name"})


#: Values a run records beside its metrics that are no :class:`~torchmetrics.Metric` object, so have no class to
#: ask: the loss terms (``test.loss``; ``mse``, ``huber``, ``sed_loss``, ``rot_loss``, ``t_loss`` in the logs) and a baseline's count of pairs
#: it failed on (``failed_pairs``). All are minimized.
MINIMIZED_KEYS = ("loss", "mse", "huber", "sed_loss", "rot_loss", "t_loss", "failed_pairs")


def _metric_classes() -> dict[str, type]:
    """The class of every metric a run records, by its ``metrics.json`` key: the metrics of every task, the pose
    metrics included."""
    out: dict[str, type] = {}
    for task in TASKS.values():
        kwargs = {"pose_metrics": True} if task is FundamentalTask else {}
        out.update({key: type(metric) for key, metric in task(**kwargs).make_metrics().items()})
    return out


def higher_is_better(key: str) -> bool:
    """Whether a larger value of the metric recorded as ``key`` is better, as its class declares
    (``Metric.higher_is_better``); the :data:`MINIMIZED_KEYS` are minimized. A pose AUC at any threshold
    (``pose_auc@<t>``) is the class of the task's AUCs.

    Raises:
        GeoTransferError: ``key`` is no metric this project records (the message lists those it does).
    """
    if key in MINIMIZED_KEYS:
        return False
    if key.startswith("pose_auc@"):
        return bool(PoseAUC.higher_is_better)
    classes = _metric_classes()
    if key not in classes:
        raise GeoTransferError(f"metric {key!r} is none this project records; known: "
                               f"{', '.join([*classes, *MINIMIZED_KEYS])}")
    return bool(classes[key].higher_is_better)
