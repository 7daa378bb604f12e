"""Shared test fixtures: the real data slices, the config directory, and marker handling."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from lightning.pytorch import Callback as _LightningCallback

import geo_transfer.models.backbones  # noqa: F401  (registers ${backbone_spec:...}, as train.py does)
import geo_transfer.run.naming  # noqa: F401  (registers ${run_name:...}, ${sweep_dir_name:...}, ${if_gpu:...})

ROOT = Path(__file__).resolve().parents[1]
CONF_DIR = ROOT / "conf"
# The real data slices live beside the project in CI and on developer machines, never inside it.
SHARED_DATA = Path(os.environ.get("GEO_TRANSFER_SHARED_DATA", ROOT.parent / "shared" / "data"))
# The reference paper's LaTeX source, beside the data slices (tests/test_paper_tex.py reads its tables).
SHARED_PAPER = Path(os.environ.get("GEO_TRANSFER_SHARED_PAPER", SHARED_DATA.parent / "paper" / "paper.tex"))

os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Root of the real data slices; tests using it carry the ``realdata`` marker."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real data slices not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="module")
def weights_dir(request, tmp_path_factory) -> Path:
    """A folder holding the packaged weights of the test module's backbone ``NAME``, converted once per module."""
    from geo_transfer.models.backbones.packaged import convert_packaged_weights

    d = tmp_path_factory.mktemp("weights")
    convert_packaged_weights(request.module.NAME, d)
    return d


@pytest.fixture(scope="session")
def shared_paper() -> Path:
    """The paper's LaTeX source; tests using it carry the ``paper`` marker."""
    if not SHARED_PAPER.is_file():
        pytest.skip(f"the paper's LaTeX source not found at {SHARED_PAPER}")
    return SHARED_PAPER


def slurm_unavailable() -> str | None:
    """Why the ``slurm`` tests cannot run (``None`` when a cluster answers): ``sbatch`` missing, or
    ``sinfo``/``sacct`` not answering (no controller, no accounting: submitit needs both).
    ``scripts/slurm_local.sh start`` stands up a single-node cluster (``.ci/run`` does)."""
    import shutil
    import subprocess

    if shutil.which("sbatch") is None:
        return "no SLURM here (sbatch not found; scripts/slurm_local.sh start stands up a local cluster)"
    for cmd in (["sinfo", "-h", "-o", "%T"], ["sacct", "-n", "-X", "-S", "now"]):
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=15)
        except (OSError, subprocess.TimeoutExpired) as e:
            return f"`{' '.join(cmd)}` does not answer: {e}"
        if done.returncode != 0:
            return f"`{' '.join(cmd)}` failed: {(done.stderr or done.stdout).strip()[:200]}"
    return None


def pytest_collection_modifyitems(config, items):
    slurm_items = [item for item in items if item.get_closest_marker("slurm")]
    reason = slurm_unavailable() if slurm_items else None
    if reason:
        for item in slurm_items:
            item.add_marker(pytest.mark.skip(reason=reason))
    absent = [(marker, pytest.mark.skip(reason=f"{what} not found at {path}"))
              for marker, what, path, present in (
                  ("realdata", "real data slices", SHARED_DATA, SHARED_DATA.is_dir()),
                  ("paper", "the paper's LaTeX source", SHARED_PAPER, SHARED_PAPER.is_file())) if not present]
    for item in items:
        for marker, skip in absent:
            if item.get_closest_marker(marker):
                item.add_marker(skip)


os.environ.setdefault("GEO_TRANSFER_ROOT", str(ROOT))

# Small, fast settings for end-to-end runs on the embedded sample data.
FAST_COMMON = [
    "protocol=ours",  # one centre-crop test pass: these runs test the machinery, not the protocol
    "backbone=tiny_resnet",
    "trainer=cpu",
    "logger=none",
    "data.batch_size=4",
    "data.num_workers=0",
    "trainer.enable_progress_bar=false",
    "panel_pairs=2",
]
FAST_RIGID = ["task=rigid", "data=sample", *FAST_COMMON, "data.tile_stride=128", "data.test_pairs_per_image=1"]


def compose(overrides: list[str], tmp_path: Path, config_name: str = "train"):
    """Compose a config as ``train.py`` would, with every output under ``tmp_path``."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from omegaconf import open_dict

    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = hydra_compose(config_name=config_name, overrides=overrides)
    with open_dict(cfg):
        cfg.paths.output_dir = str(tmp_path / "run")
        cfg.paths.cache_dir = str(tmp_path / "cache")
        cfg.paths.weights_dir = str(tmp_path / "weights")
        cfg.paths.log_dir = str(tmp_path / "logs")
    return cfg


class StopAtStep(_LightningCallback):
    """Raise after optimizer step ``step`` (after the checkpoint of an earlier validation) while ``armed``
    (the resumed run carries the same callback, so that its config is the interrupted run's)."""

    armed = True

    def __init__(self, step: int) -> None:
        self.step = step

    def on_train_batch_end(self, trainer, *args) -> None:
        if StopAtStep.armed and trainer.global_step == self.step:
            raise RuntimeError(f"interrupted after step {self.step}")


@pytest.fixture(scope="module")
def planar_dm(tmp_path_factory):
    """F data on planar scenes over the embedded photos (exact F, cameras and correspondences known)."""
    from geo_transfer.data.sample.planar_datamodule import PlanarDataModule

    dm = PlanarDataModule(train_photos=["astronaut", "rocket"], val_photos=["camera"],
                          test_photos=["coffee", "chelsea"], n_splits=1, batch_size=4, num_workers=0,
                          scene={"train_scenes": 12, "val_scenes": 4, "test_scenes": 8},
                          cache_dir=str(tmp_path_factory.mktemp("cache")))
    dm.setup()
    return dm


def _exit_code_and_stderr(run, capsys):
    """Call ``run()`` as a command line runs: ``(exit code, stderr)``, 0 when it returns without SystemExit."""
    capsys.readouterr()
    code = 0
    try:
        run()
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


def run_main(script, args, run_dir, monkeypatch, capsys, cache=None):
    """Run ``script`` (train.py or evaluate.py) as the command line would, in this process (a fresh interpreter
    costs ~10 s of imports on these machines); ``(exit code, stderr)``. Outputs go to ``run_dir``, the cache to
    ``cache`` (default: beside ``run_dir``)."""
    import runpy
    import sys

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("GEO_TRANSFER_CACHE", str(cache or run_dir.parent / "cache"))
    monkeypatch.setattr(sys, "argv", [str(ROOT / script), *args, f"hydra.run.dir={run_dir}"])
    return _exit_code_and_stderr(lambda: runpy.run_path(str(ROOT / script), run_name="__main__"), capsys)


def run_module_main(module, args, monkeypatch, capsys):
    """``python -m module args`` in this process; ``(exit code, stderr)``."""
    import runpy
    import sys

    monkeypatch.setattr(sys, "argv", [module, *args])
    return _exit_code_and_stderr(lambda: runpy.run_module(module, run_name="__main__", alter_sys=True), capsys)
