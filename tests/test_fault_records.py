"""The fault sweep's silently wrong classes that need no sweep: the model tested is the one at the end of
training, a run shorter than one validation interval has a checkpoint (to test, resume and evaluate), an
evaluation never writes into a training run's directory, and a record without a config never stands for a
training run. docs/reliability.md lists what each guarantees."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Callback

from conftest import FAST_RIGID, compose

TINY = [*FAST_RIGID, "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "data.n=4",
        "data.batch_size=2", "+trainer.limit_val_batches=1", "test.baselines=false"]


def _step(path: Path) -> int:
    return torch.load(path, map_location="cpu", weights_only=True)["global_step"]


def _train(tmp_path: Path, *overrides: str, **callbacks) -> dict:
    from omegaconf import open_dict

    from geo_transfer.run.training import train

    cfg = compose([*TINY, *overrides], tmp_path)
    with open_dict(cfg):
        for name, target in callbacks.items():
            cfg.callbacks[name] = target
    return train(cfg)


def test_test_ckpt_last_tests_the_weights_at_the_end_of_training(tmp_path):
    # 3 steps, a validation after step 2: last.ckpt used to stay at step 2, and the test was a 2-step run's
    ended = _train(tmp_path / "a", "trainer.max_steps=3", "trainer.val_check_interval=2", "test.ckpt=last")
    last = tmp_path / "a" / "run" / "checkpoints" / "last.ckpt"
    assert ended["checkpoint"] == str(last) and _step(last) == 3
    # the same 3 steps with the validation at step 3: last.ckpt of that validation holds the final weights
    validated = _train(tmp_path / "b", "trainer.max_steps=3", "trainer.val_check_interval=3", "test.ckpt=last")
    assert ended["test"] == validated["test"]  # exactly, on CPU (step 2's weights test otherwise)


class SignalAtTest(Callback):
    """SIGTERM to this process when the test starts, once (``armed``)."""

    armed = True

    def on_test_start(self, trainer, pl_module) -> None:
        if SignalAtTest.armed:
            SignalAtTest.armed = False
            os.kill(os.getpid(), signal.SIGTERM)


SHORT = ["trainer.max_steps=1", "trainer.val_check_interval=2"]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> tuple[Path, dict]:
    """A run of one step, shorter than its validation interval: ``(run directory, metrics)``."""
    tmp = tmp_path_factory.mktemp("short")
    return tmp / "run", _train(tmp, *SHORT)


def _files(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def test_a_run_shorter_than_one_validation_interval_has_its_checkpoint(short_run, tmp_path, monkeypatch):
    from geo_transfer.run.cli import summary
    from geo_transfer.run.preemption import RunInterrupted
    from geo_transfer.run.training import evaluate

    short = SHORT
    run, metrics = short_run
    last = run / "checkpoints" / "last.ckpt"
    assert metrics["checkpoint"] == str(last) and _step(last) == 1  # nothing validated: the weights at the end
    assert "(metrics.json, checkpoints/)" in summary(metrics)

    # stopped during its test: the record names that checkpoint, and the rerun resumes from it to the same result
    monkeypatch.setattr(SignalAtTest, "armed", True)
    target = {"_target_": "test_fault_records.SignalAtTest"}
    with pytest.raises(RunInterrupted):
        _train(tmp_path / "b", *short, stop_at_test=target)
    record = json.loads((tmp_path / "b" / "run" / "interrupted.json").read_text())
    assert record["checkpoint"] == str(tmp_path / "b" / "run" / "checkpoints" / "last.ckpt") and record["step"] == 1
    assert _train(tmp_path / "b", *short, stop_at_test=target)["test"] == metrics["test"]

    # evaluate.py on it, into a directory of its own: the same test, and a summary without checkpoints/
    cfg = compose([*TINY, f"ckpt_path={last}"], tmp_path / "eval", config_name="eval")
    evaluated = evaluate(cfg, overrides=[])
    assert evaluated["test"] == metrics["test"]
    assert not (tmp_path / "eval" / "run" / "checkpoints").exists()
    assert "(metrics.json)" in summary(evaluated) and "checkpoints/" not in summary(evaluated)


def test_evaluate_never_writes_into_a_training_run(short_run, tmp_path, monkeypatch, capsys):
    from geo_transfer.errors import ConfigError
    from geo_transfer.run.training import evaluate

    from conftest import run_main

    run, _ = short_run
    before = _files(run)
    ckpt = run / "checkpoints" / "last.ckpt"
    cfg = compose([*TINY, f"ckpt_path={ckpt}"], tmp_path, config_name="eval")
    cfg.paths.output_dir = str(run)
    with pytest.raises(ConfigError, match=r"is a training run's directory \(checkpoints/, metrics.json of a training"):
        evaluate(cfg, overrides=[])
    # the command line: refused before Hydra writes .hydra/ and evaluate.log there
    code, err = run_main("evaluate.py", [*TINY, f"ckpt_path={ckpt}"], run, monkeypatch, capsys)
    assert code == 2 and err.startswith(f"error: {run} is a training run's directory"), err
    assert _files(run) == before


def test_a_record_without_a_config_never_stands_for_a_training_run(tmp_path, monkeypatch, capsys):
    from geo_transfer.errors import ConfigError
    from geo_transfer.run.record import RunRecord
    from geo_transfer.run.resume import prepare_run

    from conftest import run_main

    run = tmp_path / "eval"
    RunRecord(test={"shift_l2_px": 1.0}, task="rigid", data="sample", backbone="tiny_resnet", n_train=4).write(run)
    with pytest.raises(ConfigError, match="holds a metrics.json without a config"):
        prepare_run(run, run / "checkpoints", config={"seed": 0})
    code, err = run_main("train.py", [*TINY, *SHORT], run, monkeypatch, capsys)
    assert code == 2 and err.startswith(f"error: {run} already holds a metrics.json without a config"), err
    assert json.loads((run / "metrics.json").read_text())["config"] is None  # kept, not replaced


def test_an_image_cache_whose_content_changed_is_rebuilt(tmp_path, monkeypatch, caplog):
    import numpy as np

    from geo_transfer.data.pairs import images

    rng = np.random.default_rng(0)
    pictures = [rng.integers(0, 256, (40, 50, 3), dtype=np.uint8) for _ in range(3)]
    loaders, names = [lambda p=p: p for p in pictures], ["a", "b", "c"]
    fresh = np.array(images.build_image_array(loaders, names, 32, None, "t"))
    images.build_image_array(loaders, names, 32, tmp_path, "t")
    (cache,) = tmp_path.glob("t-*.npy")
    for damage in ("zeros", "no digest"):  # the same shape and dtype, other pixels; a cache without its digest
        if damage == "zeros":
            np.save(cache, np.zeros_like(fresh))
        else:
            images.digest_path(cache).unlink()
        monkeypatch.setattr(images, "_checked", {}, raising=False)  # a new run: nothing checked in this process yet
        stats: dict[str, int] = {}
        caplog.clear()
        with caplog.at_level("WARNING"):
            again = images.build_image_array(loaders, names, 32, tmp_path, "t", stats=stats)
        assert f"ignoring image cache {cache}: " in caplog.text, damage
        assert np.array_equal(again, fresh) and stats == {"images_decoded": 3, "images_loaded": 0}
    monkeypatch.setattr(images, "_checked", {}, raising=False)
    assert np.array_equal(images.build_image_array(loaders, names, 32, tmp_path, "t", stats=stats), fresh)
    assert stats["images_loaded"] == 3  # the rebuilt cache proves its content


def test_a_correspondence_cache_whose_points_changed_is_matched_again(tmp_path, caplog):
    import numpy as np
    from test_correspondences import F_RECTIFIED, write_pair

    from geo_transfer.data.pairs.correspondences import (
        CorrespondenceCache,
        CorrespondenceConfig,
        PointRequest,
    )

    reqs = [PointRequest("seq", *write_pair(tmp_path, f"p{i}", seed=i), F_RECTIFIED, (320, 120), (320, 120))
            for i in range(2)]
    first = CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256).get(reqs)
    path = CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256).path("seq")
    with np.load(path) as z:
        stored = dict(z)
    for damage in ("shifted", "no digest"):  # every point 7 px off, its digest as written; an older file
        arrays = {**stored, "pts1": stored["pts1"] + 7} if damage == "shifted" else {
            k: v for k, v in stored.items() if k != "digest"}
        with open(path, "wb") as f:
            np.savez(f, **arrays)
        cache = CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256)
        caplog.clear()
        with caplog.at_level("WARNING"):
            again = cache.get(reqs)
        assert f"ignoring correspondence cache {path}: " in caplog.text and cache.computed == 2, damage
        for (a1, a2), (b1, b2) in zip(first, again, strict=True):
            assert np.array_equal(a1, b1) and np.array_equal(a2, b2)
    reread = CorrespondenceCache(tmp_path / "c", "toy", CorrespondenceConfig(), 256)
    reread.get(reqs)
    assert reread.loaded == 2 and reread.computed == 0


def _record(root: Path, name: str, lr: float, split: int, sed: float) -> None:
    from geo_transfer.run.record import RunRecord

    RunRecord(test={"shift_l2_px": sed}, task="rigid", data="sample", backbone="tiny_resnet", family="cnn",
              n_train=4, split=split, seed=split, config={"optim": {"lr": lr}, "seed": split, "data": {"split": split},
                                                          "paths": {"output_dir": name}}).write(root / name)


def test_results_never_pool_runs_of_other_configs(tmp_path, monkeypatch, capsys):
    import pandas as pd

    from conftest import run_module_main

    sweep = tmp_path / "sweep"
    for split in (0, 1):  # two splits of one setting: averaged, as they should be
        _record(sweep, f"a{split}", 1e-4, split, 10.0 + split)
    code, err = run_module_main("geo_transfer.results", [str(sweep), "--out", str(tmp_path / "one")], monkeypatch,
                                capsys)
    assert code == 0, err
    assert "config.optim.lr" not in pd.read_csv(tmp_path / "one" / "runs.csv").columns  # no key differs
    _record(sweep, "b0", 1e-3, 0, 400.0)  # another optim.lr in the same sweep directory
    code, err = run_module_main("geo_transfer.results", [str(sweep), "--out", str(tmp_path / "two")], monkeypatch,
                                capsys)
    assert code == 2 and err.startswith("error: runs that differ in optim.lr (e.g. optim.lr = 0.0001, 0.001: ")
    assert "--pool optim.lr" in err and not (tmp_path / "two").exists()
    code, err = run_module_main("geo_transfer.results", [str(sweep), "--out", str(tmp_path / "two"), "--pool",
                                                         "optim.lr"], monkeypatch, capsys)
    out = capsys.readouterr().out if code else ""
    assert code == 0, err + out
    runs = pd.read_csv(tmp_path / "two" / "runs.csv")
    assert sorted(runs["config.optim.lr"]) == [1e-4, 1e-4, 1e-3]  # every key the runs differ in is a column
    assert "config.seed" in runs.columns and "config.paths.output_dir" not in runs.columns  # not in the result
    assert "pooled:      cells average runs of optim.lr = 0.0001, 0.001 (--pool optim.lr)" in (
        tmp_path / "two" / "summary.md").read_text()
    code, err = run_module_main("geo_transfer.results", [str(sweep), "--out", str(tmp_path / "three"), "--pool",
                                                         "optim.weight_decay"], monkeypatch, capsys)
    assert code == 2 and "--pool optim.weight_decay: no table cell has runs that differ in it" in err
