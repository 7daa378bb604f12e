"""KITTI Odometry fundamental-matrix pairs (``data=kitti``).

Layout under ``root`` (the original one of the odometry benchmark)::

    sequences/NN/image_0/NNNNNN.png   left gray camera (cam0)
    sequences/NN/image_1/NNNNNN.png   right gray camera (cam1)
    sequences/NN/calib.txt            P0..P3, Tr
    sequences/NN/times.txt            one timestamp per frame (lists the frames of the sequence)
    poses/NN.txt                      cam0-to-world poses, one per frame (needed for pairing=sequential)

Pairings:

- ``stereo`` (the paper's): image_0 and image_1 of one frame. K1, K2 and the relative pose come from P0 and P1
  (:func:`~geo_transfer.geometry.camera.decompose_projection`): R = I and t = (-0.54 m, 0, 0).
- ``sequential``: image_0 of frames i and i + ``frame_gap``, relative pose from ``poses/NN.txt``; pairs whose
  camera moved less than ``min_baseline`` metres (the car standing still) are skipped and counted.

The training pool is cut into ``n_splits`` disjoint few-shot parts by cutting every training sequence into
that many equal, disjoint chunks (the paper's words), each contiguous (ours, like the authors' head / mid /
tail windows), so neighbouring near-identical frames stay in one part.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from geo_transfer.data.kitti.kitti_io import (
    read_kitti_calib,
    read_kitti_poses,
    read_kitti_times,
    sequence_name,
)
from geo_transfer.data.pairs.fmatrix_pairs import FundamentalDataModule
from geo_transfer.data.pairs.view_pairs import ViewPair, sequential_frame_pairs
from geo_transfer.errors import ConfigError, DataError, DataNotFoundError
from geo_transfer.geometry.camera import (
    decompose_projection,
    pose_to_matrix,
    relative_pose,
    stereo_relative_pose,
)

#: Frames of each sequence of the KITTI Odometry benchmark (image_0 files of the original download, the lines of its
#: times.txt): what ``python -m geo_transfer.run.sweeps plan`` sizes a ``data.ratio`` job by without reading the data.
SEQUENCE_FRAMES = {"00": 4541, "01": 1101, "02": 4661, "03": 801, "04": 271, "05": 2761, "06": 1101, "07": 1101,
                   "08": 4071, "09": 1591, "10": 1201}


LAYOUT = (
    "<root>/sequences/NN/{image_0,image_1}/NNNNNN.png, <root>/sequences/NN/calib.txt (and times.txt), "
    "<root>/poses/NN.txt (the original KITTI Odometry layout)"
)


def kitti_camera(calib: dict[str, np.ndarray], name: str, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(K, R, t)`` of projection matrix ``name`` (``"P0"``..``"P3"``) of a calib file: P ∝ K [R | t]."""
    if name not in calib:
        raise DataError(f"{path} has no {name} line; it has {sorted(calib)}, expected P0, P1, P2, P3 and Tr")
    K, R, t = decompose_projection(torch.from_numpy(calib[name]))
    return K.numpy(), R.numpy(), t.numpy()


class KittiDataModule(FundamentalDataModule):
    """F pairs from KITTI Odometry gray stereo sequences.

    Args (beyond :class:`~geo_transfer.data.pairs.fmatrix_pairs.FundamentalDataModule`):
        root: dataset folder (see module docstring).
        train_sequences, val_sequences, test_sequences: two-digit sequence names.
        frame_range: optional ``[start, stop)`` of the frames used in every sequence (``None`` = all), e.g. for a
            partial copy of a sequence.
        min_baseline: metres; sequential pairs whose camera moved less are skipped (default 0.1 m, one frame at
            1 m/s).
    """

    name = "kitti"

    def __init__(
        self,
        *,
        root: str,
        train_sequences: Sequence[str] = ("00", "02", "03", "05"),
        val_sequences: Sequence[str] = ("06", "07", "08"),
        test_sequences: Sequence[str] = ("09",),
        frame_range: Sequence[int] | None = None,
        min_baseline: float = 0.1,
        **kwargs,
    ) -> None:
        super().__init__(min_baseline=min_baseline, **kwargs)
        self.root = root
        self.sequences = {
            "train": [sequence_name(s) for s in train_sequences],
            "val": [sequence_name(s) for s in val_sequences],
            "test": [sequence_name(s) for s in test_sequences],
        }
        if frame_range is not None and (len(frame_range) != 2 or not 0 <= frame_range[0] < frame_range[1]):
            raise ConfigError(f"data.frame_range={list(frame_range)}: expected [start, stop) with 0 <= start < stop")
        self.frame_range = None if frame_range is None else (int(frame_range[0]), int(frame_range[1]))

    def _root(self) -> Path:
        root = Path(self.root).expanduser()
        if not root.is_dir():
            raise DataNotFoundError(f"data.root={root} does not exist; expected {LAYOUT}")
        if not (root / "sequences").is_dir():
            raise DataNotFoundError(f"data.root={root} has no sequences/ folder; expected {LAYOUT}")
        return root

    def check_data(self):
        """The check of what this module reads (its sequences, ``frame_range`` and pairing; image headers sampled),
        run before setup by :func:`geo_transfer.data.commands.check.check_run_data`."""
        from geo_transfer.data.kitti.kitti_official import check_kitti

        self._root()  # a missing root is reported as the module reports it
        seqs = sorted({s for stage in self.sequences.values() for s in stage})
        return check_kitti(self.root, seqs, needed=seqs, pairing=self.pairing, frame_range=self.frame_range,
                           headers="sample", official=False)

    def frames(self, root: Path, seq: str) -> tuple[int, str]:
        """Number of frames of a sequence and where that number comes from (``times.txt`` or the image count)."""
        seq_dir = root / "sequences" / seq
        times = seq_dir / "times.txt"
        if times.is_file():
            return len(read_kitti_times(times)), str(times)
        images = sorted((seq_dir / "image_0").glob("*.png"))
        if not images:
            raise DataNotFoundError(f"no images in {seq_dir / 'image_0'}; expected {LAYOUT}")
        return len(images), f"{len(images)} images in {seq_dir / 'image_0'}"

    def sequence_pairs(self, root: Path, seq: str) -> list[ViewPair]:
        """Candidate pairs of one sequence, in frame order (before degenerate pairs are removed)."""
        seq_dir = root / "sequences" / seq
        if not seq_dir.is_dir():
            raise DataNotFoundError(f"KITTI sequence {seq} not found: {seq_dir} does not exist; expected {LAYOUT}")
        calib_path = seq_dir / "calib.txt"
        calib = read_kitti_calib(calib_path)
        n_frames, counted_by = self.frames(root, seq)
        start, stop = self.frame_range or (0, n_frames)
        if start >= n_frames:
            raise ConfigError(f"data.frame_range={[start, stop]}: sequence {seq} has only {n_frames} frames ({counted_by})")
        frames = range(start, min(stop, n_frames))
        cameras = ("image_0", "image_1") if self.pairing == "stereo" else ("image_0",)
        for cam in cameras:
            missing = [f for f in frames if not (seq_dir / cam / f"{f:06d}.png").is_file()]
            if missing:
                raise DataNotFoundError(
                    f"image not found: {seq_dir / cam / f'{missing[0]:06d}.png'} ({len(missing)} of the {len(frames)} "
                    f"frames {frames.start}..{frames.stop - 1} listed by {counted_by} are missing in {seq_dir / cam}); "
                    "complete the download or restrict data.frame_range"
                )
        image = lambda cam, f: str(seq_dir / cam / f"{f:06d}.png")  # noqa: E731
        cam0 = kitti_camera(calib, "P0", calib_path)
        if self.pairing == "stereo":
            cam1 = kitti_camera(calib, "P1", calib_path)
            R, t = stereo_relative_pose(cam0, cam1)
            return [
                ViewPair(image("image_0", f), image("image_1", f), cam0[0], cam1[0], R, t, seq, f, f, "image_0", "image_1")
                for f in frames
            ]
        poses_path = root / "poses" / f"{seq}.txt"
        if not poses_path.is_file():
            raise DataNotFoundError(f"pairing=sequential needs the poses file {poses_path}; expected {LAYOUT}")
        poses = read_kitti_poses(poses_path)
        if len(poses) != n_frames:
            raise DataError(
                f"{poses_path} has {len(poses)} poses but sequence {seq} has {n_frames} frames ({counted_by}); "
                "the poses must list one pose per frame"
            )
        T = pose_to_matrix(torch.from_numpy(poses))
        pairs = []
        for f, g in sequential_frame_pairs(frames, self.frame_gaps):
            R, t = relative_pose(T[f], T[g])
            pairs.append(
                ViewPair(image("image_0", f), image("image_0", g), cam0[0], cam0[0], R.numpy(), t.numpy(),
                         seq, f, g, "image_0", "image_0")
            )
        return pairs

    def pair_pools(self) -> dict[str, list[ViewPair]]:
        root = self._root()
        memo: dict[str, list[ViewPair]] = {}
        pools = {}
        for stage, seqs in self.sequences.items():
            pools[stage] = []
            for seq in seqs:
                if seq not in memo:
                    memo[seq] = self.sequence_pairs(root, seq)
                pools[stage].extend(memo[seq])
        return pools

    def describe(self):
        return {**super().describe(), **{f"{s}_sequences": list(v) for s, v in self.sequences.items()}}
