"""``last.ckpt`` is written at every validation, whatever the best-checkpoint policy, so a resumed run
continues from its last validation (conf/callbacks/default.yaml: a second ModelCheckpoint without monitor)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch
from omegaconf import open_dict

from conftest import FAST_RIGID, StopAtStep, compose

# 4 pairs at batch 2: 2 steps per epoch, 40 steps, a validation every 4 steps (mid-epoch and at epoch ends).
# The best checkpoint is chosen by `step` (mode min): the first validation stays the best, so the best
# policy saves once, at step 4, and never again; last.ckpt must follow every validation regardless.
RUN = [*FAST_RIGID, "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "data.n=4", "data.batch_size=2",
       "trainer.max_steps=40", "trainer.val_check_interval=4", "+trainer.limit_val_batches=1",
       "test.baselines=false", "callbacks.checkpoint.monitor=step", "callbacks.checkpoint.mode=min"]


def _step(path: Path) -> int:
    return torch.load(path, map_location="cpu", weights_only=True)["global_step"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict]:
    from geo_transfer.run.training import train

    tmp = tmp_path_factory.mktemp("reference")
    return tmp / "run", train(compose(RUN, tmp))


def test_last_checkpoint_holds_the_last_validation_whatever_the_best(reference):
    run, metrics = reference
    ckpts = run / "checkpoints"
    assert sorted(p.name for p in ckpts.glob("*.ckpt")) == ["best.ckpt", "last.ckpt"]
    assert _step(ckpts / "best.ckpt") == 4  # the best policy saved once, at the first validation
    assert _step(ckpts / "last.ckpt") == 40
    assert metrics["checkpoint"] == str(ckpts / "best.ckpt")


def test_resume_continues_from_the_last_validation(reference, tmp_path, caplog, monkeypatch):
    from geo_transfer.run.training import train

    def config():
        cfg = compose(RUN, tmp_path)
        with open_dict(cfg):
            cfg.callbacks.stop = {"_target_": "conftest.StopAtStep", "step": 10}
        return cfg

    with pytest.raises(RuntimeError, match="interrupted after step 10"):
        train(config())
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    assert _step(last) == 8  # the validation before the stop, not the best (step 4)
    monkeypatch.setattr(StopAtStep, "armed", False)
    with caplog.at_level(logging.INFO, logger="geo_transfer"):
        resumed = train(config())
    assert f"resuming from {last}" in caplog.text
    assert _step(last) == 40
    assert resumed["test"] == reference[1]["test"]  # exactly, on CPU
