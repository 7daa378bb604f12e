"""Launcher configs and sweep directories: what ``hydra/launcher=slurm`` asks the cluster for, per trainer,
and plain ``-m`` sweeps that find their job directories again (completed jobs skipped)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from omegaconf import OmegaConf

from geo_transfer.run.naming import run_name, sweep_dir_name, uses_gpu

from conftest import CONF_DIR, FAST_RIGID, ROOT


def _launcher(overrides: list[str]) -> dict:
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = hydra_compose(config_name="train", overrides=["hydra/launcher=slurm", *overrides], return_hydra_config=True)
    return OmegaConf.to_container(cfg.hydra.launcher, resolve=True)


@pytest.mark.parametrize("overrides, gpus, tasks, cpus, mem", [
    (["trainer=cpu"], 0, 1, 2, 4),                           # a CPU partition: no GPU, a modest request
    (["trainer=ddp_cpu"], 0, 2, 2, 4),                       # two CPU ranks, no GPU
    ([], 1, 1, 8, 64),                                       # trainer.accelerator=auto: the GPU it finds
    (["trainer=ddp", "trainer.devices=4"], 4, 4, 8, 64),     # one rank per GPU
    (["trainer=cpu", "hydra.launcher.cpus_per_task=16", "hydra.launcher.mem_gb=32"], 0, 1, 16, 32),
], ids=["cpu", "ddp_cpu", "auto", "ddp4", "cpu-overridden"])
def test_slurm_resources_follow_the_trainer(overrides, gpus, tasks, cpus, mem):
    launcher = _launcher(overrides)
    assert launcher["_target_"].endswith("SkipCompletedSlurmLauncher")
    got = tuple(launcher[k] for k in ("gpus_per_node", "tasks_per_node", "cpus_per_task", "mem_gb"))
    assert got == (gpus, tasks, cpus, mem)


def test_uses_gpu():
    assert [uses_gpu(a) for a in ("auto", "gpu", "cuda", "cpu", "mps")] == [True, True, True, False, False]


def test_sweep_dir_name_is_the_given_name_or_the_command_line():
    assert sweep_dir_name("kitti_try", ["data.n=8"]) == "kitti_try"
    assert sweep_dir_name(None, ["data.n=8,16", "backbone=a,b"]) == run_name(["backbone=a,b", "data.n=8,16"])
    with pytest.raises(ValueError, match="sweep_name='a/b'"):
        sweep_dir_name("a/b", [])


def test_plain_sweep_finds_its_job_directories_again(tmp_path):
    args = [*FAST_RIGID, "data.n=4,8", "trainer.fast_dev_run=true", "test.baselines=false"]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "GEO_TRANSFER_LOGS": str(tmp_path / "logs"),
           "GEO_TRANSFER_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}

    def sweep() -> None:
        done = subprocess.run([sys.executable, str(ROOT / "train.py"), "-m", *args], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]

    sweep()
    root = tmp_path / "logs" / "rigid" / "multiruns" / run_name(args)
    jobs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    assert len(jobs) == 2 and "data.n=4," in jobs[0].name and "data.n=8," in jobs[1].name
    assert all((j / "metrics.json").is_file() for j in jobs)
    stamps = [(j / "metrics.json").stat().st_mtime_ns for j in jobs]
    sweep()  # the same command: the same directories, both jobs skipped
    assert [(j / "metrics.json").stat().st_mtime_ns for j in jobs] == stamps
    assert all("skipped" in (j / "train.log").read_text() for j in jobs)
