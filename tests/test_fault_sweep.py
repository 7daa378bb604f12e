"""A sweep that meets a corrupted data file, a killed job, a job stopped by SIGTERM (preemption) and a job whose
loss goes NaN: the other jobs finish, the failures are recorded and named, the results list every job as what
it is, and running the sweep again completes the missing jobs, with the results of a sweep that was never
interrupted."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Callback

from geo_transfer.results import collect_runs
from geo_transfer.run.record import InterruptedRecord

from conftest import FAST_COMMON, ROOT

SEEDS = (0, 1, 2, 3, 4, 5)
# the job whose image gets truncated, the job killed (SIGKILL) and the one stopped (SIGTERM) after their first
# checkpoint, the job whose weights go NaN after its first step
CORRUPT, KILL, TERM, NAN = 1, 3, 5, 4
SMALL = ["backbone.img_size=64", "data.crop_size=64", "data.image_size=96", "task.max_shift_px=8",
         "task.max_angle_deg=10"]


class PoisonIfFlagged(Callback):
    """Fill the head's weights with NaN after the first optimizer step when the file ``flag`` exists: a job of
    the sweep diverges, on cue, while its config stays that of every other job."""

    def __init__(self, flag: str) -> None:
        self.flag = Path(flag)

    def on_train_batch_end(self, trainer, pl_module, *args) -> None:
        if trainer.global_step == 1 and self.flag.is_file():
            with torch.no_grad():
                for p in pl_module.head.parameters():
                    p.fill_(float("nan"))


def _data_roots(base: Path) -> None:
    """One small imagenette2-layout folder per job, ``base/d<seed>`` (same photos in each)."""
    import cv2
    import skimage.data as sk

    photos = [sk.astronaut(), sk.coffee(), sk.chelsea(), sk.rocket(), sk.camera(), sk.moon(), sk.brick(),
              sk.grass(), sk.gravel(), sk.text()]
    for seed in SEEDS:
        for split, chosen in (("train", photos[:6]), ("val", photos[6:])):
            d = base / f"d{seed}" / split / "n01440764"
            d.mkdir(parents=True)
            for i, p in enumerate(chosen):
                p = p if p.ndim == 3 else p[..., None].repeat(3, axis=-1)
                cv2.imwrite(str(d / f"img{i}.JPEG"), cv2.resize(p[..., ::-1], (320, 320)))


def _args(base: Path, sweep_dir: Path) -> list[str]:
    return ["task=rigid", "data=imagenette", *FAST_COMMON, *SMALL, f"data.root={base}/d${{seed}}", "data.val_size=2",
            "+callbacks.poison._target_=test_fault_sweep.PoisonIfFlagged", f"+callbacks.poison.flag={base}/nan${{seed}}",
            "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "test.baselines=false",
            "trainer.max_steps=12", "trainer.val_check_interval=3", "+trainer.limit_val_batches=1", "resume=true",
            f"seed={','.join(map(str, SEEDS))}", "hydra/launcher=submitit_local", f"hydra.sweep.dir={sweep_dir}",
            "hydra.sweep.subdir='${run_name:${hydra.overrides.task}}'"]


def _sweep(args: list[str], cache: Path) -> subprocess.Popen:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "GEO_TRANSFER_CACHE": str(cache),
           "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, str(ROOT / "train.py"), "-m", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _jobs(sweep_dir: Path, seed: int) -> list[Path]:
    """The job directories of ``seed`` (by the overrides Hydra recorded: a long run name is hashed)."""
    found = []
    for p in sweep_dir.iterdir():
        try:
            overrides = (p / ".hydra" / "overrides.yaml").read_text()
        except OSError:
            continue
        if re.search(rf"^- seed={seed}$", overrides, re.M):
            found.append(p)
    return found


def _job(sweep_dir: Path, seed: int) -> Path:
    (job,) = _jobs(sweep_dir, seed)
    return job


def _results(sweep_dir: Path, seeds=SEEDS) -> dict[int, dict]:
    return {s: json.loads((_job(sweep_dir, s) / "metrics.json").read_text())["test"] for s in seeds}


@pytest.mark.slow
def test_sweep_survives_a_corrupted_file_a_killed_a_stopped_and_a_diverged_job(tmp_path):
    base = tmp_path / "data"
    _data_roots(base)
    reference_base = tmp_path / "reference_data"
    _data_roots(reference_base)
    reference = _sweep(_args(reference_base, tmp_path / "reference"), tmp_path / "cache")
    out = reference.communicate(timeout=1800)[0]
    assert reference.returncode == 0, out[-3000:]
    expected = _results(tmp_path / "reference", [s for s in SEEDS if s != NAN])

    sweep_dir = tmp_path / "faulty"
    victim = base / f"d{CORRUPT}" / "train" / "n01440764" / "img2.JPEG"
    good = victim.read_bytes()
    (base / f"nan{NAN}").write_text("")
    signalled: dict[int, int] = {}

    def saboteur() -> None:
        # the sweep is under way (submitit has set up its jobs) before any job can have read its images
        deadline = time.time() + 900
        while not (sweep_dir / ".submitit").exists() and time.time() < deadline:
            time.sleep(0.01)
        victim.write_bytes(good[: len(good) // 3])
        while time.time() < deadline and len(signalled) < 2:
            for seed, sig in ((KILL, signal.SIGKILL), (TERM, signal.SIGTERM)):
                jobs = _jobs(sweep_dir, seed)
                if seed not in signalled and jobs and (jobs[0] / "checkpoints" / "last.ckpt").is_file():
                    pid = int(re.search(r"pid (\d+)", (jobs[0] / "train.log").read_text())[1])
                    os.kill(pid, sig)
                    signalled[seed] = pid
            time.sleep(0.005)

    watcher = threading.Thread(target=saboteur, daemon=True)
    faulty = _sweep(_args(base, sweep_dir), tmp_path / "cache")
    watcher.start()
    out = faulty.communicate(timeout=1800)[0]
    watcher.join(timeout=5)
    assert set(signalled) == {KILL, TERM}, f"a job finished before it could be signalled:\n{out[-3000:]}"
    # the other jobs finished; the corrupted one says which file; the killed one can resume
    for seed in (0, 2):
        assert (_job(sweep_dir, seed) / "metrics.json").is_file(), out[-3000:]
    bad = _job(sweep_dir, CORRUPT)
    assert not (bad / "metrics.json").exists()
    failed = json.loads((bad / "failed.json").read_text())
    assert failed["exception"].startswith("DataError") and str(victim) in failed["exception"]
    dead = _job(sweep_dir, KILL)
    assert not (dead / "metrics.json").exists() and (dead / "checkpoints" / "last.ckpt").is_file()
    stopped = _job(sweep_dir, TERM)
    record = InterruptedRecord.read(stopped / "interrupted.json")
    assert record.signal == "SIGTERM" and record.pid == signalled[TERM]
    assert not (stopped / "metrics.json").exists() and not (stopped / "failed.json").exists()
    assert torch.load(stopped / "checkpoints" / "last.ckpt", weights_only=True)["global_step"] == record.step
    diverged = _job(sweep_dir, NAN)
    assert not (diverged / "metrics.json").exists()
    assert re.match(r"NonFiniteError: the training loss is nan at step 2: the run diverged",
                    json.loads((diverged / "failed.json").read_text())["exception"])
    runs = collect_runs(sweep_dir)
    assert sorted(runs.df["seed"]) == [0, 2]
    assert sorted(r.run_dir for r in runs.failed) == sorted(_job(sweep_dir, s).resolve() for s in (CORRUPT, NAN))
    assert [r.run_dir for r in runs.interrupted] == [stopped.resolve()] and runs.interrupted[0].step == record.step
    assert [r.run_dir for r in runs.incomplete] == [dead.resolve()]
    assert "2 completed, 2 failed, 1 incomplete, 0 malformed, 1 interrupted, 0 non-finite" in runs.report()
    stamps = {s: (_job(sweep_dir, s) / "metrics.json").stat().st_mtime_ns for s in (0, 2)}

    victim.write_bytes(good)  # the fix
    again = _sweep(_args(base, sweep_dir), tmp_path / "cache")
    out = again.communicate(timeout=1800)[0]
    # the diverged job's error is its record; the sweep goes on, then exits 2 counting it
    assert again.returncode == 2 and "error: 1 of 6 jobs of the sweep" in out, out[-3000:]
    for seed in (0, 2):  # completed jobs are skipped, not trained again
        assert (_job(sweep_dir, seed) / "metrics.json").stat().st_mtime_ns == stamps[seed]
    assert "resuming from" in (dead / "train.log").read_text()
    assert f"resuming from {stopped / 'checkpoints' / 'last.ckpt'}" in (stopped / "train.log").read_text()
    assert not (bad / "failed.json").exists() and not (stopped / "interrupted.json").exists()
    assert _results(sweep_dir, [s for s in SEEDS if s != NAN]) == expected  # as if nothing had gone wrong
    runs = collect_runs(sweep_dir)  # the diverged job fails again, and is listed as failed, never dropped
    assert sorted(runs.df["seed"]) == [s for s in SEEDS if s != NAN] and [r.run_dir for r in runs.failed] == [
        diverged.resolve()]
    assert "5 completed, 1 failed, 0 incomplete, 0 malformed, 0 interrupted, 0 non-finite" in runs.report()
