"""Data-parallel training on two CPU processes (gloo): metrics reduced over ranks, files written once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra.utils import instantiate

from conftest import FAST_RIGID, ROOT, compose

# stride 256 gives one row of tiles: the test photos make 2 (coffee) + 1 (coins) tiles, x 3 pairs = 9,
# an odd test set that a padding DistributedSampler would not split evenly.
DATA = ["data.tile_stride=256", "data.val_photos=[clock,chelsea]", "data.test_photos=[coffee,coins]",
        "data.test_pairs_per_image=3", "data.n=8"]
SMALL = ["encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0",
         "trainer.max_steps=4", "trainer.val_check_interval=2"]


def _run(script: str, args: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    done = subprocess.run([sys.executable, str(ROOT / script), *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def ddp_and_single(overrides: list[str], tmp_path: Path) -> tuple[Path, dict, dict]:
    """Train ``overrides`` on two CPU ranks, then test its best checkpoint in one process over the whole test
    set; ``(DDP run dir, its metrics.json, the single-process metrics.json)``."""
    run, single = tmp_path / "ddp", tmp_path / "single"
    _run("train.py", [*overrides, "trainer=ddp_cpu", f"hydra.run.dir={run}"])
    _run("evaluate.py", ["trainer=cpu", "logger=none", f"ckpt_path={run / 'checkpoints' / 'best.ckpt'}",
                         f"paths.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={single}"])
    return run, json.loads((run / "metrics.json").read_text()), json.loads((single / "metrics.json").read_text())


@pytest.mark.slow
def test_two_rank_test_metrics_equal_one_process_and_rank_zero_writes(tmp_path):
    overrides = [*FAST_RIGID, *DATA, *SMALL, f"paths.cache_dir={tmp_path / 'cache'}"]
    dm = instantiate(compose(overrides, tmp_path).data)
    dm.setup("test")
    assert len(dm.test_set) == 9  # odd: 5 + 4 items on the two ranks, none repeated

    run, ddp, one = ddp_and_single(overrides, tmp_path)
    assert ddp["n_train"] == one["n_train"] == 8
    assert set(ddp["test"]) == set(one["test"]) >= {"shift_l2_px", "angle_mae_deg", "loss"}
    # The task metrics are torchmetrics with summed states. test/loss is not compared: it is a plain
    # self.log(sync_dist=True) mean, which Lightning divides by the integer mean of the ranks' item
    # counts, (5 + 4) // 2 here.
    for k in ("shift_l2_px", "angle_mae_deg"):
        assert ddp["test"][k] == pytest.approx(one["test"][k], rel=1e-6), k
    for name, block in one["baselines"].items():
        assert ddp["baselines"][name] == pytest.approx(block, rel=1e-6), name

    # Both ranks ran the job (rank 1 logs into train_ddp_process_1.log); only rank 0 wrote metrics.json.
    rank0, rank1 = (run / "train.log").read_text(), (run / "train_ddp_process_1.log").read_text()
    assert "parameters:" in rank0 and "parameters:" in rank1
    assert f"wrote {run / 'metrics.json'}" in rank0 and "wrote" not in rank1
    assert not (run / "failed.json").exists() and not list(run.glob(".metrics.json.*"))
