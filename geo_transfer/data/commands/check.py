"""Checking a data set's tree against what it should hold: ``python -m geo_transfer.data check <name> --root DIR``.

Each data set's facts (official frame counts, image sizes, files per sequence or scene) and its check live beside
its reader (:mod:`geo_transfer.data.kitti.kitti_official`, :mod:`~geo_transfer.data.flyingthings.flyingthings_official`,
:mod:`~geo_transfer.data.imagenette.imagenette_official`); this module holds what they share: the :class:`Report` (one row
per folder or file, printed as one table) and the cheap probes (file listings with their sizes, image headers).
Nothing is decoded: a header gives an image's size, a listing its presence and bytes.

The same checks run at the start of every run for what that run needs (:func:`check_run_data`, with
``headers="sample"``), before any cache is built.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from PIL import Image

from geo_transfer.errors import DataError

log = logging.getLogger(__name__)

OK, PARTIAL, MISSING, WRONG = "ok", "partial", "missing", "wrong"
HEADER_MODES = ("all", "sample", "none")


@dataclass
class Row:
    """One checked item of a tree.

    Attributes:
        item: the folder or file, relative to the root (``sequences/01/image_0``).
        expected: what it should hold (``1101 PNG 1241x376``).
        found: what it holds, naming what is missing or wrong.
        status: ``ok``, ``partial`` (some of it), ``missing`` (none of it) or ``wrong`` (there, but not as expected).
        needed: whether a grid needs it (a problem with it makes the check fail).
        error: the reader's own message, where a reader refused a file (what a run would have stopped with).
    """

    item: str
    expected: str
    found: str
    status: str
    needed: bool = True
    error: str | None = None


@dataclass
class Report:
    """The rows of one check, with the files and bytes it saw (for the disk a full copy needs)."""

    dataset: str
    root: Path
    rows: list[Row] = field(default_factory=list)
    files: int = 0
    bytes: int = 0
    notes: list[str] = field(default_factory=list)

    def add(self, *rows: Row) -> None:
        self.rows.extend(rows)

    @property
    def problems(self) -> list[Row]:
        """Rows that are not ``ok``."""
        return [r for r in self.rows if r.status != OK]

    @property
    def blocking(self) -> list[Row]:
        """Problems with something a grid needs."""
        return [r for r in self.problems if r.needed]

    def table(self) -> str:
        """All rows as one plain-text table (the longest column, ``found``, last), then a summary line."""
        head = ("item", "status", "expected", "found")
        cells = [(r.item, r.status if r.needed or r.status == OK else f"{r.status} (not needed)", r.expected, r.found)
                 for r in self.rows]
        widths = [max([len(head[i])] + [len(c[i]) for c in cells]) for i in range(3)]
        fmt = lambda c: "  ".join(f"{x:<{w}}" for x, w in zip(c[:3], widths, strict=True)) + "  " + c[3]  # noqa: E731
        lines = [f"{self.dataset} at {self.root}", fmt(head), fmt(tuple("-" * w for w in (*widths, 5)))]
        lines += [fmt(c) for c in cells]
        lines += ["", self.summary(), *self.notes]
        return "\n".join(lines)

    def summary(self) -> str:
        n_bad, n_block = len(self.problems), len(self.blocking)
        seen = f"{self.files} files, {human_bytes(self.bytes)}"
        if not n_bad:
            return f"{self.dataset}: complete ({len(self.rows)} items checked; {seen})"
        state = "partial: a grid cannot run on it" if n_block else "usable: no grid needs what is missing or wrong"
        return (f"{self.dataset}: {state} ({len(self.rows)} items checked, {n_bad} with problems, {n_block} of them "
                f"needed by a grid; {seen})")

    def raise_if_blocking(self, command: str) -> None:
        """Raise a :class:`DataError` naming the first blocking problem and how many there are.

        Args:
            command: the ``check`` command line that prints the whole table.
        """
        bad = self.blocking
        if not bad:
            return
        first = bad[0]
        more = f" (and {len(bad) - 1} more problems)" if len(bad) > 1 else ""
        what = first.error or f"{self.root / first.item}: {first.found}; expected {first.expected}"
        raise DataError(f"{what}{more}. `{command}` lists everything that is missing or wrong")


def comma_list(text: str | Sequence[str]) -> list[str]:
    """``"00, 02"`` or ``["00", "02"]`` -> ``["00", "02"]`` (a command-line or config list of names)."""
    return [str(t).strip() for t in (text.split(",") if isinstance(text, str) else text) if str(t).strip()]


def human_bytes(n: float) -> str:
    """``1536`` -> ``1.5 KiB``."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def listing(folder: Path) -> dict[str, int]:
    """``{file name: bytes}`` of the regular files directly in ``folder`` (empty if it does not exist); one
    directory read, no file is opened."""
    out: dict[str, int] = {}
    try:
        with os.scandir(folder) as it:
            for entry in it:
                if entry.is_file():
                    out[entry.name] = entry.stat().st_size
    except (FileNotFoundError, NotADirectoryError):
        pass
    return out


def ranges(numbers: Iterable[int], width: int) -> str:
    """``[1, 2, 3, 7]`` -> ``000001-000003, 000007`` (at most four runs shown, then ``...``)."""
    numbers = sorted(numbers)
    runs: list[tuple[int, int]] = []
    for n in numbers:
        if runs and n == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], n)
        else:
            runs.append((n, n))
    shown = [f"{a:0{width}d}" if a == b else f"{a:0{width}d}-{b:0{width}d}" for a, b in runs[:4]]
    return ", ".join(shown) + (", ..." if len(runs) > 4 else "")


def image_size(path: Path) -> tuple[int, int] | str:
    """``(W, H)`` from the header of an image file, or why it cannot be read."""
    try:
        with Image.open(path) as im:
            return im.size
    except (OSError, SyntaxError, ValueError) as e:
        return f"unreadable header ({e})"


def _unreadable(sizes: dict) -> str | None:
    bad = [(s, fs) for s, fs in sizes.items() if isinstance(s, str)]
    return None if not bad else bad[0]


def sample(names: Sequence[str], mode: str) -> list[str]:
    """The files whose headers are read: all of them, the first, middle and last, or none."""
    if mode not in HEADER_MODES:
        raise ValueError(f"headers={mode!r}: expected one of {HEADER_MODES}")
    if mode == "all" or len(names) <= 3:
        return list(names) if mode != "none" else []
    return [] if mode == "none" else [names[0], names[len(names) // 2], names[-1]]


def frames_row(
    report: Report,
    folder: Path,
    item: str,
    frames: Sequence[int],
    name: str,
    size: tuple[int, int] | None,
    headers: str,
    needed: bool = True,
    what: str = "PNG",
) -> Row:
    """The row of one folder of numbered frames: are they all there, non-empty, and of the expected size?

    Args:
        report: its ``files`` and ``bytes`` grow by the frames found.
        folder: the folder.
        item: its name in the table.
        frames: the frame numbers it should hold.
        name: file-name pattern of a frame, e.g. ``"{:06d}.png"``.
        size: ``(W, H)`` every image should have (``None``: any, but the same for all).
        headers: which headers are read (:func:`sample`).
        needed: whether a grid needs this folder.
    """
    present = listing(folder)
    width = len(name.format(0).split(".")[0])
    expected = f"{len(frames)} {what}" + (f" {size[0]}x{size[1]}" if size else "")
    found_frames = [f for f in frames if name.format(f) in present]
    missing = [f for f in frames if name.format(f) not in present]
    empty = [f for f in found_frames if present[name.format(f)] == 0]
    report.files += len(found_frames)
    report.bytes += sum(present[name.format(f)] for f in found_frames)
    if not found_frames:
        why = "folder missing" if not folder.is_dir() else f"none of them ({len(present)} other files)"
        return Row(item, expected, why, MISSING, needed)
    problems = []
    if missing:
        listed = (", ".join(f"{item}/{name.format(f)}" for f in missing) if len(missing) <= 3
                  else f"{ranges(missing, width)} ({len(missing)} files)")
        problems.append(f"missing {listed}")
    if empty:
        problems.append(f"empty files: {ranges(empty, width)}")
    sizes: dict[tuple[int, int] | str, list[int]] = {}
    for f in sample([f for f in found_frames if f not in empty], headers):
        sizes.setdefault(image_size(folder / name.format(f)), []).append(f)
    want = size or (next(iter(sizes)) if sizes else None)
    wrong = {s: fs for s, fs in sizes.items() if s != want}
    for s, fs in wrong.items():
        shown = f"{s[0]}x{s[1]}" if isinstance(s, tuple) else s
        problems.append(f"{len(fs)} of {sum(map(len, sizes.values()))} headers read say {shown}: "
                        f"{item}/{name.format(fs[0])}" + (" ..." if len(fs) > 1 else ""))
    found = f"{len(found_frames)} of {len(frames)}" + (f" ({ranges(found_frames, width)})" if missing else "")
    if not problems:
        return Row(item, expected, found, OK, needed)
    status = WRONG if (empty or wrong) and not missing else PARTIAL
    error = None
    if (bad := _unreadable(sizes)) is not None:
        error = f"cannot read the image header of {folder / name.format(bad[1][0])}: {bad[0]}"
    return Row(item, expected, f"{found}; " + "; ".join(problems), status, needed, error)


def text_row(report: Report, item: str, path: Path, expected: str, read, needed: bool = True) -> Row:
    """The row of one text file read by ``read(path) -> str`` (what it holds, compared with ``expected``); ``read``
    raises the project's :class:`DataError` naming the line when the file is malformed."""
    if not path.is_file():
        return Row(item, expected, "file missing", MISSING, needed)
    report.files, report.bytes = report.files + 1, report.bytes + path.stat().st_size
    try:
        found = read(path)
    except DataError as e:
        return Row(item, expected, str(e).replace(f"{path}, ", "").replace(str(path), "the file"), WRONG, needed,
                   str(e))
    return Row(item, expected, found, OK if found == expected else WRONG, needed)


def check_run_data(dm) -> None:
    """The check of what one run needs, before any cache is built: the data module's own ``check_data`` (a
    :class:`Report` of the files its sequences or scenes need, image headers sampled), raising a
    :class:`DataError` that names the first problem. Data modules without one (the embedded sample data) pass."""
    check = getattr(dm, "check_data", None)
    if check is None:
        return
    report = check()
    if report is None:
        return
    for row in report.problems:
        log.warning("data check: %s: %s (expected %s)", row.item, row.found, row.expected)
    report.raise_if_blocking(f"python -m geo_transfer.data check {report.dataset} --root {report.root}")
