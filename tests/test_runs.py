"""The run directory and its record: run names, skip/resume/force, the atomic checkpoint writer,
``metrics.json`` / ``failed.json`` written through :mod:`geo_transfer.run.record` and read back by
:mod:`geo_transfer.results`, and rebuilding a network from a stored config."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import OmegaConf

from geo_transfer.results import collect_runs
from geo_transfer.run import checkpoints, record
from geo_transfer.run.checkpoints import AtomicCheckpointIO
from geo_transfer.run.naming import run_name
from geo_transfer.run.record import METRICS_FILE, FailureRecord, RecordError, RunRecord, completed_record
from geo_transfer.run.resume import RunPlan, prepare_run
from geo_transfer.run.stored_config import adopt_source_model, model_config

from conftest import FAST_RIGID, ROOT, compose

# --- run names -------------------------------------------------------------------------------


def test_run_name_sorts_and_drops_non_identifying_overrides():
    name = run_name(["data.split=1", "backbone=dino_vitb16", "experiment=kitti_grid", "paths.log_dir=/x/y",
                     "data.num_workers=8", "+force=true", "data.n=32"])
    assert name == "backbone=dino_vitb16,data.n=32,data.split=1"
    assert run_name(["data.n=32", "data.split=1", "backbone=dino_vitb16"]) == name  # order-free
    assert run_name(["experiment=mini_study"]) == "default"
    assert run_name(["trainer.devices=4", "data.n=8"], exclude=["trainer.*"]) == "data.n=8"


def test_run_name_of_paths_and_long_names_is_one_short_component():
    a = run_name(["init_ckpt=/runs/a/checkpoints/best.ckpt", "zero_shot=true"])
    b = run_name(["init_ckpt=/runs/b/checkpoints/best.ckpt", "zero_shot=true"])
    assert a.startswith("init_ckpt=best@") and a.endswith(",zero_shot=true") and "/" not in a
    assert a != b  # two sources never share a directory
    long = run_name([f"k{i}=value_{i:04d}" for i in range(40)])
    assert len(long.encode()) <= 200 and "/" not in long
    assert long != run_name([f"k{i}=value_{i:04d}" for i in range(41)])
    assert run_name(["~callbacks.early_stopping", "data.n=8"]) == "~callbacks.early_stopping,data.n=8"
    with pytest.raises(ValueError, match="key=value"):
        run_name(["backbone"])


# --- skip, resume, force ---------------------------------------------------------------------


def _job(tmp_path: Path, metrics: str | None = None, ckpts: tuple[str, ...] = ()) -> tuple[Path, Path]:
    out, ck = tmp_path / "job", tmp_path / "job" / "checkpoints"
    ck.mkdir(parents=True)
    if metrics is not None:
        (out / "metrics.json").write_text(metrics)
    for name in ckpts:  # readable checkpoints (resuming reads them) with nothing in them
        torch.save({"geo_transfer_config": {}, "state_dict": {}}, ck / name)
    return out, ck


def test_completed_job_is_skipped(tmp_path):
    out, ck = _job(tmp_path, json.dumps({"test": {"sed": 1.5}}), ("best.ckpt", "last.ckpt"))
    plan = prepare_run(out, ck, resume=True)
    assert plan.metrics["test"] == {"sed": 1.5} and plan.resume_from is None  # the record, every key written
    assert (ck / "last.ckpt").is_file()  # a skipped job keeps everything


def test_interrupted_job_resumes_from_last(tmp_path):
    out, ck = _job(tmp_path, None, ("best.ckpt", "last.ckpt"))
    plan = prepare_run(out, ck, resume=True)
    assert plan.metrics is None and plan.resume_from == ck / "last.ckpt"
    assert {p.name for p in ck.iterdir()} == {"best.ckpt", "last.ckpt"}


def test_fresh_start_removes_stale_checkpoints(tmp_path):
    # Lightning would write last-v1.ckpt beside a stale last.ckpt, which a later resume would pick.
    out, ck = _job(tmp_path, None, ("best.ckpt", "last.ckpt", "last-v1.ckpt"))
    plan = prepare_run(out, ck, resume=False)
    assert plan == RunPlan() and not list(ck.iterdir())


def test_force_discards_metrics_and_checkpoints(tmp_path):
    out, ck = _job(tmp_path, json.dumps({"test": {}}), ("best.ckpt", "last.ckpt"))
    plan = prepare_run(out, ck, force=True, resume=True)
    assert plan == RunPlan()
    assert not (out / "metrics.json").exists() and not list(ck.iterdir())


@pytest.mark.parametrize("content", ["{not json", "[1, 2]", json.dumps({"task": "rigid"})])
def test_unreadable_metrics_do_not_count_as_completed(tmp_path, content):
    out, ck = _job(tmp_path, content, ("last.ckpt",))
    assert prepare_run(out, ck, resume=True).resume_from == ck / "last.ckpt"


def test_only_rank_zero_removes_files(tmp_path, monkeypatch):
    monkeypatch.setattr(rank_zero_only, "rank", 1)
    out, ck = _job(tmp_path, json.dumps({"test": {}}), ("last.ckpt",))
    assert prepare_run(out, ck, force=True) == RunPlan()
    assert (out / "metrics.json").is_file() and (ck / "last.ckpt").is_file()


def test_atomic_checkpoint_keeps_the_old_file_when_writing_fails(tmp_path, monkeypatch):
    path = tmp_path / "last.ckpt"
    io = AtomicCheckpointIO()
    io.save_checkpoint({"step": torch.tensor(1)}, path)
    assert torch.load(path, weights_only=True)["step"] == 1

    def killed_mid_write(checkpoint, f):
        f.write(b"truncated")
        raise OSError("killed")

    monkeypatch.setattr(checkpoints.torch, "save", killed_mid_write)
    with pytest.raises(OSError):
        io.save_checkpoint({"step": torch.tensor(2)}, path)
    assert torch.load(path, weights_only=True)["step"] == 1


# --- rebuilding a network from a stored config -------------------------------------------------


def test_cross_domain_adopts_the_source_network(tmp_path):
    source = OmegaConf.to_container(
        compose(["experiment=kitti_grid", "backbone=tiny_vit", "encoder.features=spatial", "task.head.hidden=[64,32]",
                 "backbone.freeze_stem=true"], tmp_path), resolve=True)
    cfg = compose(["experiment=cross_domain", "backbone=tiny_resnet", "backbone.freeze_blocks=2", "init_ckpt=x.ckpt"],
                  tmp_path)
    assert cfg.backbone.freeze_stem is False
    assert adopt_source_model(cfg, source) == "kitti"
    assert cfg.source == "kitti" and cfg.backbone.name == "tiny_vit"
    assert cfg.backbone.pretrained is False and cfg.backbone.freeze_blocks == 2  # freezing stays the target's
    assert cfg.backbone.freeze_stem is False  # the source froze its stem; this run's own choice wins
    assert cfg.encoder.features == "spatial" and list(cfg.task.head.hidden) == [64, 32]
    rigid = OmegaConf.to_container(compose(["experiment=rigid_grid"], tmp_path), resolve=True)
    with pytest.raises(ValueError, match="trained on task 'rigid'"):
        adopt_source_model(cfg, rigid)




def test_a_completed_cross_domain_run_is_skipped_without_its_source(tmp_path):
    """The skip plan comes before the source checkpoint is read: a finished job whose ``init_ckpt`` has since been
    deleted returns its record; a new job with that path is refused, naming it."""
    from geo_transfer.errors import CheckpointError
    from geo_transfer.run.training import train

    tiny = [*FAST_RIGID, "trainer.max_steps=2", "trainer.val_check_interval=2", "data.n=4", "+trainer.limit_val_batches=1",
            "+trainer.limit_test_batches=1", "test.baselines=false"]
    source = train(compose(tiny, tmp_path / "source"))
    target = [*tiny, f"init_ckpt={source['checkpoint']}", "+zero_shot=true"]
    train(compose(target, tmp_path / "target"))
    done = json.loads((tmp_path / "target" / "run" / METRICS_FILE).read_text())
    for ckpt in Path(source["checkpoint"]).parent.glob("*.ckpt"):
        ckpt.unlink()
    assert train(compose(target, tmp_path / "target")) == done  # the record as written: skipped
    with pytest.raises(CheckpointError, match=f"init_ckpt={source['checkpoint']}"):
        train(compose(target, tmp_path / "new"))


def test_evaluation_takes_the_trained_model_and_init_only_the_network(tmp_path):
    stored = OmegaConf.to_container(
        compose(["backbone=tiny_vit", "finetune=head", "optim.lr=0.002", "seed=7", "task.head.hidden=[64,32]",
                 "backbone.freeze_blocks=1"], tmp_path), resolve=True)
    new = ["backbone=tiny_resnet", "optim.lr=0.0005", "seed=3", "backbone.freeze_blocks=2"]
    evaluated = model_config(stored, compose(new, tmp_path), "evaluate")
    assert (evaluated.backbone.name, evaluated.backbone.freeze_blocks, evaluated.finetune) == ("tiny_vit", 1, "head")
    assert (evaluated.optim.lr, evaluated.seed, list(evaluated.task.head.hidden)) == (0.002, 7, [64, 32])
    assert evaluated.backbone.pretrained == stored["backbone"]["pretrained"]  # how the weights were made
    started = model_config(stored, compose(new, tmp_path), "init")
    assert (started.backbone.name, started.backbone.freeze_blocks, started.backbone.pretrained) == ("tiny_vit", 2, False)
    assert (started.optim.lr, started.seed, started.finetune, list(started.task.head.hidden)) == (0.0005, 3, "full",
                                                                                                  [64, 32])


# --- the run record, written here and read back by the results -----------------------------------


def _record(**changes) -> RunRecord:
    record = RunRecord(
        test={"shift_l2_px": 3.25, "angle_mae_deg": 1.5}, task="rigid", data="sample", backbone="tiny_resnet",
        family="cnn", n_train=32, split=1, seed=1, freeze_blocks=0, frozen=False, finetune="full",
        encoder={"inputs": "both", "features": "conv"}, zero_shot=False,
        params={"backbone": 1000, "trainable": 1200, "total": 1300}, weights={"pretrained": True},
        val_best={"shift_l2_px": 2.75}, baselines={"zero": {"shift_l2_px": 12.0, "angle_mae_deg": 8.0}},
        overrides=["data.n=32", "data.split=1"], run_dir="/another/machine/run", wall_time_s=4.5,
        config={"seed": 1})
    for key, value in changes.items():
        setattr(record, key, value)
    return record


def test_a_written_record_is_read_back_by_the_results(tmp_path):
    path = _record().write(tmp_path / "sweep" / "0")
    FailureRecord(exception="RuntimeError: out of memory", traceback="...", overrides=["data.n=64"]).write(
        tmp_path / "sweep" / "1")
    assert path == tmp_path / "sweep" / "0" / METRICS_FILE and not list(path.parent.glob(".*.tmp"))
    assert RunRecord.read(path) == _record()  # every key survives the file

    runs = collect_runs(tmp_path / "sweep")
    assert len(runs.df) == 1 and not runs.malformed and not runs.incomplete
    row = runs.df.iloc[0]
    assert (row["task"], row["backbone"], row["n_train"], row["split"], row["pretrained"]) == (
        "rigid", "tiny_resnet", 32, 1, True)
    assert (row["test_shift_l2_px"], row["val_best_shift_l2_px"], row["zero_angle_mae_deg"]) == (3.25, 2.75, 8.0)
    assert (row["params"], row["trainable"], row["params_total"]) == (1000, 1200, 1300)
    assert row["run_dir"] == str((tmp_path / "sweep" / "0").resolve())  # where it was found, not where it was written
    [failed] = runs.failed
    assert failed.exception == "RuntimeError: out of memory" and failed.overrides == ("data.n=64",)


@pytest.mark.parametrize("change, message", [
    ({"test": None}, "'test' should be a JSON object"),
    ({"n_train": 2.5}, "'n_train' should be an integer"),
    ({"test": {"shift_l2_px": "3.2"}}, "'test.shift_l2_px' should be a number"),
    ({"baselines": {"zero": {"shift_l2_px": True}}}, "'baselines.zero.shift_l2_px' should be a number"),
    ({"params": {"backbone": "1M"}}, "'params.backbone' should be an integer"),
])
def test_a_record_of_the_wrong_type_is_named_and_not_counted_as_completed(tmp_path, change, message):
    data = {**_record().to_dict(), **change}
    (tmp_path / METRICS_FILE).write_text(json.dumps(data))
    with pytest.raises(RecordError, match=f"{METRICS_FILE}: {message}"):
        RunRecord.read(tmp_path / METRICS_FILE)
    assert completed_record(tmp_path) is None
    [malformed] = collect_runs(tmp_path).malformed
    assert message in malformed.error


def test_an_interrupted_record_write_keeps_the_previous_file(tmp_path, monkeypatch):
    path = _record().write(tmp_path)

    def killed(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(record.os, "replace", killed)
    with pytest.raises(OSError, match="disk full"):
        _record(test={"shift_l2_px": 99.0}).write(tmp_path)
    assert RunRecord.read(path).test["shift_l2_px"] == 3.25 and [p.name for p in tmp_path.iterdir()] == [METRICS_FILE]


def test_the_results_read_records_without_torch():
    # geo_transfer.run.record is the results' reader: it must not make them import torch or Lightning.
    code = "import sys, geo_transfer.results; print(sorted(m for m in ('torch', 'lightning') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr[-2000:]
