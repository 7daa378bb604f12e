"""The run directory and its record: run names, skip/resume/force, the atomic checkpoint writer,
``metrics.json`` / ``failed.json`` written through :mod:`geo_transfer.runs` and read back by
:mod:`geo_transfer.results`, and rebuilding a network from a stored config."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import OmegaConf

from geo_transfer.checkpoints import AtomicCheckpointIO
from geo_transfer.runs import RunPlan, adopt_source_model, prepare_run, run_name

from conftest import compose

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

    def killed_mid_write(self, checkpoint, tmp, storage_options=None):
        Path(tmp).write_bytes(b"truncated")
        raise OSError("killed")

    monkeypatch.setattr(TorchCheckpointIO, "save_checkpoint", killed_mid_write)
    with pytest.raises(OSError):
        io.save_checkpoint({"step": torch.tensor(2)}, path)
    assert torch.load(path, weights_only=True)["step"] == 1


# --- rebuilding a network from a stored config -------------------------------------------------


def test_cross_domain_adopts_the_source_network(tmp_path):
    source = OmegaConf.to_container(
        compose(["experiment=kitti_grid", "backbone=tiny_vit", "encoder.features=spatial", "task.head.hidden=[64,32]"],
                tmp_path), resolve=True)
    cfg = compose(["experiment=cross_domain", "backbone=tiny_resnet", "backbone.freeze_blocks=2", "init_ckpt=x.ckpt"],
                  tmp_path)
    assert adopt_source_model(cfg, source) == "kitti"
    assert cfg.source == "kitti" and cfg.backbone.name == "tiny_vit" and cfg.backbone.family == "vit"
    assert cfg.backbone.pretrained is False and cfg.backbone.freeze_blocks == 2  # freezing stays the target's
    assert cfg.encoder.features == "spatial" and list(cfg.task.head.hidden) == [64, 32]
    rigid = OmegaConf.to_container(compose(["experiment=rigid_grid"], tmp_path), resolve=True)
    with pytest.raises(ValueError, match="trained on task 'rigid'"):
        adopt_source_model(cfg, rigid)


