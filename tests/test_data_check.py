"""``python -m geo_transfer.data check``: one table of what a tree lacks against the official counts, exit 2 when a
grid could not run on it; and the same check at the start of every run, before any cache is built."""

from __future__ import annotations

import re

import cv2
import numpy as np
import pytest
from test_data_kitti import H, W, kitti_dm, make_kitti

from geo_transfer.data.commands import main as commands
from geo_transfer.data.commands.check import check_run_data
from geo_transfer.data.imagenette import imagenette_official
from geo_transfer.data.kitti import kitti_official
from geo_transfer.errors import DataError
from geo_transfer.run.training import train

from conftest import FAST_COMMON, compose


def check(argv, capsys):
    rc = commands.main(["check", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def row(out: str, item: str) -> list[str]:
    """``[item, status, expected, found]`` of the table row of ``item``."""
    line = next(line for line in out.splitlines() if line.startswith(item + " "))
    return re.split(r"\s{2,}", line, maxsplit=3)


@pytest.mark.realdata
def test_the_kitti_slice_is_reported_as_a_partial_tree(shared_data, capsys):
    root = shared_data / "kitti_odometry"
    rc, out, err = check(["kitti", "--root", str(root)], capsys)
    assert rc == 2 and err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert "a grid cannot run on this kitti tree: 8 items it needs are missing or wrong" in err
    # which sequences: every sequence the grids read is missing, 04 and 10 too (not needed)
    for seq in ("00", "02", "03", "05", "06", "07", "08", "09"):
        assert row(out, f"sequences/{seq}")[1] == "missing"
    assert row(out, "sequences/04")[1] == "missing (not needed)"
    # which frames: 21 of the 1101 of sequence 01, in both cameras; its text files are whole
    for cam in ("image_0", "image_1"):
        assert row(out, f"sequences/01/{cam}")[1:] == [
            "partial (not needed)", "1101 PNG 1241x376", "21 of 1101 (000000-000020); missing 000021-001100 (1080 files)"]
    for item in ("sequences/01/calib.txt", "sequences/01/times.txt", "poses/01.txt"):
        assert row(out, item)[1] == "ok"
    assert "frames present (image_0): 01: 000000-000020 (21 of 1101 frames)" in out
    # what a run on the slice reads (its data.frame_range) is all there
    rc, out, _ = check(["kitti", "--root", str(root), "--sequences", "01", "--frame-range", "0", "21"], capsys)
    assert rc == 0 and "kitti: complete (5 items checked; 45 files" in out


def _linked_copy(src, dst, leave_out: str):
    """A tree of symlinks to ``src``'s files (the slice is never copied), without ``leave_out``."""
    for path in src.rglob("*"):
        rel = path.relative_to(src)
        if path.is_file() and rel.as_posix() != leave_out:
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            (dst / rel).symlink_to(path)
    return dst


@pytest.mark.realdata
def test_a_tree_with_one_missing_image_names_it(shared_data, tmp_path, capsys):
    root = _linked_copy(shared_data / "kitti_odometry", tmp_path / "kitti", "sequences/01/image_1/000007.png")
    rc, out, err = check(["kitti", "--root", str(root), "--sequences", "01", "--frame-range", "0", "21"], capsys)
    assert rc == 2 and "1 items it needs are missing" in err
    assert row(out, "sequences/01/image_1")[1:] == [
        "partial", "21 PNG 1241x376", "20 of 21 (000000-000006, 000008-000020); missing sequences/01/image_1/000007.png"]
    # a run on that tree stops before anything is built, naming the file
    dm = kitti_dm(root, tmp_path / "cache", train_sequences=["01"], val_sequences=["01"], test_sequences=["01"],
                  frame_range=[0, 21])
    with pytest.raises(DataError, match=r"missing sequences/01/image_1/000007\.png; expected 21 PNG\. "
                                        r"`python -m geo_transfer.data check kitti --root .*` lists everything"):
        check_run_data(dm)
    assert not (tmp_path / "cache").exists()


def test_training_checks_the_tree_before_any_cache(tmp_path):
    root = make_kitti(tmp_path / "kitti")
    (root / "sequences/00/image_1/000005.png").unlink()
    cfg = compose(["task=fmatrix", *FAST_COMMON, "data=kitti", f"data.root={root}", "data.train_sequences=[00]",
                   "data.val_sequences=[00]", "data.test_sequences=[00]"], tmp_path)
    with pytest.raises(DataError, match=r"missing sequences/00/image_1/000005\.png.* lists everything"):
        train(cfg)
    assert not list((tmp_path / "cache").rglob("*"))  # the folder was checked writable; nothing was built in it


def test_official_sizes_and_counts(tmp_path, monkeypatch, capsys):
    root = make_kitti(tmp_path / "kitti", n_frames=6)
    monkeypatch.setattr(kitti_official, "FRAMES", {"00": 6, "01": 4})
    monkeypatch.setattr(kitti_official, "IMAGE_SIZES", {"00": (W, H), "01": (W, H)})
    cv2.imwrite(str(root / "sequences/00/image_0/000003.png"), np.zeros((H, W - 2), np.uint8))
    (root / "sequences/00/calib.txt").write_text("P0: 1 2 3\n")
    rc, out, _ = check(["kitti", "--root", str(root), "--sequences", "00,01"], capsys)
    assert rc == 2
    assert row(out, "sequences/00/image_0")[1:] == [
        "wrong", f"6 PNG {W}x{H}", f"6 of 6; 1 of 6 headers read say {W - 2}x{H}: sequences/00/image_0/000003.png"]
    assert row(out, "sequences/00/calib.txt")[3].startswith("line 1: expected 'NAME: 12 numbers'")
    assert row(out, "sequences/00/image_1")[1] == "ok"
    assert row(out, "sequences/01")[1] == "missing"
    # --headers sample reads the first, middle and last header only: 000003 is the middle one of six
    rc, out, _ = check(["kitti", "--root", str(root), "--sequences", "00", "--headers", "sample"], capsys)
    assert "1 of 3 headers read say" in row(out, "sequences/00/image_0")[3]


def test_imagenette_facts_agree_with_torchvision():
    from torchvision.datasets.imagenette import Imagenette

    url, md5 = Imagenette._ARCHIVES["full"]
    (archive,) = imagenette_official.ARCHIVES
    assert (archive.url, archive.md5) == (url, md5)
    assert imagenette_official.CLASSES == tuple(sorted(Imagenette._WNID_TO_CLASS))


def test_run_time_check_of_a_kitti_module_follows_its_frame_range(tmp_path):
    root = make_kitti(tmp_path / "kitti", n_frames=8)
    (root / "sequences/00/image_0/000007.png").unlink()
    check_run_data(kitti_dm(root, tmp_path / "cache", frame_range=[0, 7]))  # frame 7 is not read: fine
    with pytest.raises(DataError, match=r"image_0/000007\.png"):
        check_run_data(kitti_dm(root, tmp_path / "cache"))


def test_the_data_command_exits_2_on_bad_input_and_keeps_the_traceback_of_a_bug(tmp_path, capsys, monkeypatch):
    # The shared error path of every command line: the project's errors are one ``error:`` line and status 2 ...
    import subprocess
    import sys

    from conftest import ROOT

    done = subprocess.run([sys.executable, "-m", "geo_transfer.data", "check", "kitti", "--root", str(tmp_path / "none")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr[-2000:]
    assert done.stderr.startswith("error: ") and len(done.stderr.strip().splitlines()) == 1, done.stderr
    # ... anything else is a bug: it propagates with its traceback (status 1 from the interpreter)
    def bug(*args, **kwargs):
        raise RuntimeError("a bug in a check")

    monkeypatch.setattr(commands, "run_check", bug)
    with pytest.raises(RuntimeError, match="a bug in a check"):
        commands.main(["check", "kitti", "--root", str(tmp_path)])
