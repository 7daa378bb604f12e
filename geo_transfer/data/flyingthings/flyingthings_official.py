"""What the FlyingThings3D release holds, where it comes from, and the check of a tree against it.

Facts (the reader is :mod:`geo_transfer.data.flyingthings.sceneflow_io`, the data module
:mod:`geo_transfer.data.flyingthings.flyingthings_datamodule`):

- Every scene ``{TRAIN,TEST}/{A,B,C}/NNNN`` holds the stereo frames 0006-0015 (``left/`` and ``right/``), 960x540
  PNG, and its ``camera_data.txt`` the L and R camera of each of them (the publisher's page, "Scene Flow Datasets",
  https://lmb.informatik.uni-freiburg.de/resources/datasets/SceneFlowDatasets.en.html: "960x540 pixel resolution").
- TRAIN holds 22,390 stereo frames and TEST 4,370 (2,239 and 437 scenes of ten frames): the counts of every
  stereo benchmark on SceneFlow ("35454 training & 4370 testing images", 22,390 of the training ones from
  FlyingThings3D). Not from the publisher's page, which states "more than 39000 stereo frames" for the three sets;
  the check reports the scene counts against them, per split, over the three letters.
- Archives: ``flyingthings3d__frames_cleanpass.tar`` ("37 GB", the RGB clean pass, PNG) under
  ``.../SceneFlowDatasets_CVPR16/Release_april16/data/FlyingThings3D/raw_data/`` and
  ``flyingthings3d__camera_data.tar`` under ``.../CameraData_august16/data/FlyingThings3D/raw_data/``. No checksum or
  exact size was found from the publisher: ``fetch`` checks the size the server announces and records the sha256.
  Some frames of the full release are known to lack their camera poses (``ivantishchenko/
  Self-Supervised_Non-Rigid_Flow_and_Ego-Motion`` lists them in ``data_preprocess/pose/POSE.txt``): the check names
  such scenes; only ``pairing=sequential`` needs the poses.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from geo_transfer.data.commands.check import (
    MISSING,
    OK,
    PARTIAL,
    WRONG,
    Report,
    Row,
    comma_list,
    human_bytes,
    image_size,
    listing,
    ranges,
    sample,
)
from geo_transfer.data.commands.release import Archive, Release
from geo_transfer.data.flyingthings.sceneflow_io import read_sceneflow_camera_data
from geo_transfer.errors import ConfigError, DataError

FRAMES = tuple(range(6, 16))
IMAGE_SIZE = (960, 540)
SPLITS = ("TRAIN", "TEST")
LETTERS = ("A", "B", "C")
VIEWS = ("left", "right")
#: Scenes of each split over the three letters (see module docstring).
SCENES = {"TRAIN": 2239, "TEST": 437}
PAIRINGS = ("stereo", "sequential", "both")

LMB = "https://lmb.informatik.uni-freiburg.de/data/SceneFlowDatasets_CVPR16"
TERMS_URL = "https://lmb.informatik.uni-freiburg.de/resources/datasets/SceneFlowDatasets.en.html"
TERMS = ("FlyingThings3D is provided by the University of Freiburg for research purposes only, without warranty; "
         "commercial use is prohibited and research use must cite Mayer et al., CVPR 2016 (terms of use at "
         f"{TERMS_URL})")
ARCHIVES = (
    Archive("flyingthings3d__frames_cleanpass.tar",
            f"{LMB}/Release_april16/data/FlyingThings3D/raw_data/flyingthings3d__frames_cleanpass.tar", approx="37 GB"),
    Archive("flyingthings3d__camera_data.tar",
            f"{LMB}/CameraData_august16/data/FlyingThings3D/raw_data/flyingthings3d__camera_data.tar"),
)
_MEMBER = re.compile(r"(?:^|/)((?:frames_cleanpass|camera_data)/(?:TRAIN|TEST)/([ABC])/\d{4}/"
                     r"(?:(?:left|right)/\d{4}\.png|camera_data\.txt))$")


def parse_letters(text: str | Sequence[str] | None) -> list[str]:
    """``"A,B"`` -> ``["A", "B"]`` (``None``: all three)."""
    if text is None:
        return list(LETTERS)
    out = comma_list(text)
    bad = [t for t in out if t not in LETTERS]
    if bad:
        raise ConfigError(f"FlyingThings3D letters {bad}: expected some of {list(LETTERS)}")
    return out


def member_path(member: str, letters: Sequence[str]) -> str | None:
    """Where an archive member goes under the root (any leading folder stripped), ``None`` for what is not read."""
    m = _MEMBER.search(member)
    return m.group(1) if m and m.group(2) in letters else None


def _scene_dirs(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_dir() and re.fullmatch(r"\d{4}", p.name)) if folder.is_dir() else []


def _frames(names: dict[str, int]) -> set[int]:
    return {int(n[:4]) for n in names if re.fullmatch(r"\d{4}\.png", n)}


def full_size(bytes_per_pixel: float) -> tuple[int, int]:
    """``(images, bytes)`` of the clean-pass frames of TRAIN and TEST (both views, :data:`SCENES` of ten frames)
    at ``bytes_per_pixel`` of PNG."""
    images = 2 * len(FRAMES) * sum(SCENES.values())
    return images, round(images * IMAGE_SIZE[0] * IMAGE_SIZE[1] * bytes_per_pixel)


def check_flyingthings(
    root: str | Path,
    letters: Sequence[str] | None = None,
    pairing: str = "both",
    headers: str = "all",
    official: bool = True,
    render_pass: str = "cleanpass",
    size: tuple[int, int] | None = None,
) -> Report:
    """Check a FlyingThings3D tree (the layout of :mod:`geo_transfer.data.flyingthings.flyingthings_datamodule`).

    Args:
        root: the folder holding ``frames_<pass>/`` and ``camera_data/``.
        letters: subsets checked (``None``: A, B and C).
        pairing: ``stereo`` needs both views, ``sequential`` the left view and the camera files, ``both`` all.
        headers: image headers read: ``all``, ``sample`` (first, middle and last scene of each letter) or ``none``.
        official: expect frames 0006-0015 in every scene; ``False`` expects what a run reads (the scene's left
            frames, with their right views and camera poses as the pairing needs).
        render_pass: ``cleanpass`` or ``finalpass``.
        size: ``(W, H)`` of every image (``None``: :data:`IMAGE_SIZE`; a run expects its ``data.intrinsics_size``).
    """
    size = tuple(size or IMAGE_SIZE)
    if pairing not in PAIRINGS:
        raise ConfigError(f"pairing={pairing!r}: expected one of {PAIRINGS}")
    root = Path(root).expanduser()
    letters = parse_letters(letters)
    report = Report("flyingthings", root)
    frames_dir = root / f"frames_{render_pass}"
    views = VIEWS if pairing != "sequential" else VIEWS[:1]
    png_bytes = png_count = 0
    for split in SPLITS:
        n_scenes = 0
        for letter in letters:
            folder = frames_dir / split / letter
            item = f"frames_{render_pass}/{split}/{letter}"
            expected = (f"scenes of {len(FRAMES)} frames 0006-0015" if official else "scenes") + \
                f", {' and '.join(views)}, {size[0]}x{size[1]} PNG"
            scenes = _scene_dirs(folder)
            n_scenes += len(scenes)
            if not scenes:
                report.add(Row(item, expected, "folder missing" if not folder.is_dir() else "no scenes", MISSING))
                if pairing != "stereo":
                    report.add(Row(f"camera_data/{split}/{letter}", "camera_data.txt per scene", "not checked "
                                   "(no scenes)", MISSING))
                continue
            incomplete, sizes, cams_bad, cams_missing = [], {}, [], []
            picked = set(sample(scenes, headers))
            for scene in scenes:
                listed = {v: listing(scene / v) for v in VIEWS}
                for v in VIEWS:
                    report.files += len(listed[v])
                    report.bytes += sum(listed[v].values())
                    png_bytes += sum(b for n, b in listed[v].items() if n.endswith(".png"))
                    png_count += sum(1 for n in listed[v] if n.endswith(".png"))
                left = _frames(listed["left"])
                want = set(FRAMES) if official else left
                lacking = {v: sorted(want - _frames(listed[v])) for v in views}
                lacking = {v: f for v, f in lacking.items() if f}
                if lacking or not want:
                    incomplete.append(f"{letter}/{scene.name} " + ", ".join(
                        f"{v} {ranges(fs, 4)}" for v, fs in lacking.items()) if lacking else
                        f"{letter}/{scene.name} no frames")
                if scene in picked:
                    for v in views:
                        names = sorted(n for n in listed[v] if re.fullmatch(r"\d{4}\.png", n))
                        for n in (names if headers == "all" else names[:1]):
                            sizes.setdefault(image_size(scene / v / n), []).append(f"{item}/{scene.name}/{v}/{n}")
                if pairing != "stereo":
                    cam = root / "camera_data" / split / letter / scene.name / "camera_data.txt"
                    if not cam.is_file():
                        cams_missing.append(scene.name)
                        continue
                    report.files, report.bytes = report.files + 1, report.bytes + cam.stat().st_size
                    try:
                        have = set(read_sceneflow_camera_data(cam))
                    except DataError as e:
                        cams_bad.append(f"{scene.name}: {e}")
                        continue
                    lack = sorted(want - have)
                    if lack:
                        cams_bad.append(f"{scene.name}: no pose of frame {ranges(lack, 4)}")
            wrong = {s: fs for s, fs in sizes.items() if s != size}
            problems = []
            if incomplete:
                problems.append(f"{len(incomplete)} incomplete: " + "; ".join(incomplete[:3]) +
                                ("; ..." if len(incomplete) > 3 else ""))
            for s, fs in wrong.items():
                shown = f"{s[0]}x{s[1]}" if isinstance(s, tuple) else s
                problems.append(f"{len(fs)} headers say {shown}: {fs[0]}")
            found = f"{len(scenes)} scenes"
            status = OK if not problems else (WRONG if wrong and not incomplete else PARTIAL)
            report.add(Row(item, expected, "; ".join([found, *problems]), status))
            if pairing != "stereo":
                problems = []
                if cams_missing:
                    problems.append(f"{len(cams_missing)} scenes without camera_data.txt: "
                                    + " ".join(cams_missing[:5]) + (" ..." if len(cams_missing) > 5 else ""))
                if cams_bad:
                    problems.append(f"{len(cams_bad)} with problems: " + "; ".join(cams_bad[:2]) +
                                    ("; ..." if len(cams_bad) > 2 else ""))
                status = OK if not problems else (MISSING if len(cams_missing) == len(scenes) else PARTIAL)
                report.add(Row(f"camera_data/{split}/{letter}", "camera_data.txt with L and R of every frame, per scene",
                               "; ".join([f"{len(scenes) - len(cams_missing)} of {len(scenes)} scenes", *problems]),
                               status))
        if official and list(letters) == list(LETTERS):
            report.add(Row(f"frames_{render_pass}/{split}", f"{SCENES[split]} scenes ({SCENES[split] * len(FRAMES)} "
                           "stereo frames)", f"{n_scenes} scenes", OK if n_scenes == SCENES[split] else
                           (MISSING if not n_scenes else PARTIAL)))
    if png_count and size == IMAGE_SIZE:
        bpp = png_bytes / (png_count * size[0] * size[1])
        images, total = full_size(bpp)
        report.notes.append(f"a complete clean pass: {images} images, about {human_bytes(total)} at the {bpp:.3f} "
                            "bytes per pixel of the PNGs here")
    return report


RELEASE = Release(
    name="flyingthings",
    title="FlyingThings3D (clean pass and camera data)",
    folder="flyingthings3d",
    archives=ARCHIVES,
    terms=TERMS,
    terms_url=TERMS_URL,
    must_accept=True,
    member=lambda member, options: member_path(member, parse_letters(options.get("letters"))),
    check=lambda root, options: check_flyingthings(root, options.get("letters"), headers=options.get("headers",
                                                                                                     "sample")),
)
