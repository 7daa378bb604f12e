"""What the KITTI Odometry release holds, where it comes from, and the check of a tree against it.

Facts (the reader is :mod:`geo_transfer.data.kitti.kitti_io`, the data module :mod:`geo_transfer.data.kitti.kitti_datamodule`):

- Frames per sequence, 00-10 (the sequences with ground-truth poses): 4541, 1101, 4661, 801, 271, 2761, 1101, 1101,
  4071, 1591, 1201. The publisher's page does not list them; they are the lengths every public reader uses, e.g.
  ``InterDigitalInc/CompressAI`` @ ``4fb04564b4227a33075da70d959426c3e80dfa0a`` :
  ``compressai/datasets/pointcloud/semantic_kitti.py`` ``NUM_SAMPLES_PER_SEQUENCE``, and they are the line counts of
  the poses files (sequence 01: 1101 lines in ``poses/01.txt`` and ``times.txt`` of the slice in ``shared/data``).
- Image size per sequence: the three recording days have three rectified sizes, 1241x376 (00-02, 2011_10_03),
  1242x375 (03, 2011_09_26) and 1226x370 (04-10, 2011_09_30), as public readers hard-code them (e.g. a
  ``BASE_SIZES`` table found by the search tool; the slice confirms 1241x376 for 01).
- Archives (https://www.cvlibs.net/datasets/kitti/eval_odometry.php, download links after registration):
  ``data_odometry_gray.zip`` ("22 GB"), ``data_odometry_calib.zip`` ("1 MB"), ``data_odometry_poses.zip``
  ("4 MB"), served from ``https://s3.eu-central-1.amazonaws.com/avg-kitti/``. They unpack to ``dataset/sequences/NN/
  {image_0,image_1,calib.txt,times.txt}`` and ``dataset/poses/NN.txt``; the calib archive's ``calib.txt`` and
  ``times.txt`` replace those of the gray archive (OpenCV's ``datasets/doc/slam_kitti.rst`` says so). The publisher
  gives sizes in whole GB/MB only and no checksums: ``fetch`` checks the size the server announces and the archives'
  own CRCs, and records the sha256 of what it fetched.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from omegaconf import OmegaConf

from geo_transfer.data.commands.check import (
    MISSING,
    OK,
    Report,
    Row,
    comma_list,
    frames_row,
    human_bytes,
    listing,
    ranges,
    text_row,
)
from geo_transfer.data.commands.release import Archive, Release
from geo_transfer.data.kitti.kitti_io import (
    read_kitti_calib,
    read_kitti_poses,
    read_kitti_times,
    sequence_name,
)
from geo_transfer.errors import ConfigError, DataError

#: Frames of each sequence with ground-truth poses (see module docstring).
FRAMES = {"00": 4541, "01": 1101, "02": 4661, "03": 801, "04": 271, "05": 2761, "06": 1101, "07": 1101,
          "08": 4071, "09": 1591, "10": 1201}
#: ``(W, H)`` of the rectified gray images of each sequence.
IMAGE_SIZES = {**{s: (1241, 376) for s in ("00", "01", "02")}, "03": (1242, 375),
               **{s: (1226, 370) for s in ("04", "05", "06", "07", "08", "09", "10")}}
CAMERAS = ("image_0", "image_1")
CALIB_NAMES = ("P0", "P1", "P2", "P3", "Tr")
PAIRINGS = ("stereo", "sequential", "both")

S3 = "https://s3.eu-central-1.amazonaws.com/avg-kitti"
TERMS_URL = "https://www.cvlibs.net/datasets/kitti/eval_odometry.php"
TERMS = ("KITTI Odometry is licensed CC BY-NC-SA 3.0 (non-commercial, attribution, share-alike) and is downloaded "
         f"after registering at {TERMS_URL}")
ARCHIVES = (
    Archive("data_odometry_gray.zip", f"{S3}/data_odometry_gray.zip", approx="22 GB"),
    Archive("data_odometry_calib.zip", f"{S3}/data_odometry_calib.zip", approx="1 MB"),
    Archive("data_odometry_poses.zip", f"{S3}/data_odometry_poses.zip", approx="4 MB"),
)

_CONF = Path(__file__).resolve().parents[3] / "conf" / "data" / "kitti.yaml"
_MEMBER = re.compile(r"^(?:dataset/)?(sequences/(\d\d)/(?:image_[01]/\d{6}\.png|calib\.txt|times\.txt)|poses/(\d\d)\.txt)$")


def grid_sequences() -> list[str]:
    """The sequences the grids read (train, val and test sequences of ``conf/data/kitti.yaml``), sorted."""
    cfg = OmegaConf.load(_CONF)
    seqs = [*cfg.train_sequences, *cfg.val_sequences, *cfg.test_sequences]
    return sorted({sequence_name(s) for s in seqs})


def parse_sequences(text: str | Sequence[str] | None) -> list[str] | None:
    """``"00,02"`` or ``["00", "02"]`` -> ``["00", "02"]`` (``None`` stays ``None``; ``all``: 00-10)."""
    if text is None:
        return None
    items = comma_list(text)
    if items == ["all"]:
        return sorted(FRAMES)
    out = [f"{int(t):02d}" if str(t).isdigit() else str(t) for t in items]
    unknown = [s for s in out if s not in FRAMES]
    if unknown:
        raise ConfigError(f"KITTI sequences {unknown}: expected some of {sorted(FRAMES)} (the sequences with poses)")
    return out


def member_path(member: str, sequences: Sequence[str]) -> str | None:
    """Where an archive member goes under the root (``dataset/`` stripped), or ``None`` for what is not read."""
    m = _MEMBER.match(member)
    if not m:
        return None
    seq = m.group(2) or m.group(3)
    return m.group(1) if seq in sequences else None


def _calib(path: Path) -> str:
    calib = read_kitti_calib(path)
    missing = [n for n in CALIB_NAMES if n not in calib]
    if missing:
        raise DataError(f"{path}: no {', '.join(missing)} line; it has {', '.join(calib)}")
    return ", ".join(CALIB_NAMES) + ": 12 numbers each"


def _rows(reader, what: str = "rows"):
    return lambda path: f"{len(reader(path))} {what}"


def full_size(bytes_per_pixel: float) -> tuple[int, int]:
    """``(images, bytes)`` of the images of sequences 00-10 (both cameras, official counts and sizes) at
    ``bytes_per_pixel`` of PNG."""
    images = sum(2 * n for n in FRAMES.values())
    pixels = sum(2 * n * IMAGE_SIZES[s][0] * IMAGE_SIZES[s][1] for s, n in FRAMES.items())
    return images, round(pixels * bytes_per_pixel)


def full_size_note(bytes_per_pixel: float) -> str:
    images, size = full_size(bytes_per_pixel)
    return (f"a complete tree of 00-10: {images} images, about {human_bytes(size)} at the {bytes_per_pixel:.3f} bytes "
            "per pixel of the PNGs here")


def check_kitti(
    root: str | Path,
    sequences: Sequence[str] | None = None,
    needed: Sequence[str] | None = None,
    pairing: str = "both",
    frame_range: Sequence[int] | None = None,
    headers: str = "all",
    official: bool = True,
) -> Report:
    """Check a KITTI Odometry tree (the layout of :mod:`geo_transfer.data.kitti.kitti_datamodule`).

    Args:
        root: the folder holding ``sequences/`` and ``poses/``.
        sequences: sequences checked (``None``: all of 00-10).
        needed: sequences a grid needs, whose problems fail the check (``None``: the grids' sequences, from
            ``conf/data/kitti.yaml``; sequences outside it are reported as not needed).
        pairing: ``stereo`` needs both cameras and the calibration, ``sequential`` the left camera and the poses,
            ``both`` all of it.
        frame_range: ``[start, stop)`` of the frames needed (``None``: all).
        headers: image headers read per camera folder: ``all``, ``sample`` (first, middle, last) or ``none``.
        official: expect the official frame counts (:data:`FRAMES`) and image sizes (:data:`IMAGE_SIZES`);
            ``False`` expects what the tree's own ``times.txt`` lists (or its image count), as a run reads it.
    """
    if pairing not in PAIRINGS:
        raise ConfigError(f"pairing={pairing!r}: expected one of {PAIRINGS}")
    root = Path(root).expanduser()
    sequences = list(sequences or FRAMES)
    needed = set(grid_sequences() if needed is None else needed)
    report = Report("kitti", root)
    shown: list[str] = []
    image_bytes = image_pixels = 0
    cameras = CAMERAS if pairing != "sequential" else CAMERAS[:1]
    for seq in sequences:
        seq_dir = root / "sequences" / seq
        need = seq in needed
        times = seq_dir / "times.txt"
        count = FRAMES.get(seq) if official else None
        if count is None:  # as the data module counts: times.txt, else the images of image_0
            try:
                count = len(read_kitti_times(times)) if times.is_file() else len(list((seq_dir / "image_0").glob("*.png")))
            except DataError:
                count = len(list((seq_dir / "image_0").glob("*.png")))
        start, stop = frame_range or (0, count)
        frames = range(start, min(stop, count))
        size = IMAGE_SIZES.get(seq) if official else None
        poses = root / "poses" / f"{seq}.txt"
        if not seq_dir.exists() and (pairing == "stereo" or not poses.exists()):  # nothing of it: one row
            what = f"{len(frames)} frames x {len(cameras)} cameras, calib.txt, times.txt"
            report.add(Row(f"sequences/{seq}", what + ("" if pairing == "stereo" else f", poses/{seq}.txt"),
                           "folder missing" + ("" if pairing == "stereo" else f", no poses/{seq}.txt"), MISSING, need))
            continue
        left = listing(seq_dir / "image_0")
        present = [f for f in frames if f"{f:06d}.png" in left]
        if present:
            shown.append(f"{seq}: {ranges(present, 6)} ({len(present)} of {len(frames)} frames)")
        for cam in CAMERAS:
            if size:
                found = [b for n, b in (left if cam == "image_0" else listing(seq_dir / cam)).items()
                         if re.fullmatch(r"\d{6}\.png", n)]
                image_bytes, image_pixels = image_bytes + sum(found), image_pixels + len(found) * size[0] * size[1]
            report.add(frames_row(report, seq_dir / cam, f"sequences/{seq}/{cam}", frames, "{:06d}.png", size, headers,
                                  need and cam in cameras, "PNG"))
        if pairing != "sequential":
            report.add(text_row(report, f"sequences/{seq}/calib.txt", seq_dir / "calib.txt",
                                ", ".join(CALIB_NAMES) + ": 12 numbers each", _calib, need))
        times_row = text_row(report, f"sequences/{seq}/times.txt", times, f"{count} rows", _rows(read_kitti_times),
                             need)
        times_row.needed = need and times_row.status != "missing"  # a run counts the images without it
        report.add(times_row)
        if pairing != "stereo":
            report.add(text_row(report, f"poses/{seq}.txt", root / "poses" / f"{seq}.txt",
                                f"{count} rows of 12 numbers", _rows(read_kitti_poses, "rows of 12 numbers"), need))
    report.notes.append("frames present (image_0): " + ("; ".join(shown) if shown else "none"))
    if image_pixels:
        report.notes.append(full_size_note(image_bytes / image_pixels))
    if not any(r.status == OK for r in report.rows):
        report.notes.append(f"nothing of KITTI Odometry found under {root}: "
                            f"`python -m geo_transfer.data fetch kitti --root {root}` says how to get it")
    return report


RELEASE = Release(
    name="kitti",
    title="KITTI Odometry (gray stereo, calibration, poses)",
    folder="kitti_odometry",
    archives=ARCHIVES,
    terms=TERMS,
    terms_url=TERMS_URL,
    must_accept=True,
    member=lambda member, options: member_path(member, options.get("sequences") or sorted(FRAMES)),
    # a fetched tree must hold all of every sequence fetched, as the publisher counts it
    check=lambda root, options: check_kitti(root, options.get("sequences"), needed=options.get("sequences") or
                                            sorted(FRAMES), headers=options.get("headers", "sample")),
)
