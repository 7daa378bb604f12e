"""A non-finite value stops a run: a NaN loss or prediction in training, validation or test ends it with one
line naming the stage, the step and the value, a ``failed.json`` and no ``metrics.json``; the records the
project writes are strict JSON; the results list a diverged run and count the splits they average."""

from __future__ import annotations

import json
import math

import pandas as pd
import pytest
import torch
from lightning.pytorch import Callback
from omegaconf import open_dict

from geo_transfer.errors import NonFiniteError
from geo_transfer.results import collect_runs
from geo_transfer.results.tables import summary_table, to_markdown
from geo_transfer.run import record as run_record
from geo_transfer.run.record import FailureRecord, InterruptedRecord, RunRecord

from conftest import FAST_RIGID, compose

SMALL = ["backbone.img_size=64", "data.crop_size=64", "data.image_size=96", "task.max_shift_px=8",
         "task.max_angle_deg=10"]
RUN = [*FAST_RIGID, *SMALL, "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "data.n=8",
       "trainer.max_steps=4", "trainer.val_check_interval=2", "+trainer.limit_val_batches=1", "test.baselines=false"]


class PoisonAt(Callback):
    """Fill the head's weights with NaN: after optimizer step ``step`` (``stage="train"``), or when the
    validation at that step (``"val"``) or the test (``"test"``) starts; what an lr too large does, on cue."""

    def __init__(self, stage: str, step: int = 0) -> None:
        self.stage, self.step = stage, step

    def _poison(self, pl_module) -> None:
        with torch.no_grad():
            for p in pl_module.head.parameters():
                p.fill_(math.nan)

    def on_train_batch_end(self, trainer, pl_module, *args) -> None:
        if self.stage == "train" and trainer.global_step == self.step:
            self._poison(pl_module)

    def on_validation_start(self, trainer, pl_module) -> None:
        if self.stage == "val" and trainer.global_step == self.step:
            self._poison(pl_module)

    def on_test_start(self, trainer, pl_module) -> None:
        if self.stage == "test":
            self._poison(pl_module)


@pytest.mark.parametrize("stage, pattern", [
    ("train", r"the training loss is nan at step 2: the run diverged"),
    ("val", r"the validation prediction \(batch 0\) is nan at step 2: the run diverged"),
    ("test", r"the test prediction \(batch 0\) is nan at step 4: the run diverged"),
])
def test_a_nan_stops_the_run_naming_stage_step_and_value(tmp_path, stage, pattern):
    from geo_transfer.run.training import train

    cfg = compose(RUN, tmp_path)
    with open_dict(cfg):
        cfg.callbacks.poison = {"_target_": "test_nonfinite.PoisonAt", "stage": stage, "step": 1 if stage == "train"
                                else 2}
    with pytest.raises(NonFiniteError, match=pattern) as stopped:
        train(cfg)
    assert "try a smaller optim.lr (now 0.0001), or smaller loss weights (task.loss.alpha=10)" in str(stopped.value)
    run = tmp_path / "run"
    assert not (run / "metrics.json").exists()
    assert json.loads((run / "failed.json").read_text())["exception"].startswith("NonFiniteError: the ")


def test_a_diverged_run_exits_2_with_one_line(tmp_path, monkeypatch, capsys):
    from test_bad_input import _refused

    from conftest import run_main as _main

    run = tmp_path / "run"
    _refused(_main("train.py", [*RUN, "+callbacks.poison._target_=test_nonfinite.PoisonAt",
                                "+callbacks.poison.stage=train", "+callbacks.poison.step=1"], run, monkeypatch, capsys),
             r"^error: the training loss is nan at step 2: the run diverged and its result would be wrong, so it "
             r"stops without metrics\.json; try a smaller optim\.lr", run)
    assert (run / "failed.json").is_file()


# --- strict JSON ------------------------------------------------------------------------------------------------


def _strict(path):
    def refuse(constant):
        raise ValueError(f"{path} holds {constant}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_every_record_is_strict_json(tmp_path):
    record = RunRecord(test={"sed": 2.5, "rot_err_deg": math.nan}, task="fmatrix", data="kitti", backbone="x",
                       n_train=8, baselines={"gt": {"sed": 0.1, "pose_auc@5": math.nan}}, val_best={"sed": 2.0})
    written = _strict(record.write(tmp_path / "a"))
    assert written["test"] == {"sed": 2.5, "rot_err_deg": None}  # a metric without a value is null
    assert written["baselines"]["gt"] == {"sed": 0.1, "pose_auc@5": None}
    failure = FailureRecord(exception="ConfigError: optim.lr=nan", config={"optim": {"lr": math.nan, "x": math.inf}})
    assert _strict(failure.write(tmp_path / "b"))["config"]["optim"] == {"lr": "nan", "x": "inf"}
    _strict(InterruptedRecord(signal="SIGTERM", step=3).write(tmp_path / "c"))
    with pytest.raises(ValueError):  # anything else non-finite is a bug to see, never a non-strict file
        run_record.write_json(tmp_path / "d" / "x.json", {"wall_time_s": math.inf})
    assert not (tmp_path / "d" / "x.json").exists()


# --- the results command ----------------------------------------------------------------------------------------


def _record(split: int, value: float, **changes) -> RunRecord:
    fields = dict(test={"shift_l2_px": value, "angle_mae_deg": 1.0}, task="rigid", data="sample",
                  backbone="tiny_resnet", family="cnn", n_train=8, split=split, seed=0)
    fields.update(changes)
    return RunRecord(**fields)


def test_the_results_list_every_run_and_count_the_splits_they_average(tmp_path):
    sweep = tmp_path / "sweep"
    _record(0, 3.0).write(sweep / "lr=1e-4")
    # a diverged run as metrics.json held it before runs stopped on non-finite values (non-strict JSON)
    (sweep / "lr=1e6").mkdir(parents=True)
    (sweep / "lr=1e6" / "metrics.json").write_text(json.dumps(
        {**_record(0, math.nan).to_dict(), "test": {"shift_l2_px": math.nan, "loss": math.nan},
         "val_best": {"loss": math.inf}}))
    _record(0, 5.0, seed=1).write(sweep / "seed=1")  # another run of split 0
    _record(1, 4.0).write(sweep / "split=1")
    FailureRecord(exception="NonFiniteError: the training loss is nan at step 2").write(sweep / "nan")
    InterruptedRecord(signal="SIGTERM", step=6, checkpoint="/x/last.ckpt").write(sweep / "preempted")
    _record(0, 7.0, backbone=None, family=None, baseline="zero", test={"shift_l2_px": 7.0}).write(sweep / "zero")

    collection = collect_runs(sweep)
    report = collection.report()
    assert "4 completed (1 baseline evaluation), 1 failed, 0 incomplete, 0 malformed, 1 interrupted, " \
           "1 non-finite" in report
    assert "non-finite:  " in report and "test.shift_l2_px=nan" in report and "val_best.loss=inf" in report
    assert "interrupted: " in report and "SIGTERM at step 6; re-running it resumes from /x/last.ckpt" in report
    assert "failed:      " in report and "NonFiniteError: the training loss is nan" in report

    df = collection.df
    models = df[df["baseline"].isna()]
    assert sorted(models["test_shift_l2_px"]) == [3.0, 4.0, 5.0]
    (zero,) = df[df["baseline"].notna()].itertuples()
    assert pd.isna(zero.backbone) and zero.zero_shift_l2_px == 7.0 and math.isnan(zero.test_shift_l2_px)

    table = summary_table(df, "shift_l2_px", by=("task", "data", "backbone"), baselines=True)
    cell = table.loc[("rigid", "sample", "tiny_resnet"), 8]
    assert cell["n"] == 2 and cell["mean"] == 4.0  # 3 runs over 2 distinct splits
    assert table.loc[("rigid", "sample", "zero transform"), (8, "mean")] == 7.0  # from the baseline evaluation
    markdown = to_markdown(table)
    assert "(3 runs)" in markdown and "over 2 splits" in markdown
