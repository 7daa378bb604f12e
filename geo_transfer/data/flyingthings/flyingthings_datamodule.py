"""FlyingThings3D fundamental-matrix pairs (``data=flyingthings``).

Layout under ``root`` (the original SceneFlow one)::

    frames_cleanpass/{TRAIN,TEST}/{A,B,C}/NNNN/{left,right}/NNNN.png
    camera_data/{TRAIN,TEST}/{A,B,C}/NNNN/camera_data.txt      (needed for pairing=sequential)

Splits: the TEST scenes are the test set. The TRAIN scenes are divided into training and validation *by scene*
(``val_scenes``: a number of scenes held out evenly spaced over the sorted TRAIN scenes, or an explicit list
such as ``["A/0032"]``), so no validation pair shares objects or camera path with a training pair. For the same
reason the few-shot parts are made of whole scenes (a seeded random partition of the training scenes).

Pairings:

- ``stereo``: left and right of one frame. SceneFlow's right camera is the left one shifted by one Blender unit
  along its x-axis with the same orientation, so R = I and t = (-1, 0, 0) in OpenCV axes; no camera file needed.
- ``sequential``: the left camera at frames i and i + ``frame_gap``; poses from ``camera_data.txt`` (Blender
  camera-to-world) converted with :func:`~geo_transfer.geometry.camera.blender_to_opencv`.

Intrinsics are not in the dataset's files; they are config values (``focal_px``, ``principal_point``, for
``intrinsics_size`` images): 1050 px, (479.5, 269.5) at 960 x 540 for FlyingThings3D, Monkaa and the Driving
35 mm scenes; 450 px for the Driving 15 mm scenes.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from geo_transfer.data.flyingthings.sceneflow_io import read_sceneflow_camera_data
from geo_transfer.data.pairs.fmatrix_pairs import FundamentalDataModule
from geo_transfer.data.pairs.images import read_image_size
from geo_transfer.data.pairs.subsets import random_parts
from geo_transfer.data.pairs.view_pairs import ViewPair, sequential_frame_pairs
from geo_transfer.errors import ConfigError, DataNotFoundError
from geo_transfer.geometry.camera import blender_to_opencv, relative_pose

LAYOUT = (
    "<root>/frames_<pass>/{TRAIN,TEST}/{A,B,C}/NNNN/{left,right}/NNNN.png and "
    "<root>/camera_data/{TRAIN,TEST}/{A,B,C}/NNNN/camera_data.txt (the original SceneFlow layout)"
)


class FlyingThingsDataModule(FundamentalDataModule):
    """F pairs from FlyingThings3D renderings.

    Args (beyond :class:`~geo_transfer.data.pairs.fmatrix_pairs.FundamentalDataModule`):
        root: dataset folder (see module docstring).
        render_pass: ``cleanpass`` or ``finalpass`` (the ``frames_<pass>`` folder).
        letters: subsets used, of ``A``, ``B``, ``C``.
        val_scenes: number of TRAIN scenes held out for validation (evenly spaced), or a list of ``"A/0032"`` ids.
        focal_px: fx = fy in pixels of ``intrinsics_size`` images.
        principal_point: (cx, cy) in pixels of ``intrinsics_size`` images.
        intrinsics_size: (W, H) the intrinsics are given for; the images must have this size.
        stereo_baseline: distance of the two cameras, Blender units (the dataset's is 1).
        min_baseline: Blender units; sequential pairs whose camera moved less are skipped.
    """

    name = "flyingthings"

    def __init__(
        self,
        *,
        root: str,
        render_pass: str = "cleanpass",
        letters: Sequence[str] = ("A", "B", "C"),
        val_scenes: int | Sequence[str] = 100,
        focal_px: float = 1050.0,
        principal_point: Sequence[float] = (479.5, 269.5),
        intrinsics_size: Sequence[int] = (960, 540),
        stereo_baseline: float = 1.0,
        min_baseline: float = 0.01,
        **kwargs,
    ) -> None:
        super().__init__(min_baseline=min_baseline, **kwargs)
        self.root, self.render_pass, self.letters = root, render_pass, [str(x) for x in letters]
        self.val_scenes = val_scenes if isinstance(val_scenes, int) else [str(s) for s in val_scenes]
        self.focal_px, self.principal_point = float(focal_px), tuple(float(c) for c in principal_point)
        self.intrinsics_size = tuple(int(s) for s in intrinsics_size)
        self.stereo_baseline = float(stereo_baseline)

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsics in pixels of ``intrinsics_size`` images."""
        (cx, cy), f = self.principal_point, self.focal_px
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def _frames_root(self) -> Path:
        root = Path(self.root).expanduser()
        if not root.is_dir():
            raise DataNotFoundError(f"data.root={root} does not exist; expected {LAYOUT}")
        frames = root / f"frames_{self.render_pass}"
        for split in ("TRAIN", "TEST"):
            if not (frames / split).is_dir():
                raise DataNotFoundError(f"{frames / split} does not exist; expected {LAYOUT}")
        return root

    def check_data(self):
        """The check of what this module reads (its letters, pass and pairing; image headers sampled), run before
        setup by :func:`geo_transfer.data.commands.check.check_run_data`."""
        from geo_transfer.data.flyingthings.flyingthings_official import check_flyingthings

        root = self._frames_root()  # a missing root is reported as the module reports it
        return check_flyingthings(root, self.letters, pairing=self.pairing, headers="sample", official=False,
                                  render_pass=self.render_pass, size=self.intrinsics_size)

    def scenes(self, root: Path, split: str) -> list[str]:
        """Scene ids ``"A/0032"`` of a split, sorted."""
        out = []
        for letter in self.letters:
            folder = root / f"frames_{self.render_pass}" / split / letter
            if not folder.is_dir():
                raise DataNotFoundError(f"{folder} does not exist (data.letters={self.letters}); expected {LAYOUT}")
            out += [f"{letter}/{p.name}" for p in sorted(folder.iterdir()) if p.is_dir() and re.fullmatch(r"\d{4}", p.name)]
        if not out:
            raise DataNotFoundError(f"no scenes in {root / f'frames_{self.render_pass}' / split}/{{{','.join(self.letters)}}}")
        return out

    def scene_pairs(self, root: Path, split: str, scene: str) -> list[ViewPair]:
        """Candidate pairs of one scene, in frame order."""
        scene_dir = root / f"frames_{self.render_pass}" / split / scene
        left = sorted(int(p.stem) for p in (scene_dir / "left").glob("*.png") if p.stem.isdigit())
        if not left:
            raise DataNotFoundError(f"no frames in {scene_dir / 'left'}; expected {LAYOUT}")
        image = lambda side, f: scene_dir / side / f"{f:04d}.png"  # noqa: E731
        sequence = f"{split}/{scene}"
        K = self.K
        if self.pairing == "stereo":
            missing = [image("right", f) for f in left if not image("right", f).is_file()]
            if missing:
                raise DataNotFoundError(f"image not found: {missing[0]} (the right view of a frame in {scene_dir / 'left'})")
            t = np.array([-self.stereo_baseline, 0.0, 0.0])
            return [
                ViewPair(str(image("left", f)), str(image("right", f)), K, K, np.eye(3), t, sequence, f, f, "left", "right")
                for f in left
            ]
        cams = read_sceneflow_camera_data(root / "camera_data" / split / scene / "camera_data.txt")
        pose = lambda f: blender_to_opencv(torch.from_numpy(cams[f]["L"]))  # noqa: E731
        pairs = []
        for f, g in sequential_frame_pairs(left, self.frame_gaps):
            R, t = relative_pose(pose(f), pose(g))
            pairs.append(
                ViewPair(str(image("left", f)), str(image("left", g)), K, K, R.numpy(), t.numpy(), sequence, f, g, "left", "left")
            )
        return pairs

    def _split_train_val(self, scenes: list[str]) -> tuple[list[str], list[str]]:
        if isinstance(self.val_scenes, int):
            if not 0 < self.val_scenes < len(scenes):
                raise ConfigError(
                    f"data.val_scenes={self.val_scenes}: expected 0 < val_scenes < {len(scenes)} (the TRAIN scenes found)"
                )
            held = {scenes[i] for i in np.linspace(0, len(scenes) - 1, self.val_scenes).round().astype(int)}
        else:
            unknown = sorted(set(self.val_scenes) - set(scenes))
            if unknown:
                raise ConfigError(f"data.val_scenes: {unknown} are not TRAIN scenes of {self.root} (letters {self.letters})")
            held = set(self.val_scenes)
        train = [s for s in scenes if s not in held]
        if not train:
            raise ConfigError(f"data.val_scenes holds out all {len(scenes)} TRAIN scenes; none is left for training")
        return train, [s for s in scenes if s in held]

    def _check_intrinsics_size(self, pairs: list[ViewPair]) -> None:
        wh = read_image_size(pairs[0].file1)
        if tuple(wh) != self.intrinsics_size:
            raise ConfigError(
                f"{pairs[0].file1} is {wh[0]}x{wh[1]} but the intrinsics (data.focal_px, data.principal_point) are "
                f"for {self.intrinsics_size[0]}x{self.intrinsics_size[1]} images (data.intrinsics_size)"
            )

    def pair_pools(self) -> dict[str, list[ViewPair]]:
        root = self._frames_root()
        train_scenes, val_scenes = self._split_train_val(self.scenes(root, "TRAIN"))
        groups = {"train": ("TRAIN", train_scenes), "val": ("TRAIN", val_scenes), "test": ("TEST", self.scenes(root, "TEST"))}
        pools = {stage: [p for s in scenes for p in self.scene_pairs(root, split, s)] for stage, (split, scenes) in groups.items()}
        for pairs in pools.values():
            if pairs:
                self._check_intrinsics_size(pairs)
        return pools

    def train_parts(self, pairs: Sequence[ViewPair]) -> list[np.ndarray]:
        """Disjoint parts made of whole scenes: a seeded random partition of the training scenes."""
        scenes = list(dict.fromkeys(p.sequence for p in pairs))
        of_scene: dict[str, list[int]] = {}
        for i, p in enumerate(pairs):
            of_scene.setdefault(p.sequence, []).append(i)
        return [
            np.array(sorted(i for s in part for i in of_scene[scenes[s]]), dtype=np.int64)
            for part in random_parts(len(scenes), self.n_splits, self.subset_seed)
        ]

    def cache_params(self):
        return {**super().cache_params(), "render_pass": self.render_pass}
