"""Parsing of the data sets' text files (calibration, poses, camera data): one error format for a malformed line."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geo_transfer.errors import DataError


def parse_floats(fields: list[str], count: int, path: Path, lineno: int, expected: str) -> np.ndarray:
    """Parse exactly ``count`` numbers from ``fields`` (the tokens of line ``lineno`` of ``path``).

    Shared by the text readers of the data sets (KITTI, SceneFlow), so every malformed line is reported the same way.

    Raises:
        ValueError: naming the file, the 1-based line number and ``expected``, if a token is not a number or
            the count is wrong.
    """
    if len(fields) != count:
        raise DataError(f"{path}, line {lineno}: expected {expected} ({count} numbers), got {len(fields)} numbers")
    try:
        return np.array([float(f) for f in fields], dtype=np.float64)
    except ValueError:
        bad = next(f for f in fields if not _is_float(f))
        raise DataError(f"{path}, line {lineno}: {bad!r} is not a number; expected {expected}") from None


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
