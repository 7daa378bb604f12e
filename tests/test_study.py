"""The whole study in miniature: ``train.py -m experiment=mini_study`` through submitit, a job killed
midway and the sweep run again, then the results package and the results notebook on that sweep."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml
from hydra.utils import instantiate

from conftest import ROOT, compose

SWEEP = ["experiment=mini_study", "hydra/launcher=submitit_local"]
# Submitit starts every job of a sweep at once (about 0.7 GB each), so the sweep runs one task at a
# time on a small machine: two commands of 8 jobs, into the same sweep directory.
HALVES = (["task=rigid"], ["task=fmatrix"])
N_JOBS = 2 * 2 * 2 * 2  # task x backbone x data.n x data.split
PRIMARY = {"rigid": "shift_l2_px", "fmatrix": "sed"}


def _env(tmp: Path) -> dict[str, str]:
    # One thread per job: eight single-threaded jobs share two cores better than eight two-threaded ones.
    return {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "GEO_TRANSFER_LOGS": str(tmp / "logs"),
            "GEO_TRANSFER_CACHE": str(tmp / "cache")}


def _command(*overrides: str) -> list[str]:
    return [sys.executable, str(ROOT / "train.py"), "-m", *SWEEP, *overrides]


def _jobs(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")) if root.is_dir() else []


def _wait(condition, timeout: float, what: str, poll: float = 0.5):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = condition()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _kill_a_running_job(root: Path) -> Path:
    """SIGKILL the first job seen with a checkpoint but no metrics yet; return its directory."""

    def running_with_checkpoint():
        for job in _jobs(root):
            log = job / "train.log"
            if (job / "checkpoints" / "last.ckpt").is_file() and not (job / "metrics.json").exists() and log.is_file():
                found = re.search(r": pid (\d+) on ", log.read_text())
                if found:
                    return job, int(found.group(1))
        return None

    job, pid = _wait(running_with_checkpoint, 600, "a job to write its first checkpoint", poll=0.2)
    os.kill(pid, signal.SIGKILL)
    return job


def _warm_cache(tmp: Path) -> None:
    """Decode and render the sample data of every job once (into ``tmp/cache``, as :func:`_env` says),
    so the concurrent jobs find it cached instead of all making it at once."""
    for task in ("rigid", "fmatrix"):
        for n in (8, 16):
            for split in (0, 1):
                cfg = compose(["experiment=mini_study", f"task={task}", f"data.n={n}", f"data.split={split}"], tmp)
                instantiate(cfg.data).setup("fit")


@pytest.mark.slow
def test_mini_study_end_to_end(tmp_path, monkeypatch):
    env, root = _env(tmp_path), tmp_path / "logs" / "multiruns" / "mini_study"
    _warm_cache(tmp_path)

    # 1. The sweep, with one rigid job killed while it trains. Submitit runs every job as its own
    #    process: the launching command fails on the killed job's result, the others run to the end.
    first = subprocess.Popen(_command(*HALVES[0]), cwd=ROOT, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    victim = _kill_a_running_job(root)
    output, _ = first.communicate(timeout=900)
    assert first.returncode != 0, output[-3000:]
    others = lambda: [j for j in _jobs(root) if j != victim]  # noqa: E731
    _wait(lambda: len(others()) == N_JOBS // 2 - 1 and all((j / "metrics.json").is_file() for j in others()),
          900, "the other rigid jobs to complete")
    assert not (victim / "metrics.json").exists() and (victim / "checkpoints" / "last.ckpt").is_file()
    fmatrix = subprocess.run(_command(*HALVES[1]), cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert fmatrix.returncode == 0, fmatrix.stdout[-2000:] + fmatrix.stderr[-3000:]
    assert len(others()) == N_JOBS - 1 and all((j / "metrics.json").is_file() for j in others())
    stamps = {j: (j / "metrics.json").stat().st_mtime_ns for j in others()}

    # 2. The same sweep again: completed jobs are not even started (the launcher leaves them out), the
    #    killed one resumes from its last.ckpt.
    launched = ""
    for half in HALVES:
        again = subprocess.run(_command(*half), cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
        assert again.returncode == 0, again.stdout[-2000:] + again.stderr[-3000:]
        launched += again.stdout + again.stderr
    assert {j: (j / "metrics.json").stat().st_mtime_ns for j in others()} == stamps
    assert all(f"completed ({j} holds metrics.json): not submitted" in launched for j in others()), launched[-3000:]
    assert f"completed ({victim} holds metrics.json)" not in launched
    assert f"resuming from {victim / 'checkpoints' / 'last.ckpt'}" in (victim / "train.log").read_text()
    resumed = json.loads((victim / "metrics.json").read_text())

    # The resumed job ends exactly where the same job run without interruption ends.
    overrides = yaml.safe_load((victim / ".hydra" / "overrides.yaml").read_text())
    reference_dir = tmp_path / "uninterrupted"
    done = subprocess.run([sys.executable, str(ROOT / "train.py"), *overrides, f"hydra.run.dir={reference_dir}"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert resumed["test"] == json.loads((reference_dir / "metrics.json").read_text())["test"]

    # 3. Tables, CSV and figures.
    out = tmp_path / "results"
    report = subprocess.run([sys.executable, "-m", "geo_transfer.results", str(root), "--out", str(out)],
                            cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert report.returncode == 0, report.stderr[-3000:]
    assert f"{N_JOBS} completed, 0 failed, 0 incomplete, 0 malformed" in report.stdout
    df = pd.read_csv(out / "runs.csv")
    assert len(df) == N_JOBS
    assert sorted(df["task"].unique()) == ["fmatrix", "rigid"] and sorted(df["backbone"].unique()) == ["tiny_resnet", "tiny_vit"]
    # The sizes nest in the grid: every (task, backbone, split) was trained at both sizes.
    sizes = df.groupby(["task", "backbone", "split"])["n_train"].apply(lambda s: sorted(s.tolist()))
    assert len(sizes) == 8 and all(v == [8, 16] for v in sizes)
    for task, metric in PRIMARY.items():  # the task's metric, the model's and every baseline's, is finite
        rows = df[df["task"] == task]
        columns = [c for c in df.columns if c.endswith(f"_{metric}")]
        assert f"test_{metric}" in columns and len(columns) >= 2, columns
        for column in columns:
            assert all(math.isfinite(v) for v in rows[column]), column
    summary = (out / "summary.md").read_text()
    assert "fmatrix" in summary and "rigid" in summary and "tiny_vit" in summary and "nan" not in summary.lower()
    figures = sorted(out.glob("*.png"))
    assert figures and all(p.stat().st_size > 1000 for p in figures)
    assert any("rigid" in p.name for p in figures) and any("fmatrix" in p.name for p in figures)

    # 4. The results notebook on the same sweep.
    import nbformat
    from nbclient import NotebookClient

    path = ROOT / "notebooks" / "results.ipynb"
    notebook = nbformat.read(path, as_version=4)
    monkeypatch.setenv("GEO_TRANSFER_SWEEP", str(root))
    monkeypatch.setenv("GEO_TRANSFER_RESULTS_OUT", str(tmp_path / "nb_out"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    NotebookClient(notebook, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    text = "\n".join(str(o.get("text", "")) + str(o.get("data", {}).get("text/plain", ""))
                     for cell in notebook.cells for o in cell.get("outputs", []))
    assert f"{N_JOBS} completed" in text
    assert (tmp_path / "nb_out" / "runs.csv").is_file() and list((tmp_path / "nb_out").glob("*.png"))
