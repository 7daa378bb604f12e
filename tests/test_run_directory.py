"""One process at a time in a run directory, and checkpoints that need their space once, in that directory."""

from __future__ import annotations

import errno
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch

from geo_transfer.errors import DataError
from geo_transfer.run import checkpoints, lock
from geo_transfer.run.lock import RunLock, RunLockedError

from conftest import ROOT

SMALL = ["backbone.img_size=64", "data.crop_size=64", "data.image_size=96", "task.max_shift_px=8",
         "task.max_angle_deg=10"]


def _tiny_run():
    from test_bad_input import TINY_RUN

    return [*TINY_RUN, *SMALL]


def _holder(run_dir: Path) -> subprocess.Popen:
    """Another process that holds ``run_dir``'s lock until it is killed (what a training run does)."""
    code = ("import sys, time; from pathlib import Path; from geo_transfer.run.lock import RunLock\n"
            "with RunLock(Path(sys.argv[1])):\n    print('held', flush=True); time.sleep(600)")
    holder = subprocess.Popen([sys.executable, "-c", code, str(run_dir)], cwd=ROOT, stdout=subprocess.PIPE,
                              text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder


def test_a_second_process_in_a_run_directory_is_refused_naming_the_first(tmp_path, monkeypatch, capsys):
    from test_bad_input import _refused

    from conftest import run_main as _main

    run = tmp_path / "run"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("# the running job's config\n")
    holder = _holder(run)
    try:
        line = _refused(_main("train.py", _tiny_run(), run, monkeypatch, capsys),
                        rf"run directory {run} is in use by pid {holder.pid} on {socket.gethostname()} \(since .*\): "
                        rf"wait for it to finish, or give this run another directory .*remove {run}/run\.lock", run)
        assert "python" in line or "-c" in line  # the other process's command line
        # nothing of the running job was touched: no failed.json, no checkpoints, its .hydra/ as it wrote it
        assert not (run / "failed.json").exists() and not (run / "checkpoints").exists()
        assert (run / ".hydra" / "config.yaml").read_text() == "# the running job's config\n"
        with pytest.raises(RunLockedError, match=f"in use by pid {holder.pid}"):  # and train() itself
            from geo_transfer.run.training import train

            from conftest import compose

            cfg = compose(_tiny_run(), tmp_path)
            train(cfg)
    finally:
        holder.kill()
        holder.wait()
    # the holder died without removing its lock (SIGKILL): stale, replaced, and the run goes ahead
    assert (run / lock.LOCK_FILE).is_file()
    code, err = _main("train.py", _tiny_run(), run, monkeypatch, capsys)
    assert code == 0, err[-3000:]
    assert (run / "metrics.json").is_file() and not (run / lock.LOCK_FILE).exists()  # released on exit
    assert f"replacing the stale lock of pid {holder.pid}" in (run / "train.log").read_text()


def test_a_lock_is_released_on_an_error_and_kept_for_a_live_or_remote_holder(tmp_path):
    run = tmp_path / "run"
    with pytest.raises(RuntimeError), RunLock(run):
        assert json.loads((run / lock.LOCK_FILE).read_text())["pid"] == os.getpid()
        raise RuntimeError("the run failed")
    assert not (run / lock.LOCK_FILE).exists()
    # a lock on another host cannot be checked from here: refused, saying how to remove it
    (run / lock.LOCK_FILE).write_text(json.dumps({"pid": 1, "host": "node-7", "time": "2025-01-01T00:00:00"}))
    with pytest.raises(RunLockedError, match=r"in use by pid 1 on node-7 .*remove .*run\.lock"):
        RunLock(run).acquire()
    # this host, a pid that now belongs to another process (a reused pid): stale
    (run / lock.LOCK_FILE).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "start": 1}))
    with RunLock(run):
        assert json.loads((run / lock.LOCK_FILE).read_text())["start"] == lock._process_start(os.getpid())
    assert not (run / lock.LOCK_FILE).exists()



def test_the_run_directory_check_refuses_a_live_lock_on_rank_zero_only(tmp_path, monkeypatch):
    """A DDP rank that Lightning's launcher starts runs train.py again in the same directory, while rank 0 holds
    the lock: its Hydra callback must not refuse the run (rank 0 did the check)."""
    from lightning.pytorch.utilities import rank_zero_only
    from omegaconf import OmegaConf

    from geo_transfer.run.cli import CheckRunDirectory

    run = tmp_path / "run"
    config = OmegaConf.create({"hydra": {"run": {"dir": str(run)}, "output_subdir": ".hydra"}})
    with RunLock(run):  # this process, alive: a run in progress
        with pytest.raises(SystemExit) as exit_:
            CheckRunDirectory().on_run_start(config)
        assert exit_.value.code == 2
        monkeypatch.setattr(rank_zero_only, "rank", 1)
        CheckRunDirectory().on_run_start(config)  # rank 1 of the same run: no error

# --- checkpoint staging and a full disk -----------------------------------------------------------------------


def test_a_checkpoint_is_staged_beside_its_file_not_in_the_temporary_directory(tmp_path, monkeypatch):
    def no_temporary_files(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device (the system's temporary directory)")

    monkeypatch.setattr(tempfile, "mkstemp", no_temporary_files)  # a full /tmp must not matter
    staged = []
    save = torch.save

    def spy(obj, f):
        staged.append(Path(f.name))
        save(obj, f)

    monkeypatch.setattr(checkpoints.torch, "save", spy)
    target = tmp_path / "checkpoints" / "last.ckpt"
    checkpoints.AtomicCheckpointIO().save_checkpoint({"w": torch.zeros(1000)}, target)
    assert torch.load(target, weights_only=True)["w"].shape == (1000,)
    assert [p.parent for p in staged] == [target.parent] and not list(target.parent.glob(".*.tmp"))


@pytest.mark.parametrize("how", ["free-space", "ENOSPC"])
def test_a_full_disk_is_one_line_naming_the_directory_and_the_space_needed(tmp_path, monkeypatch, how):
    target = tmp_path / "checkpoints" / "last.ckpt"
    target.parent.mkdir()
    target.write_bytes(b"the previous checkpoint")
    if how == "free-space":
        usage = checkpoints.shutil.disk_usage(tmp_path)
        monkeypatch.setattr(checkpoints.shutil, "disk_usage", lambda p: usage._replace(free=2**20))
    else:  # the space went while writing
        def full(obj, f):
            f.write(b"half")
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(checkpoints.torch, "save", full)
    with pytest.raises(DataError, match=rf"^no space left in {target.parent} for checkpoint last\.ckpt: it needs "
                                        r"about 38 MiB and \d+ MiB are free; free some space there"):
        checkpoints.AtomicCheckpointIO().save_checkpoint({"w": torch.zeros(10_000_000)}, target)
    assert target.read_bytes() == b"the previous checkpoint" and not list(target.parent.glob(".*.tmp"))


def test_a_full_disk_stops_a_run_with_one_error_line(tmp_path, monkeypatch, capsys):
    from test_bad_input import _refused

    from conftest import run_main as _main

    usage = checkpoints.shutil.disk_usage(tmp_path)
    monkeypatch.setattr(checkpoints.shutil, "disk_usage", lambda p: usage._replace(free=2**20))
    run = tmp_path / "run"
    _refused(_main("train.py", _tiny_run(), run, monkeypatch, capsys),
             rf"no space left in {run}/checkpoints for checkpoint (best|last)\.ckpt: it needs about \d+ MiB", run)
    assert "DataError" in json.loads((run / "failed.json").read_text())["exception"]
    assert not list((run / "checkpoints").glob("*"))  # no checkpoint, whole or half
