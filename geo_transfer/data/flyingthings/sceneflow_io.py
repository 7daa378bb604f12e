"""Readers of SceneFlow files (FlyingThings3D, Monkaa, Driving): ``camera_data.txt`` and PFM images.

``camera_data.txt`` holds, per frame, a block::

    Frame 6
    L <16 numbers>
    R <16 numbers>

each a 4x4 camera-to-world matrix (row-major) of a Blender camera (x right, y up, looking down -z); see
:func:`geo_transfer.geometry.camera.blender_to_opencv` for the conversion to OpenCV axes.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from geo_transfer.data.pairs.text_io import parse_floats
from geo_transfer.errors import DataError, DataKeyError, DataNotFoundError

CAMERAS = ("L", "R")


class CameraData(dict):
    """``{frame: {"L": (4, 4), "R": (4, 4)}}`` that names its file and the frames it has when a frame is missing."""

    def __init__(self, path: Path, frames: dict[int, dict[str, np.ndarray]]) -> None:
        super().__init__(frames)
        self.path = path

    def __missing__(self, frame: int):
        have = sorted(self)
        shown = f"{have[0]}..{have[-1]} ({len(have)} frames)" if len(have) > 12 else str(have)
        raise DataKeyError(f"{self.path} has no camera pose of frame {frame}; frames present: {shown}")


def read_sceneflow_camera_data(path: str | Path) -> CameraData:
    """Read a SceneFlow ``camera_data.txt``.

    Returns:
        ``{frame: {"L": T_c2w, "R": T_c2w}}`` with ``(4, 4)`` float64 Blender camera-to-world poses (Blender
        units; the stereo baseline is 1). Indexing a frame that is not in the file raises a ``KeyError`` naming the
        file, the frame and the frames present.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: naming the line, for a line that is not ``Frame N``, ``L``/``R`` + 16 numbers or blank; a
            camera line before any ``Frame``; a repeated frame or camera; a frame without both cameras.
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"SceneFlow camera file not found: {path}")
    frames: dict[int, dict[str, np.ndarray]] = {}
    starts: dict[int, int] = {}
    frame: int | None = None
    expected = "'Frame N', or 'L'/'R' followed by 16 numbers (a 4x4 camera-to-world matrix, row-major)"
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        head = fields[0]
        if head == "Frame":
            if len(fields) != 2 or not re.fullmatch(r"\d+", fields[1]):
                raise DataError(f"{path}, line {lineno}: expected 'Frame N' with an integer N, got {line[:60]!r}")
            frame = int(fields[1])
            if frame in frames:
                raise DataError(f"{path}, line {lineno}: frame {frame} appears twice (first at line {starts[frame]})")
            frames[frame], starts[frame] = {}, lineno
        elif head in CAMERAS:
            if frame is None:
                raise DataError(f"{path}, line {lineno}: camera line {head!r} before any 'Frame N' line")
            if head in frames[frame]:
                raise DataError(f"{path}, line {lineno}: camera {head} of frame {frame} appears twice")
            frames[frame][head] = parse_floats(fields[1:], 16, path, lineno, expected).reshape(4, 4)
        else:
            raise DataError(f"{path}, line {lineno}: expected {expected}, got {line[:60]!r}")
    if not frames:
        raise DataError(f"{path} holds no frames; expected blocks of {expected}")
    for f, cams in frames.items():
        missing = [c for c in CAMERAS if c not in cams]
        if missing:
            raise DataError(f"{path}, line {starts[f]}: frame {f} has no {' and '.join(missing)} camera line")
    return CameraData(path, frames)


def read_pfm(path: str | Path) -> np.ndarray:
    """Read a PFM image (SceneFlow disparity and flow files).

    The header is ``Pf`` (one channel) or ``PF`` (three), then ``W H``, then a scale whose sign gives the byte
    order (negative: little-endian); rows are stored bottom-up and are flipped here, so row 0 is the image top.

    Returns:
        ``(H, W)`` float32 for ``Pf``, ``(H, W, 3)`` float32 for ``PF`` (disparities in pixels).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: a malformed header or fewer data bytes than the header announces.
    """
    path = Path(path)
    if not path.is_file():
        raise DataNotFoundError(f"PFM file not found: {path}")
    with open(path, "rb") as f:
        magic = f.readline().rstrip()
        if magic not in (b"Pf", b"PF"):
            raise DataError(f"{path}: not a PFM file; expected the header 'Pf' or 'PF', got {magic[:16]!r}")
        dims = f.readline().split()
        scale_line = f.readline().strip()
        try:
            w, h = (int(d) for d in dims)
            scale = float(scale_line)
        except ValueError:
            raise DataError(
                f"{path}: malformed PFM header; expected 'W H' and a scale on lines 2-3, got {dims!r} and {scale_line!r}"
            ) from None
        channels = 3 if magic == b"PF" else 1
        dtype = np.dtype("<f4" if scale < 0 else ">f4")
        count = w * h * channels
        data = np.frombuffer(f.read(count * 4), dtype=dtype)
    if data.size != count:
        raise DataError(f"{path}: truncated PFM; header says {w}x{h}x{channels} floats, file holds {data.size}")
    shape = (h, w, 3) if channels == 3 else (h, w)
    return np.ascontiguousarray(data.reshape(shape)[::-1]).astype(np.float32)
