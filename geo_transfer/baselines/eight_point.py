"""The eight-point algorithm on the pair's own GT-consistent correspondences (``eight_point``).

It sees exactly the points every metric is computed on (``pts1``, ``pts2`` of the crops), which were kept
for agreeing with the GT F, so it bounds what any method that sees the same points can reach: a learned
model beating the GT floor is impossible, one beating this is possible only through the noise of the points.
OpenCV's ``FM_8POINT`` normalizes the points (Hartley) and enforces rank 2. A pair with fewer than 8 points
gets NaN and is counted in ``failed_pairs``.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch
from torch import Tensor

from geo_transfer.geometry.fundamental import normalize_fundamental


def eight_point_fundamental(pts1: np.ndarray, pts2: np.ndarray) -> np.ndarray | None:
    """``(3, 3)`` F with x2ᵀ F x1 = 0 from ``(N, 2)`` pixel correspondences (least squares, N >= 8), or ``None``."""
    if len(pts1) < 8:
        return None
    F, _ = cv2.findFundamentalMat(np.asarray(pts1, np.float64), np.asarray(pts2, np.float64), cv2.FM_8POINT)
    if F is None or F.shape != (3, 3):
        return None
    return F


class EightPointPredictor:
    """Baseline predictor over batches: the eight-point F of each pair's valid points, normalized like the GT."""

    def __init__(self) -> None:
        self.failed = 0

    def __call__(self, batch: dict) -> Tensor:
        out = torch.full((len(batch["F"]), 3, 3), float("nan"), dtype=torch.float64)
        for i in range(len(out)):
            m = batch["pts_mask"][i].cpu()
            F = eight_point_fundamental(batch["pts1"][i].cpu()[m].numpy(), batch["pts2"][i].cpu()[m].numpy())
            if F is None:
                self.failed += 1
            else:
                out[i] = normalize_fundamental(torch.from_numpy(F))
        return out.to(batch["F"].dtype)


def eight_point_predictor(task, dm) -> EightPointPredictor:
    return EightPointPredictor()
