"""The two regression tasks: what the head predicts, its loss, its metrics and its image panel.

A task turns a batch into the quantities its metrics read, for the model and for any baseline
predictor alike, so every number in ``metrics.json`` is computed by the same code path.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import torch
from torch import Tensor, nn

from geo_transfer.data.images import to_uint8
from geo_transfer.geometry.rigid import denormalize_rigid, image_center, rigid_matrix
from geo_transfer.metrics import (
    POSE_METRIC_KEYS,
    SED,
    AlgebraicDistance,
    AlgebraicPooled,
    AngleMAEDeg,
    SampsonDistance,
    SEDPooled,
    ShiftL2Px,
    pose_metrics,
    update_pose_metrics,
)
from geo_transfer.models.heads import FundamentalHead, RigidHead
from geo_transfer.models.losses import fundamental_loss, rigid_loss

TRUE_COLOR, PRED_COLOR = (0, 220, 0), (255, 40, 40)


class RigidTask:
    """2D rigid transform (angle, tx, ty) between an image and its transformed copy.

    Config: ``max_angle_deg``, ``max_shift_px`` (normalization ranges), ``head`` (MLP widths),
    ``loss`` (``alpha``: shift weight, ``delta``: Huber threshold).
    """

    name = "rigid"
    metric_names = ("shift_l2_px", "angle_mae_deg")

    def __init__(self, max_angle_deg: float = 30.0, max_shift_px: float = 32.0, head: dict | None = None,
                 loss: dict | None = None, **_: object) -> None:
        self.max_angle_deg, self.max_shift_px = max_angle_deg, max_shift_px
        self.head_cfg, self.loss_cfg = dict(head or {}), dict(loss or {})

    def make_head(self, in_dim: int) -> nn.Module:
        return RigidHead(in_dim, **self.head_cfg)

    def loss(self, pred: Tensor, batch: dict) -> dict[str, Tensor]:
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

    def panel(self, batch: dict, pred: Tensor, mean: Sequence[float], std: Sequence[float], k: int) -> np.ndarray:
        """``(H, W, 3)`` uint8: for ``k`` pairs, image 1 beside image 2 with the frame of image 1
        mapped by the true (green) and the predicted (red) transform."""
        rows = []
        size = batch["img1"].shape[-1]
        c = image_center(size)
        corners = torch.tensor([[0, 0, 1], [size - 1, 0, 1], [size - 1, size - 1, 1], [0, size - 1, 1]],
                               dtype=torch.float64).T
        pa, ps = denormalize_rigid(pred.detach().double().cpu(), self.max_angle_deg, self.max_shift_px)
        for i in range(min(k, len(pred))):
            a = to_uint8(batch["img1"][i].float(), mean, std)
            b = np.ascontiguousarray(to_uint8(batch["img2"][i].float(), mean, std))
            for ang, sh, color in ((batch["angle_deg"][i].double().cpu(), batch["shift_px"][i].double().cpu(), TRUE_COLOR),
                                   (pa[i], ps[i], PRED_COLOR)):
                q = (rigid_matrix(ang, sh, c) @ corners)[:2].T.round().int().numpy()
                cv2.polylines(b, [q.reshape(-1, 1, 2)], True, color, 2, cv2.LINE_AA)
            rows.append(np.concatenate([a, b], axis=1))
        return np.concatenate(rows, axis=0)


class FundamentalTask:
    """Fundamental matrix between two views, ``x2^T F x1 = 0`` in pixels of the network input.

    Config: ``head`` (MLP widths), ``loss`` (``alpha``: Huber weight, ``beta``: SED weight, ``delta``),
    ``pose_metrics`` (also report the relative-pose errors and AUCs of :func:`~geo_transfer.metrics.pose_metrics`
    for batches that carry the pair's intrinsics and GT pose).
    """

    name = "fmatrix"
    metric_names = ("sed", "ad", "sampson")

    def __init__(self, head: dict | None = None, loss: dict | None = None, pose_metrics: bool = True,
                 **_: object) -> None:
        self.head_cfg, self.loss_cfg = dict(head or {}), dict(loss or {})
        self.pose_metrics = bool(pose_metrics)

    def make_head(self, in_dim: int) -> nn.Module:
        return FundamentalHead(in_dim, **self.head_cfg)

    def loss(self, pred: Tensor, batch: dict) -> dict[str, Tensor]:
        return fundamental_loss(pred, batch["F"], batch["pts1"], batch["pts2"], batch["pts_mask"], **self.loss_cfg)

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

    def panel(self, batch: dict, pred: Tensor, mean: Sequence[float], std: Sequence[float], k: int) -> np.ndarray:
        """``(H, W, 3)`` uint8: for ``k`` pairs, a few points on image 1 and their epipolar lines in
        image 2 under the true (green) and the predicted (red) F."""
        rows = []
        for i in range(min(k, len(pred))):
            a = np.ascontiguousarray(to_uint8(batch["img1"][i].float(), mean, std))
            b = np.ascontiguousarray(to_uint8(batch["img2"][i].float(), mean, std))
            pts = batch["pts1"][i][batch["pts_mask"][i]].double().cpu()[:: max(1, int(batch["pts_mask"][i].sum()) // 8)][:8]
            w = b.shape[1]
            for F, color in ((batch["F"][i].double().cpu(), TRUE_COLOR), (pred[i].detach().double().cpu(), PRED_COLOR)):
                lines = (F @ torch.cat([pts, torch.ones(len(pts), 1, dtype=pts.dtype)], 1).T).T
                for la, lb, lc in lines.tolist():
                    if abs(lb) < 1e-12:
                        continue
                    y0, y1 = -lc / lb, -(la * (w - 1) + lc) / lb
                    if abs(y0) < 1e5 and abs(y1) < 1e5:
                        cv2.line(b, (0, round(y0)), (w - 1, round(y1)), color, 1, cv2.LINE_AA)
            for x, y in pts.tolist():
                cv2.circle(a, (round(x), round(y)), 3, (255, 220, 0), -1, cv2.LINE_AA)
            rows.append(np.concatenate([a, b], axis=1))
        return np.concatenate(rows, axis=0)


def pooled_metrics() -> dict[str, nn.Module]:
    """``sed_pooled`` and ``ad_pooled``: SED and AD averaged as the authors do (points of a batch, then batches),
    reported beside the per-pair ``sed`` and ``ad`` for the model and every baseline."""
    return {"sed_pooled": SEDPooled(), "ad_pooled": AlgebraicPooled()}


TASKS = {"rigid": RigidTask, "fmatrix": FundamentalTask}


def make_task(cfg: dict) -> RigidTask | FundamentalTask:
    """Build the task named ``cfg["name"]`` with the rest of ``cfg`` as its settings."""
    name = cfg.get("name")
    if name not in TASKS:
        raise ValueError(f"task={name!r} is unknown; choose one of {', '.join(TASKS)}")
    return TASKS[name](**{k: v for k, v in cfg.items() if k != "name"})
