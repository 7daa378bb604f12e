"""TensorBoard image panels: validation pairs with the true and the predicted geometry drawn on them.

:class:`ValPanels` is a Lightning callback (added by :func:`geo_transfer.run.training.train`): on the first
validation batch it draws ``GeoTransferModule.panel_pairs`` pairs with the panel of the module's task and logs
the image to the run's TensorBoard logger. Drawing lives here, beside the logger, so that the network code in
``models/`` does not depend on image conversion in ``data/``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import lightning as L
import numpy as np
import torch
from torch import Tensor

from geo_transfer.data.pairs.images import to_uint8
from geo_transfer.geometry.rigid import denormalize_rigid, image_center, rigid_matrix

TRUE_COLOR, PRED_COLOR = (0, 220, 0), (255, 40, 40)
PANEL_TAG = "val/pairs (green: true, red: predicted)"


def rigid_panel(batch: dict, pred: Tensor, max_angle_deg: float, max_shift_px: float, mean: Sequence[float],
                std: Sequence[float], k: int) -> np.ndarray:
    """``(H, W, 3)`` uint8: for ``k`` pairs, image 1 beside image 2 with the frame of image 1
    mapped by the true (green) and the predicted (red) transform.

    Args:
        batch: a rigid batch: ``img1``, ``img2`` ``(B, 3, S, S)`` normalized images, ``angle_deg`` ``(B,)``
            degrees, ``shift_px`` ``(B, 2)`` pixels.
        pred: ``(B, 3)`` normalized (angle, tx, ty), denormalized by ``max_angle_deg`` / ``max_shift_px``.
        mean, std: the normalization of the images, undone for display.
    """
    rows = []
    size = batch["img1"].shape[-1]
    c = image_center(size)
    corners = torch.tensor([[0, 0, 1], [size - 1, 0, 1], [size - 1, size - 1, 1], [0, size - 1, 1]],
                           dtype=torch.float64).T
    pa, ps = denormalize_rigid(pred.detach().double().cpu(), max_angle_deg, max_shift_px)
    for i in range(min(k, len(pred))):
        a = to_uint8(batch["img1"][i].float(), mean, std)
        b = np.ascontiguousarray(to_uint8(batch["img2"][i].float(), mean, std))
        for ang, sh, color in ((batch["angle_deg"][i].double().cpu(), batch["shift_px"][i].double().cpu(), TRUE_COLOR),
                               (pa[i], ps[i], PRED_COLOR)):
            q = (rigid_matrix(ang, sh, c) @ corners)[:2].T.round().int().numpy()
            cv2.polylines(b, [q.reshape(-1, 1, 2)], True, color, 2, cv2.LINE_AA)
        rows.append(np.concatenate([a, b], axis=1))
    return np.concatenate(rows, axis=0)


def fundamental_panel(batch: dict, pred: Tensor, mean: Sequence[float], std: Sequence[float], k: int) -> np.ndarray:
    """``(H, W, 3)`` uint8: for ``k`` pairs, a few points on image 1 and their epipolar lines in
    image 2 under the true (green) and the predicted (red) F.

    Args:
        batch: an F batch: ``img1``, ``img2`` ``(B, 3, S, S)`` normalized images, ``F`` ``(B, 3, 3)``,
            ``pts1`` ``(B, N, 2)`` pixels of the network input, ``pts_mask`` ``(B, N)``.
        pred: ``(B, 3, 3)`` predicted F in the same pixel frame.
        mean, std: the normalization of the images, undone for display.
    """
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


def task_panel(task, batch: dict, pred: Tensor, mean: Sequence[float], std: Sequence[float], k: int) -> np.ndarray:
    """The panel of ``task`` (a :class:`~geo_transfer.models.tasks.RigidTask` or ``FundamentalTask``)."""
    if task.name == "rigid":
        return rigid_panel(batch, pred, task.max_angle_deg, task.max_shift_px, mean, std, k)
    if task.name == "fmatrix":
        return fundamental_panel(batch, pred, mean, std, k)
    raise ValueError(f"no TensorBoard panel for task {task.name!r}")


class ValPanels(L.Callback):
    """Log the panel of the first validation batch of every validation (rank 0, TensorBoard loggers only).

    Reads ``pl_module.panel_pairs`` (0: no panel), ``pl_module.task`` and the backbone's ``mean``/``std``;
    the prediction is what ``validation_step`` returns.
    """

    def on_validation_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs, batch: dict,
                                batch_idx: int, dataloader_idx: int = 0) -> None:
        k = getattr(pl_module, "panel_pairs", 0)
        if batch_idx != 0 or k <= 0 or outputs is None or trainer.global_rank != 0:
            return
        experiment = getattr(pl_module.logger, "experiment", None)
        if not hasattr(experiment, "add_image"):
            return
        b = pl_module.backbone
        img = task_panel(pl_module.task, batch, outputs, b.mean, b.std, k)
        experiment.add_image(PANEL_TAG, img, pl_module.global_step, dataformats="HWC")
