"""Readers of the KITTI Odometry text files: ``calib.txt``, ``poses/NN.txt`` and ``times.txt``.

They read the original files as KITTI distributes them and fail with the file, the line number and
what was expected, so a truncated download or a file of another KITTI benchmark is caught at setup.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from geo_transfer.data.pairs.text_io import parse_floats
from geo_transfer.errors import ConfigError, DataError, DataNotFoundError


def _numbered_lines(path: str | Path, what: str) -> list[tuple[int, str]]:
    """The ``(line number, text)`` of every line up to the last non-blank one.

    Blank lines at the end are ignored (files may or may not end with a newline); a blank line before the last
    data line is an error for per-frame files, so callers get every line to decide.
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"{what} not found: {path}")
    lines = path.read_text().splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    return list(enumerate(lines, start=1))


def read_kitti_calib(path: str | Path) -> dict[str, np.ndarray]:
    """Read a KITTI Odometry ``sequences/NN/calib.txt``.

    Each line is ``NAME: 12 numbers`` (``P0``..``P3``, the rectified projection matrices of the four cameras,
    and ``Tr``, velodyne-to-camera-0), a 3x4 matrix in row-major order. Blank lines are skipped.

    Returns:
        ``{name: (3, 4) float64}``; P matrices map world (rectified camera-0) metres to pixels.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a line without ``NAME:``, with other than 12 numbers, or a repeated name (with its line number).
    """
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    expected = "'NAME: 12 numbers' (a 3x4 matrix, row-major, e.g. 'P0: 718.856 0 607.1928 0 ...')"
    for lineno, line in _numbered_lines(path, "KITTI calibration file"):
        if not line.strip():
            continue
        name, sep, rest = line.partition(":")
        name = name.strip()
        if not sep or not name or " " in name:
            raise DataError(f"{path}, line {lineno}: expected {expected}, got {line[:60]!r}")
        if name in out:
            raise DataError(f"{path}, line {lineno}: {name} appears twice")
        out[name] = parse_floats(rest.split(), 12, path, lineno, expected).reshape(3, 4)
    if not out:
        raise DataError(f"{path} is empty; expected lines {expected}")
    return out


def _per_frame_rows(path: str | Path, count: int, what: str, expected: str) -> np.ndarray:
    """``(N, count)`` rows of a file with one line of ``count`` numbers per frame (no blank lines inside)."""
    path = Path(path)
    rows = []
    for lineno, line in _numbered_lines(path, what):
        if not line.strip():
            raise DataError(f"{path}, line {lineno}: blank line; expected {expected} on every line, one per frame")
        rows.append(parse_floats(line.split(), count, path, lineno, expected))
    if not rows:
        raise DataError(f"{path} is empty; expected {expected} on every line, one per frame")
    return np.stack(rows)


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """Read a KITTI Odometry ground-truth ``poses/NN.txt``.

    Line i holds the 3x4 camera-0-to-world pose [R | t] of frame i (row-major, metres, OpenCV camera axes,
    world = camera 0 at frame 0).

    Returns:
        ``(N, 3, 4)`` float64.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a line with other than 12 numbers, or a blank line before the last pose (with its line number).
    """
    return _per_frame_rows(path, 12, "KITTI poses file", "12 numbers (a 3x4 pose, row-major)").reshape(-1, 3, 4)


def read_kitti_times(path: str | Path) -> np.ndarray:
    """Read a KITTI Odometry ``sequences/NN/times.txt``: ``(N,)`` float64 timestamps in seconds, one per frame."""
    return _per_frame_rows(path, 1, "KITTI times file", "1 number (a timestamp in seconds)")[:, 0]


def is_sequence(seq) -> bool:
    """Whether ``seq`` names a KITTI sequence: a number in 0..99 or a two-digit string (``6`` and ``"06"`` alike)."""
    if isinstance(seq, bool):
        return False
    return 0 <= seq <= 99 if isinstance(seq, int) else isinstance(seq, str) and re.fullmatch(r"\d{2}", seq) is not None


def sequence_name(seq) -> str:
    """The two-digit name of a KITTI sequence given as a number or a string (YAML and Hydra read an unquoted ``06``
    as the number 6; KITTI names are always two digits).

    Raises:
        ConfigError: not a sequence (:func:`is_sequence`).
    """
    if not is_sequence(seq):
        raise ConfigError(f"KITTI sequence {seq!r}: expected a number in 0..99 or a two-digit name such as '00'")
    return f"{seq:02d}" if isinstance(seq, int) else seq
