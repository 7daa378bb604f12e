"""A sweep that meets a corrupted data file and a killed job: the other jobs finish, the failure is
recorded and named, and running the sweep again completes only the missing jobs, with the results of a
sweep that was never interrupted."""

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

from conftest import FAST_COMMON, ROOT

SEEDS = (0, 1, 2, 3)
CORRUPT, KILL = 1, 3  # the job whose image gets truncated, the job killed after its first checkpoint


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
    return ["task=rigid", "data=imagenette", *FAST_COMMON, f"data.root={base}/d${{seed}}", "data.val_size=2",
            "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "test.baselines=false",
            "trainer.max_steps=12", "trainer.val_check_interval=3", "+trainer.limit_val_batches=1", "resume=true",
            f"seed={','.join(map(str, SEEDS))}", "hydra/launcher=submitit_local", f"hydra.sweep.dir={sweep_dir}",
            "hydra.sweep.subdir='${run_name:${hydra.overrides.task}}'"]


def _sweep(args: list[str], cache: Path) -> subprocess.Popen:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "GEO_TRANSFER_CACHE": str(cache)}
    return subprocess.Popen([sys.executable, str(ROOT / "train.py"), "-m", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _job(sweep_dir: Path, seed: int) -> Path:
    (job,) = [p for p in sweep_dir.iterdir() if re.search(rf"(^|,)seed={seed}(,|$)", p.name)]
    return job


def _results(sweep_dir: Path) -> dict[int, dict]:
    return {s: json.loads((_job(sweep_dir, s) / "metrics.json").read_text())["test"] for s in SEEDS}


@pytest.mark.slow
def test_sweep_survives_a_corrupted_file_and_a_killed_job(tmp_path):
    base = tmp_path / "data"
    _data_roots(base)
    reference_base = tmp_path / "reference_data"
    _data_roots(reference_base)
    reference = _sweep(_args(reference_base, tmp_path / "reference"), tmp_path / "cache")
    out = reference.communicate(timeout=1200)[0]
    assert reference.returncode == 0, out[-3000:]
    expected = _results(tmp_path / "reference")

    sweep_dir = tmp_path / "faulty"
    victim = base / f"d{CORRUPT}" / "train" / "n01440764" / "img2.JPEG"
    good = victim.read_bytes()
    killed: list[int] = []

    def saboteur() -> None:
        # the sweep is under way (submitit has set up its jobs) before any job can have read its images
        deadline = time.time() + 600
        while not (sweep_dir / ".submitit").exists() and time.time() < deadline:
            time.sleep(0.01)
        victim.write_bytes(good[: len(good) // 3])
        while time.time() < deadline and not killed:
            jobs = [p for p in sweep_dir.iterdir() if re.search(rf"(^|,)seed={KILL}(,|$)", p.name)]
            if jobs and (jobs[0] / "checkpoints" / "last.ckpt").is_file():
                pid = int(re.search(r"pid (\d+)", (jobs[0] / "train.log").read_text())[1])
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.005)

    watcher = threading.Thread(target=saboteur, daemon=True)
    faulty = _sweep(_args(base, sweep_dir), tmp_path / "cache")
    watcher.start()
    out = faulty.communicate(timeout=1200)[0]
    watcher.join(timeout=5)
    assert killed, f"job seed={KILL} finished before it could be killed:\n{out[-3000:]}"
    # the other jobs finished; the corrupted one says which file; the killed one can resume
    for seed in (0, 2):
        assert (_job(sweep_dir, seed) / "metrics.json").is_file(), out[-3000:]
    bad = _job(sweep_dir, CORRUPT)
    assert not (bad / "metrics.json").exists()
    failed = json.loads((bad / "failed.json").read_text())
    assert failed["exception"].startswith("DataError") and str(victim) in failed["exception"]
    dead = _job(sweep_dir, KILL)
    assert not (dead / "metrics.json").exists() and (dead / "checkpoints" / "last.ckpt").is_file()
    stamps = {s: (_job(sweep_dir, s) / "metrics.json").stat().st_mtime_ns for s in (0, 2)}

    victim.write_bytes(good)  # the fix
    again = _sweep(_args(base, sweep_dir), tmp_path / "cache")
    out = again.communicate(timeout=1200)[0]
    assert again.returncode == 0, out[-3000:]
    for seed in (0, 2):  # completed jobs are skipped, not trained again
        assert (_job(sweep_dir, seed) / "metrics.json").stat().st_mtime_ns == stamps[seed]
    assert "resuming from" in (dead / "train.log").read_text()
    assert not (bad / "failed.json").exists()
    assert _results(sweep_dir) == expected  # as if nothing had gone wrong
