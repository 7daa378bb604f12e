"""The candidate pairs of real F data sets: two calibrated views, how frames are paired, degenerate pairs dropped.

A data module built on :class:`~geo_transfer.data.pairs.fmatrix_pairs.FundamentalDataModule` lists its pairs as
:class:`ViewPair` (from its own reader); the base then selects, matches and crops them.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import numpy as np
import torch

from geo_transfer.errors import ConfigError, DataError
from geo_transfer.geometry.essential import fundamental_from_pose
from geo_transfer.geometry.fundamental import check_nondegenerate

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class ViewPair:
    """Two source images with calibrated cameras.

    Attributes:
        file1, file2: image files (full resolution).
        K1, K2: ``(3, 3)`` intrinsics in pixels of the source images.
        R: ``(3, 3)`` rotation from camera 1 to camera 2 (OpenCV camera axes), X2 = R X1 + t.
        t: ``(3,)`` translation, world units (metres for KITTI, Blender units for SceneFlow).
        sequence, frame1, frame2, camera1, camera2: where the pair comes from (copied into ``meta``).
    """

    file1: str
    file2: str
    K1: np.ndarray
    K2: np.ndarray
    R: np.ndarray
    t: np.ndarray
    sequence: str
    frame1: int
    frame2: int
    camera1: str
    camera2: str

    @property
    def baseline(self) -> float:
        """Distance between the camera centres, world units."""
        return float(np.linalg.norm(self.t))

    def fundamental(self) -> np.ndarray:
        """``(3, 3)`` float64 F in pixels of the source images, x2ᵀ F x1 = 0 (not normalized)."""
        as_t = partial(torch.as_tensor, dtype=torch.float64)
        return fundamental_from_pose(as_t(self.K1), as_t(self.K2), as_t(self.R), as_t(self.t)).numpy()

    def meta(self) -> dict[str, Any]:
        return {
            "sequence": self.sequence,
            "frame1": self.frame1,
            "frame2": self.frame2,
            "camera1": self.camera1,
            "camera2": self.camera2,
            "file1": str(self.file1),
            "file2": str(self.file2),
        }


def frame_gaps(frame_gap: int | Sequence[int]) -> tuple[int, ...]:
    """``data.frame_gap`` (a number or a list of numbers) as a tuple of distinct positive gaps, in the given order."""
    gaps = [frame_gap] if isinstance(frame_gap, int | str) else list(frame_gap)
    try:
        out = tuple(int(g) for g in gaps)
    except (TypeError, ValueError):
        raise ConfigError(f"data.frame_gap={frame_gap!r}: expected a positive number of frames or a list of them") from None
    if not out or min(out) < 1 or len(set(out)) != len(out):
        raise ConfigError(f"data.frame_gap={frame_gap!r}: expected positive, distinct numbers of frames")
    return out


def sequential_frame_pairs(frames: Sequence[int], gaps: Sequence[int]) -> list[tuple[int, int]]:
    """``(i, i + g)`` for every frame i of ``frames`` and gap g whose second frame is in ``frames``.

    Ordered by the first frame, then by the gap, so the pairs of a sequence stay in frame order (contiguous
    few-shot parts keep neighbouring frames together).
    """
    present = set(frames)
    return [(f, f + g) for f in frames for g in gaps if f + g in present]


def evenly_spaced(n_items: int, size: int | None) -> np.ndarray:
    """Indices of ``size`` items spread evenly over ``range(n_items)`` (all of them for ``None`` or ``size >= n_items``)."""
    if size is None or size >= n_items:
        return np.arange(n_items)
    if size < 1:
        raise ConfigError(f"val_size/test_size={size}: expected a positive number of pairs, or null for all")
    return np.unique(np.linspace(0, n_items - 1, size).round().astype(np.int64))


def drop_degenerate(pairs: Sequence[ViewPair], min_baseline: float, what: str) -> tuple[list[ViewPair], int]:
    """Remove pairs whose baseline is below ``min_baseline`` or whose F is zero; warn with the count.

    A pair without translation has no epipolar geometry (F = 0), and one with a tiny baseline has an F that
    is mostly pose noise, so neither can be learned from or scored against.

    Returns:
        The kept pairs and the number removed.

    Raises:
        ValueError: if ``pairs`` is empty or nothing is left.
    """
    if not pairs:
        raise DataError(f"{what}: no image pairs found")
    kept = []
    for p in pairs:
        if p.baseline < min_baseline:
            continue
        try:
            check_nondegenerate(torch.from_numpy(p.fundamental()))
        except ValueError:
            continue
        kept.append(p)
    skipped = len(pairs) - len(kept)
    if not kept:
        raise ConfigError(
            f"{what}: all {len(pairs)} pairs have a baseline under min_baseline={min_baseline:g} or a degenerate F; "
            "lower data.min_baseline, raise data.frame_gap or choose other sequences"
        )
    if skipped:
        log.warning(
            "%s: skipped %d of %d pairs with a baseline under min_baseline=%g (or a zero F)",
            what, skipped, len(pairs), min_baseline,
        )
    return kept, skipped
