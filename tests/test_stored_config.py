"""The config stored in checkpoints and run records, read by today's code: a checkpoint whose stored config names a
dotted path that has moved since, or the optimizer block of before the optimizer came from ``_target_``, still
evaluates with the same numbers, and a run record in the old layout is still skipped as complete."""

from __future__ import annotations

import copy

import pytest
import torch
from omegaconf import OmegaConf

from geo_transfer.run import stored_config
from geo_transfer.run.record import RunRecord
from geo_transfer.run.resume import prepare_run
from geo_transfer.run.stored_config import CONFIG_KEY, REQUESTED_KEY, upgrade
from geo_transfer.run.training import evaluate, train

from conftest import FAST_RIGID, compose

SHORT = ["trainer.max_steps=2", "trainer.val_check_interval=2", "+trainer.limit_val_batches=1", "test.baselines=false",
         "panel_pairs=0", "logger=none"]
#: The ``optim`` block every config held before the optimizer came from ``_target_`` (conf/train.yaml @ 09cbc3f).
OLD_OPTIM = {"lr": 1.0e-4, "backbone_lr": None, "weight_decay": 0.0, "scheduler": None, "fused": None}


def _resolved(overrides, tmp_path):
    return OmegaConf.to_container(compose(overrides, tmp_path), resolve=True)


def test_the_old_optimizer_block_reads_as_todays_config(tmp_path):
    today = _resolved([], tmp_path)
    old = copy.deepcopy(today)
    old["optim"] = dict(OLD_OPTIM)
    assert upgrade(old) == today
    cosine = _resolved(["scheduler=cosine", "optim.lr=0.002"], tmp_path)
    old["optim"].update(scheduler="cosine", lr=0.002)
    assert upgrade(old) == cosine
    assert upgrade(today) == today  # today's layout comes back equal
    old["optim"]["scheduler"] = "linear"
    with pytest.raises(ValueError, match="optim.scheduler='linear'"):
        upgrade(old)


def test_a_record_in_the_old_layout_is_still_skipped_as_complete(tmp_path):
    requested = _resolved([*FAST_RIGID], tmp_path)
    old = copy.deepcopy(requested)
    old["optim"] = dict(OLD_OPTIM)
    out = tmp_path / "run"
    RunRecord(test={"shift_l2_px": 3.0}, config=old).write(out)
    plan = prepare_run(out, out / "checkpoints", config=requested)
    assert plan.metrics is not None and plan.metrics["test"] == {"shift_l2_px": 3.0}
    changed = {**requested, "optim": {**requested["optim"], "lr": 0.002}}  # a real difference is still refused
    with pytest.raises(ValueError, match=r"optim\.lr: 0\.0001 -> 0\.002"):
        prepare_run(out, out / "checkpoints", config=changed)


def test_a_checkpoint_naming_moved_targets_and_the_old_optimizer_evaluates(tmp_path, monkeypatch):
    trained = train(compose([*FAST_RIGID, *SHORT], tmp_path / "train"))
    best = tmp_path / "train" / "run" / "checkpoints" / "best.ckpt"

    def evaluated(path, where):
        cfg = compose(["logger=none", "trainer=cpu", f"ckpt_path={path}"], tmp_path / where, config_name="eval")
        return evaluate(cfg, overrides=[f"ckpt_path={path}"])["test"]

    # As a checkpoint of an earlier layout: the data module under a path it has left, the old optimizer block.
    old_path = "geo_transfer.data.old_home.SampleRigid"
    ckpt = torch.load(best, map_location="cpu", weights_only=True)
    new_target = ckpt[CONFIG_KEY]["data"]["_target_"]
    for key in (CONFIG_KEY, REQUESTED_KEY):
        ckpt[key]["data"]["_target_"] = old_path
        ckpt[key]["optim"] = dict(OLD_OPTIM)
    old = tmp_path / "old.ckpt"
    torch.save(ckpt, old)

    with pytest.raises(Exception, match="old_home"):  # without its entry the old path cannot be imported
        evaluated(old, "unmapped")
    monkeypatch.setitem(stored_config.MOVED_TARGETS, old_path, new_target)
    assert stored_config.load_checkpoint(old)[CONFIG_KEY]["data"]["_target_"] == new_target
    assert evaluated(old, "old") == evaluated(best, "new") == pytest.approx(trained["test"], rel=1e-5)


def test_every_moved_target_names_a_class_that_exists_under_its_new_path():
    """The table is the promise that a checkpoint of the earlier layout evaluates: each new path must locate, and no
    old path may still exist (else it would not have needed mapping)."""
    from hydra.utils import get_object

    for old, new in stored_config.MOVED_TARGETS.items():
        if "${" in new:  # the requested config's unresolved sample target: its resolved forms are listed too
            assert all(new.replace("${oc.select:task.name,rigid}", t) in stored_config.MOVED_TARGETS.values()
                       for t in ("rigid", "fmatrix")), new
            continue
        assert get_object(new) is not None, new
        with pytest.raises(ImportError):
            get_object(old)
