"""A run stopped by a signal (SLURM's preemption or time limit, submitit's warning, ``kill``, Ctrl-C) writes
``last.ckpt`` at once, records that it was interrupted, exits non-zero, and resumes to the metrics of a run that
was never stopped; a run directory moved or copied in between resumes with its best-checkpoint record."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Callback
from omegaconf import open_dict

from geo_transfer.run import lock
from geo_transfer.run import record as run_record
from geo_transfer.run.record import InterruptedRecord

from conftest import FAST_RIGID, ROOT, compose

#: 64-pixel inputs: the code paths of the paper's 224 at a fraction of the cost.
SMALL = ["backbone.img_size=64", "data.crop_size=64", "data.image_size=96", "task.max_shift_px=8",
         "task.max_angle_deg=10"]
# 8 pairs at batch 4: 2 steps per epoch; 8 steps, validating at steps 4 and 8. The best checkpoint is chosen by
# `step` (mode min): the first validation's stays the best, so a resume that skipped it would test another one.
RUN = [*FAST_RIGID, *SMALL, "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "data.n=8",
       "trainer.max_steps=8", "trainer.val_check_interval=4", "+trainer.limit_val_batches=1", "test.baselines=false",
       "callbacks.checkpoint.monitor=step", "callbacks.checkpoint.mode=min"]


class SignalAtStep(Callback):
    """Send ``signum`` to this process in the middle of optimizer step ``step`` while ``armed`` (the resumed run
    carries the same callback, disarmed, so its config is the interrupted run's)."""

    armed = True

    def __init__(self, step: int, signum: int = signal.SIGTERM) -> None:
        self.step, self.signum = step, signum

    def on_train_batch_start(self, trainer, *args) -> None:
        if SignalAtStep.armed and trainer.global_step == self.step - 1:
            os.kill(os.getpid(), self.signum)


def _step(path: Path) -> int:
    return torch.load(path, map_location="cpu", weights_only=True)["global_step"]


def _config(tmp_path: Path, step: int | None = None, signum: int = signal.SIGTERM, run: list[str] = RUN):
    cfg = compose(run, tmp_path)
    if step is not None:
        with open_dict(cfg):
            cfg.callbacks.signal = {"_target_": "test_preemption.SignalAtStep", "step": step, "signum": int(signum)}
    return cfg


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict:
    from geo_transfer.run.training import train

    return train(_config(tmp_path_factory.mktemp("reference")))


@pytest.mark.parametrize("step, signum", [(3, signal.SIGUSR1), (4, signal.SIGTERM)],
                         ids=["SIGUSR1-mid-interval", "SIGTERM-at-a-validation-step"])
def test_a_signal_saves_the_step_records_the_interruption_and_the_rerun_resumes(reference, tmp_path, monkeypatch,
                                                                                 step, signum):
    from geo_transfer.run.training import train

    run = tmp_path / "run"
    last = run / "checkpoints" / "last.ckpt"
    with pytest.raises(SystemExit) as stopped:
        train(_config(tmp_path, step, signum))
    assert stopped.value.code == 128 + signum  # 138 for SIGUSR1, 143 for SIGTERM
    record = InterruptedRecord.read(run / run_record.INTERRUPTED_FILE)
    assert (record.signal, record.step, record.checkpoint, record.pid) == (signal.Signals(signum).name, step,
                                                                           str(last), os.getpid())
    # at once: the step under way, not the last validation (step 3); at step 4 after that step's validation
    assert _step(last) == step
    assert not (run / "metrics.json").exists() and not (run / "failed.json").exists()
    assert not (run / lock.LOCK_FILE).exists()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handlers are put back

    monkeypatch.setattr(SignalAtStep, "armed", False)
    resumed = train(_config(tmp_path, step, signum))
    assert resumed["test"] == reference["test"]  # exactly, on CPU
    assert resumed["val_best"] == reference["val_best"] == {"step": 4.0}
    assert not (run / run_record.INTERRUPTED_FILE).exists()


def test_a_moved_run_directory_resumes_with_its_best_checkpoint(reference, tmp_path, monkeypatch):
    """Stopped at step 6 (best: step 4), moved, resumed: the best must stay step 4. Lightning drops the best score
    when the checkpoint directory has changed; the resume then wrote best-v1.ckpt at step 8 and tested that."""
    from geo_transfer.run.training import train

    first = _interrupted(tmp_path / "first")
    second = tmp_path / "second" / "run"
    second.parent.mkdir()
    shutil.move(first, second)
    monkeypatch.setattr(SignalAtStep, "armed", False)
    resumed = train(_config(second.parent, 6))
    ckpts = second / "checkpoints"
    assert sorted(p.name for p in ckpts.glob("*.ckpt")) == ["best.ckpt", "last.ckpt"]  # no best-v1.ckpt
    assert resumed["checkpoint"] == str(ckpts / "best.ckpt") and _step(ckpts / "best.ckpt") == 4
    assert resumed["val_best"] == reference["val_best"] and resumed["test"] == reference["test"]


def test_a_moved_run_without_its_best_checkpoint_is_refused(tmp_path, monkeypatch, capsys):
    from test_bad_input import _refused

    from conftest import run_main as _main

    first = _interrupted(tmp_path / "first")
    moved = tmp_path / "moved" / "run"
    shutil.move(first, moved)
    (moved / "checkpoints" / "best.ckpt").unlink()
    _refused(_main("train.py", [*RUN, "+callbacks.signal._target_=test_preemption.SignalAtStep",
                                "+callbacks.signal.step=6", "+callbacks.signal.signum=15"], moved, monkeypatch, capsys),
             r"resume=true would continue .*last\.ckpt, written in .*first/run/checkpoints, whose best-checkpoint "
             r"record names best\.ckpt, not in .*moved/run/checkpoints: .*force=true", moved)


def _interrupted(tmp_path: Path) -> Path:
    """A run directory stopped by SIGTERM at step 6 (after the first validation, which wrote best.ckpt)."""
    from geo_transfer.run.training import train

    with pytest.raises(SystemExit):
        train(_config(tmp_path, 6))
    return tmp_path / "run"


@pytest.mark.slow
def test_sigterm_to_the_command_line_exits_143_with_the_record(tmp_path):
    """``kill -TERM`` from outside, while train.py trains: exit status 143 (it was 0), last.ckpt of the step it
    stopped at, interrupted.json, no metrics.json; the command run again resumes and finishes."""
    run = tmp_path / "run"
    args = [sys.executable, str(ROOT / "train.py"), *RUN, "trainer.max_steps=40", f"hydra.run.dir={run}"]
    env = dict(os.environ, HF_HUB_OFFLINE="1", GEO_TRANSFER_CACHE=str(tmp_path / "cache"))
    job = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    last = run / "checkpoints" / "last.ckpt"
    deadline = time.time() + 600
    while not last.is_file() and job.poll() is None and time.time() < deadline:
        time.sleep(0.01)
    job.send_signal(signal.SIGTERM)
    out = job.communicate(timeout=300)[0]
    assert job.returncode == 143, out[-3000:]
    record = InterruptedRecord.read(run / run_record.INTERRUPTED_FILE)
    assert record.signal == "SIGTERM" and record.step == _step(last) and 4 <= record.step < 40
    assert not (run / "metrics.json").exists() and not (run / "failed.json").exists()
    assert not (run / lock.LOCK_FILE).exists()
    assert re.search(rf"interrupted by SIGTERM after step {record.step}", (run / "train.log").read_text())


def test_submitits_handler_runs_after_the_checkpoint_and_lightnings_requeue_is_off(tmp_path, monkeypatch):
    """Under submitit its own handler of its signal (SIGUSR2: requeue, then ``sys.exit(-1)``) is installed before
    the run starts; it must run once the checkpoint and the record are written, and its exit must stand.
    Lightning's SLURM auto-requeue (a second requeue, hpc_ckpt_*.ckpt in the working directory) stays off."""
    from geo_transfer.run.preemption import cluster_plugins
    from geo_transfer.run.training import train

    run = tmp_path / "run"
    seen = []

    def submitit_requeue(signum, frame):  # what submitit's SignalHandler.checkpoint_and_try_requeue does last
        seen.append((signum, _step(run / "checkpoints" / "last.ckpt"),
                     InterruptedRecord.read(run / run_record.INTERRUPTED_FILE).signal))
        raise SystemExit(-1)

    previous = signal.signal(signal.SIGUSR2, submitit_requeue)
    try:
        with pytest.raises(SystemExit) as stopped:
            train(_config(tmp_path, 3, signal.SIGUSR2))
        assert signal.getsignal(signal.SIGUSR2) is submitit_requeue  # put back for submitit
    finally:
        signal.signal(signal.SIGUSR2, previous)
    assert seen == [(signal.SIGUSR2, 3, "SIGUSR2")] and stopped.value.code == -1
    assert not list(tmp_path.rglob("hpc_ckpt_*.ckpt")) and not (run / "failed.json").exists()

    for key, value in {"SLURM_NTASKS": "1", "SLURM_JOB_NAME": "train", "SLURM_JOB_ID": "7"}.items():
        monkeypatch.setenv(key, value)
    (environment,) = cluster_plugins()
    assert environment.auto_requeue is False
    monkeypatch.delenv("SLURM_NTASKS")
    assert cluster_plugins() == []
