"""Sweeps: budgets, the resumable training order, experiment configs, launchers (basic, joblib,
submitit_local) and exact resume after an interruption. Job directories and skip/resume/force: test_runs.py."""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from hydra.utils import get_class
from omegaconf import OmegaConf, open_dict
from torch.utils.data import Dataset

from geo_transfer.data.pairs.base import PairDataModule, ShardSampler, TrainSampler, item_rng
from geo_transfer.models.backbones import BACKBONES
from geo_transfer.run.prepare import check_ddp_launch, check_required

from conftest import CONF_DIR, FAST_RIGID, ROOT, StopAtStep, compose

PAPER_BACKBONES = ["resnet152", "efficientnetv2_m", "clip_rn101", "clip_rn50x4", "clip_vitb32", "clip_vitb16", "dino_vitb16"]


# --- experiment configs ----------------------------------------------------------------------


def _compose_hydra(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name="train", overrides=overrides, return_hydra_config=True)


def _grid(cfg) -> dict[str, list[str]]:
    return {k: str(v).split(",") for k, v in cfg.hydra.sweeper.params.items()}


EXPERIMENTS = {
    # name: (task, data module, grid)
    "rigid_grid": ("rigid", "ImagenetteDataModule",
                   {"backbone": PAPER_BACKBONES, "data.n": ["4048", "1048", "256", "64"], "data.split": ["0", "1"]}),
    "kitti_grid": ("fmatrix", "KittiDataModule",
                   {"backbone": PAPER_BACKBONES, "data.ratio": ["0.2", "0.1", "0.05", "0.0375", "0.025", "0.015", "0.008", "0.004", "0.002"],
                    "data.split": ["0", "1", "2"]}),
    "flyingthings_grid": ("fmatrix", "FlyingThingsDataModule",
                          {"backbone": PAPER_BACKBONES, "data.n": ["1700", "800", "90"],
                           "data.split": ["0", "1", "2"]}),
    "kitti_sequential_grid": ("fmatrix", "KittiDataModule",
                              {"backbone": PAPER_BACKBONES, "data.ratio": ["0.2", "0.1", "0.05", "0.0375", "0.025", "0.015", "0.008", "0.004", "0.002"],
                               "data.split": ["0", "1", "2"]}),
    "flyingthings_sequential_grid": ("fmatrix", "FlyingThingsDataModule",
                                     {"backbone": PAPER_BACKBONES,
                                      "data.n": ["1700", "800", "90"],
                                      "data.split": ["0", "1", "2"]}),
    "freeze_grid": ("fmatrix", "KittiDataModule",
                    {"backbone": ["clip_vitb32"], "backbone.freeze_blocks": ["0", "4", "8", "12"],
                     "data.ratio": ["0.2", "0.1", "0.05", "0.0375", "0.025", "0.015", "0.008", "0.004", "0.002"], "data.split": ["0", "1", "2"]}),
    "rigid_hparams": ("rigid", "ImagenetteDataModule",
                      {"backbone": PAPER_BACKBONES, "optim.lr": ["6e-5", "1e-4"], "data.batch_size": ["32", "4"],
                       "data.n": ["4048"], "data.split": ["0"]}),
    "ablation": ("rigid", "ImagenetteDataModule",
                 {"backbone": ["clip_vitb32"], "encoder.features": ["conv", "spatial", "gap", "cls"],
                  "encoder.inputs": ["both", "transformed", "both_hadamard", "hadamard"], "data.n": ["1048"],
                  "data.split": ["0", "1"]}),
    "cross_domain": ("fmatrix", "FlyingThingsDataModule", {"zero_shot": ["true", "false"], "data.split": ["0", "1", "2"]}),
    "mini_study": ("rigid", "SampleDataModule",
                   {"task": ["rigid", "fmatrix"], "backbone": ["tiny_vit", "tiny_resnet"], "data.n": ["8", "16"],
                    "data.split": ["0", "1"]}),
}


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_experiment_grid_and_job_directories(name):
    task, data, grid = EXPERIMENTS[name]
    cfg = _compose_hydra([f"experiment={name}", "paths.log_dir=/logs", "data.split=1"])
    assert cfg.task.name == task and get_class(cfg.data._target_).__name__ == data
    assert _grid(cfg) == grid
    assert cfg.resume is True and cfg.force is False
    # the grids stop early on the val loss (the authors'); cross-domain fine-tuning on the task's val metric
    assert cfg.callbacks.early_stopping.monitor == ("val/loss" if name != "cross_domain" else cfg.task.monitor)
    assert cfg.hydra.sweep.dir == f"/logs/multiruns/{name}"
    assert cfg.hydra.sweep.subdir == "data.split=1"  # deterministic: the job's own overrides


@pytest.mark.parametrize("name", sorted(EXPERIMENTS))
def test_experiment_job_config_resolves(name, tmp_path):
    cfg = compose([f"experiment={name}"], tmp_path)
    OmegaConf.resolve(cfg)  # every interpolation of the job's config resolves
    assert tuple(cfg.data.mean) == BACKBONES[cfg.backbone.name].mean and cfg.budget.mode in ("steps", "epochs")


def test_vit_vs_cnn_mini_arms(tmp_path):
    """Each task arm of experiment=vit_vs_cnn_mini gets its own settings: the F arm f_sanity's (the pose head, the
    maps fused by correlation), the rigid arm the demo's on fixed training pairs; stored maps in both;
    both backbones fixed; 48 jobs."""
    from geo_transfer.run.plan import plan

    cfg = _compose_hydra(["experiment=vit_vs_cnn_mini"])
    assert _grid(cfg) == {"mini_task": ["rigid", "fmatrix"], "backbone": ["efficientnet_lite0", "dinov2_vits14_imgfocus"],
                          "backbone.pretrained": ["true", "false"], "data.n": ["32", "96", "256"],
                          "data.split": ["0", "1"]}
    rigid = compose(["experiment=vit_vs_cnn_mini", "mini_task=rigid", "backbone=dinov2_vits14_imgfocus"], tmp_path)
    f = compose(["experiment=vit_vs_cnn_mini", "mini_task=fmatrix", "backbone.pretrained=false"], tmp_path)
    assert (rigid.task.name, rigid.model.cache_maps, rigid.encoder.inputs, rigid.finetune) == ("rigid", True, "both",
                                                                                                 "head_conv")
    assert (f.task.name, f.model.cache_maps, f.encoder.inputs, f.finetune) == ("fmatrix", True, "correlation",
                                                                                "head_conv")
    assert f.task.head.parametrization == "pose" and f.data.scene.crop == "center" and rigid.data.fixed_train_pairs
    assert f.data.scene.train_scenes >= 2 * 256 and f.data.n_splits == rigid.data.n_splits == 2
    assert tuple(rigid.data.mean) == BACKBONES["dinov2_vits14_imgfocus"].mean and rigid.backbone.img_size == 224
    # the pool window by backbone: the ViT's 16 x 16 grid and Lite0's 7 x 7 both pooled to a few cells a side
    other = compose(["experiment=vit_vs_cnn_mini", "backbone=tiny_resnet"], tmp_path)
    assert (rigid.encoder.pool_kernel, f.encoder.pool_kernel, other.encoder.pool_kernel) == (4, 2, 2)
    assert rigid.optim.lr == f.optim.lr == 1e-4  # the paper's (in its rigid grid)
    jobs = plan(["experiment=vit_vs_cnn_mini"])
    assert len(jobs) == 48 and {j.steps for j in jobs} == {rigid.trainer.max_steps, f.trainer.max_steps}


def test_kitti_grid_backbone_choice_and_flyingthings_inherit(tmp_path):
    cfg = compose(["experiment=flyingthings_grid", "backbone=clip_rn101"], tmp_path)
    assert cfg.backbone.name == "clip_rn101" and cfg.budget.mode == "epochs"
    assert (cfg.task.head.parametrization, cfg.task.loss.beta) == ("authors", 10.0)  # the paper's head (f_head=paper)
    assert cfg.data.batch_size == 8 and cfg.budget.study == "flyingthings"  # the authors' F protocol
    assert cfg.budget.tables.flyingthings.epochs[90] == 45000


@pytest.mark.parametrize("name", ["kitti_sequential_grid", "flyingthings_sequential_grid"])
def test_sequential_grids_vary_the_frame_gap_and_report_the_strong_baselines(name, tmp_path):
    cfg = compose([f"experiment={name}"], tmp_path)
    assert cfg.data.pairing == "sequential" and list(cfg.data.frame_gap) == [1, 2, 4]
    assert {"sift_ransac", "sift_magsac", "eight_point", "constant", "gt"} <= set(cfg.test.baseline_names)
    assert cfg.task.pose_metrics is True


def test_freeze_and_ablation_settings_compose(tmp_path):
    cfg = compose(["experiment=freeze_grid", "backbone.freeze_blocks=12"], tmp_path)
    assert (cfg.backbone.name, cfg.backbone.freeze_blocks) == ("clip_vitb32", 12)
    cfg = compose(["experiment=ablation", "encoder.features=cls", "encoder.inputs=both_hadamard"], tmp_path)
    assert (cfg.encoder.features, cfg.encoder.inputs) == ("cls", "both_hadamard")


def test_mini_study_fmatrix_jobs_stay_on_sample_data(tmp_path):
    cfg = compose(["experiment=mini_study", "task=fmatrix"], tmp_path)
    assert get_class(cfg.data._target_).__name__ == "PlanarDataModule"
    assert cfg.task.name == "fmatrix" and list(cfg.task.head.hidden) == [32, 32]


def test_cross_domain_needs_init_ckpt(tmp_path):
    cfg = compose(["experiment=cross_domain"], tmp_path)
    assert (cfg.finetune, cfg.budget.mode, cfg.budget.epochs, cfg.data.n) == ("head", "epochs", 40, 32)
    with pytest.raises(ValueError, match="init_ckpt is required"):
        check_required(cfg)
    check_required(compose(["experiment=cross_domain", "init_ckpt=/runs/a/best.ckpt"], tmp_path))


def test_launcher_configs_resolve():
    slurm = _compose_hydra(["experiment=kitti_grid", "hydra/launcher=slurm", "trainer=ddp", "trainer.devices=4",
                            "hydra.launcher.partition=gpu", "paths.log_dir=/logs"])
    launcher = OmegaConf.to_container(slurm.hydra.launcher, resolve=True)
    assert launcher["_target_"].endswith("SlurmLauncher") and launcher["partition"] == "gpu"
    assert (launcher["gpus_per_node"], launcher["tasks_per_node"]) == (4, 4)  # one rank per GPU
    assert launcher["submitit_folder"] == "/logs/multiruns/kitti_grid/.submitit/%j"
    assert launcher["timeout_min"] > 0 and launcher["array_parallelism"] > 0 and launcher["max_num_timeout"] > 0
    local = _compose_hydra(["experiment=mini_study", "hydra/launcher=submitit_local"]).hydra.launcher
    assert local._target_.endswith("LocalLauncher") and local.gpus_per_node == 0
    joblib = _compose_hydra(["experiment=mini_study", "hydra/launcher=joblib"]).hydra.launcher
    assert joblib._target_.endswith("JoblibLauncher") and joblib.n_jobs >= 1


def test_ddp_trainer_configs(tmp_path):
    gpu = compose(["trainer=ddp"], tmp_path).trainer
    assert (gpu.accelerator, gpu.strategy, gpu.devices, gpu.sync_batchnorm) == ("gpu", "ddp", 2, True)
    cpu = compose(["trainer=ddp_cpu"], tmp_path).trainer
    assert (cpu.accelerator, cpu.strategy, cpu.devices, cpu.precision) == ("cpu", "ddp", 2, "32-true")


@pytest.mark.parametrize("trainer, multirun, env, refused", [
    ({"strategy": "ddp", "devices": 4}, True, {}, True),
    ({"strategy": "auto", "devices": 2}, True, {}, True),
    ({"strategy": "ddp", "devices": [0, 1]}, True, {}, True),
    ({"strategy": "ddp", "devices": 4}, False, {}, False),                   # a single run: Lightning's launcher
    ({"strategy": "ddp", "devices": 4}, True, {"SLURM_NTASKS": "4"}, False),  # SLURM starts the ranks
    ({"strategy": "ddp", "devices": 4}, True, {"TORCHELASTIC_RUN_ID": "x"}, False),
    ({"strategy": "ddp_spawn", "devices": 4}, True, {}, False),
    ({"strategy": "ddp", "devices": 1}, True, {}, False),
    ({"strategy": "auto", "devices": 1}, True, {}, False),
])
def test_ddp_inside_a_local_sweep_is_refused(trainer, multirun, env, refused):
    if refused:
        with pytest.raises(ValueError, match="ddp_spawn"):
            check_ddp_launch(trainer, multirun, env)
    else:
        check_ddp_launch(trainer, multirun, env)


# --- resumable training order ----------------------------------------------------------------


class DrawItems(Dataset):
    """Items that report their index and one draw of their training generator."""

    def __init__(self, n: int) -> None:
        self.n = n

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        return {"index": torch.tensor(i), "draw": torch.tensor(int(item_rng(True, 0, i).integers(2**31)))}


class DrawModule(PairDataModule):
    def build_datasets(self):
        return DrawItems(10), DrawItems(3), DrawItems(7)


def _batches(loader) -> list[tuple[list[int], list[int]]]:
    return [(b["index"].tolist(), b["draw"].tolist()) for b in loader]


def _loader(seed: int, workers: int = 0, epoch: int = 0, monkeypatch=None):
    monkeypatch.setenv("PL_GLOBAL_SEED", str(seed))
    dm = DrawModule(batch_size=3, num_workers=workers)
    dm.setup()
    loader = dm.train_dataloader()
    loader.sampler.set_epoch(epoch)
    return loader


def test_training_order_is_a_function_of_seed_and_epoch(monkeypatch):
    a = _batches(_loader(0, epoch=3, monkeypatch=monkeypatch))
    assert a == _batches(_loader(0, epoch=3, monkeypatch=monkeypatch))
    assert a == _batches(_loader(0, workers=2, epoch=3, monkeypatch=monkeypatch))  # whatever the workers
    assert a != _batches(_loader(0, epoch=4, monkeypatch=monkeypatch))
    assert a != _batches(_loader(1, epoch=3, monkeypatch=monkeypatch))
    indices = [i for batch, _ in a for i in batch]
    assert len(indices) == len(set(indices)) == 9 and set(indices) <= set(range(10))  # drop_last: 3 full batches
    # Training draws do not depend on torch's global generator, which a resumed run has not restored.
    torch.manual_seed(123)
    assert a == _batches(_loader(0, epoch=3, monkeypatch=monkeypatch))


def test_item_draws_differ_between_epochs_and_items(monkeypatch):
    draws = {}
    for epoch in (0, 1):
        for batch, d in _batches(_loader(0, epoch=epoch, monkeypatch=monkeypatch)):
            draws.update({(epoch, i): x for i, x in zip(batch, d, strict=True)})
    assert len(set(draws.values())) == len(draws)


@pytest.mark.parametrize("workers", [0, 2])
def test_loader_resumes_mid_epoch_from_its_state(monkeypatch, workers):
    loader = _loader(0, workers=workers, epoch=2, monkeypatch=monkeypatch)
    it = iter(loader)
    next(it)
    state = loader.state_dict()
    rest = [(b["index"].tolist(), b["draw"].tolist()) for b in it]
    assert state == {"epoch": 2, "batches": 1} and len(rest) == 2
    resumed = _loader(0, workers=workers, monkeypatch=monkeypatch)  # a fresh process after the restart
    resumed.load_state_dict(state)
    resumed.sampler.set_epoch(2)  # Lightning sets the epoch again before iterating
    assert _batches(resumed) == rest
    resumed.sampler.set_epoch(3)  # the next epoch is whole again
    assert _batches(resumed) == _batches(_loader(0, epoch=3, monkeypatch=monkeypatch))


def test_train_sampler_shards_cover_the_padded_permutation():
    n, world = 10, 4
    shards = [list(TrainSampler(n, seed=5, num_replicas=world, rank=r)) for r in range(world)]
    assert {len(s) for s in shards} == {3}
    items = [k % n for s in shards for k in s]
    assert sorted(set(items)) == list(range(n)) and len(items) == 12  # two items repeated as padding
    with pytest.raises(ValueError, match="rank"):
        TrainSampler(n, seed=0, num_replicas=2, rank=2)


def test_shard_sampler_counts_every_test_item_once():
    shards = [list(ShardSampler(7, 2, r)) for r in range(2)]
    assert shards == [[0, 2, 4, 6], [1, 3, 5]] and [len(ShardSampler(7, 2, r)) for r in range(2)] == [4, 3]


# --- slow: exact resume, launchers ------------------------------------------------------------


TINY = ["encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0"]
# 8 pairs at batch 4: 2 steps per epoch; validation (and last.ckpt) at steps 3 (mid-epoch) and 6 (epoch end).
RESUMABLE = [*FAST_RIGID, *TINY, "data.n=8", "trainer.max_steps=8", "trainer.val_check_interval=3",
             "+trainer.limit_val_batches=2", "resume=true"]


@pytest.mark.slow
@pytest.mark.parametrize("stop, workers", [(4, 0), (7, 1)], ids=["mid-epoch", "epoch-end"])
def test_interrupted_run_resumes_to_the_same_metrics(tmp_path, caplog, monkeypatch, stop, workers):
    from geo_transfer.run.training import train

    overrides = [*RESUMABLE, f"data.num_workers={workers}"]
    reference = train(compose(overrides, tmp_path / "ref"))

    def with_stop():
        cfg = compose(overrides, tmp_path / "int")
        with open_dict(cfg):
            cfg.callbacks.stop = {"_target_": "conftest.StopAtStep", "step": stop}
        return cfg

    with pytest.raises(RuntimeError, match="interrupted"):
        train(with_stop())
    run = tmp_path / "int" / "run"
    assert (run / "failed.json").is_file() and not (run / "metrics.json").exists()
    saved = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=True)
    assert saved["global_step"] == stop - 1  # the checkpoint of the validation before the stop
    monkeypatch.setattr(StopAtStep, "armed", False)
    with caplog.at_level(logging.INFO, logger="geo_transfer"):
        resumed = train(with_stop())
    assert f"resuming from {run / 'checkpoints' / 'last.ckpt'}" in caplog.text
    assert not (run / "failed.json").exists()
    assert resumed["test"] == reference["test"]  # exactly, on CPU
    assert resumed["baselines"] == reference["baselines"]


def _sweep(args: list[str], logs: Path, cache: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "GEO_TRANSFER_LOGS": str(logs), "GEO_TRANSFER_CACHE": str(cache)}
    return subprocess.run([sys.executable, str(ROOT / "train.py"), "-m", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


# Two jobs: encoder.features=cls fails at once on a CNN (a ValueError), conv trains.
FAILING_SWEEP = ["experiment=mini_study", "task=rigid", "backbone=tiny_resnet", "data.n=8", "data.split=0",
                 "encoder.features=conv,cls", "trainer.max_steps=4", "trainer.val_check_interval=2"]


@pytest.fixture(scope="module")
def sweep_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.mark.slow
@pytest.mark.parametrize("launcher", ["basic", "joblib", "submitit_local"])
def test_failed_job_does_not_stop_the_sweep_and_rerun_skips(tmp_path, sweep_cache, launcher):
    args = [*FAILING_SWEEP, f"hydra/launcher={launcher}"]
    done = _sweep(args, tmp_path, sweep_cache)
    assert done.returncode == 2, done.stderr[-3000:]  # the sweep ran both jobs, then says one failed
    assert re.search(r"^error: 1 of 2 jobs of the sweep in .* failed", done.stderr, re.M), done.stderr[-3000:]
    root = tmp_path / "multiruns" / "mini_study"
    jobs = sorted(p.name for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    common = "backbone=tiny_resnet,data.n=8,data.split=0"
    tail = "task=rigid,trainer.max_steps=4,trainer.val_check_interval=2"
    assert jobs == [f"{common},encoder.features={f},{tail}" for f in ("cls", "conv")]
    ok, bad = root / jobs[1], root / jobs[0]
    metrics = json.loads((ok / "metrics.json").read_text())
    assert metrics["encoder"]["features"] == "conv" and set(metrics["test"]) >= {"shift_l2_px", "angle_mae_deg"}
    failed = json.loads((bad / "failed.json").read_text())
    assert failed["exception"].startswith("ConfigError") and "cls" in failed["exception"]
    assert "encoder.features=cls" in failed["overrides"] and not (bad / "metrics.json").exists()
    if launcher != "basic":
        return
    # The same sweep again: the completed job is skipped, the failed one tried again.
    stamp = (ok / "metrics.json").stat().st_mtime_ns
    again = _sweep(args, tmp_path, sweep_cache)
    assert again.returncode == 2, again.stderr[-3000:]  # the failed job failed again
    assert (ok / "metrics.json").stat().st_mtime_ns == stamp
    assert "skipped" in (ok / "train.log").read_text()
    assert json.loads((bad / "failed.json").read_text())["exception"].startswith("ConfigError")


@pytest.mark.slow
def test_cross_domain_zero_shot_and_head_fine_tuning(tmp_path):
    from geo_transfer.run.stored_config import load_checkpoint
    from geo_transfer.run.training import train

    data = ["data=sample", "task=fmatrix", "data.n=8", "data.batch_size=4", "data.num_workers=0",
            "++data.scene.train_scenes=32", "++data.scene.val_scenes=4", "++data.scene.test_scenes=4",
            "trainer=cpu", "logger=none", "trainer.enable_progress_bar=false", "+trainer.limit_val_batches=1",
            "budget.stopping=none"]  # a 2-step source: no stopping rule, no not-learning retry
    source = train(compose([*data, *TINY, "backbone=tiny_vit", "trainer.max_steps=2", "trainer.val_check_interval=2"],
                           tmp_path / "source"))
    best = source["checkpoint"]
    # The network, and with it the input normalization, comes from the checkpoint (tiny_vit: mean 0.5),
    # not from the target's backbone choice (resnet152: ImageNet mean; its weights are never needed).
    target = ["experiment=cross_domain", *data, f"init_ckpt={best}", "backbone=resnet152"]

    zero = train(compose([*target, "zero_shot=true"], tmp_path / "zero"))
    assert (zero["source"], zero["backbone"], zero["zero_shot"]) == ("sample", "tiny_vit", True)
    assert zero["test"] == source["test"]  # the source's best checkpoint on the same test pairs

    tuned = train(compose([*target, "zero_shot=false", "budget.epochs=2"], tmp_path / "tuned"))
    assert (tuned["source"], tuned["finetune"], tuned["zero_shot"]) == ("sample", "head", False)
    assert tuned["params"]["trainable"] < tuned["params"]["total"]
    init, after = load_checkpoint(best), load_checkpoint(tuned["checkpoint"])
    assert after["geo_transfer_config"]["trainer"]["max_epochs"] == 2 and after["epoch"] <= 2
    changed = {k for k, v in after["state_dict"].items() if not torch.equal(v, init["state_dict"][k])}
    weights = {k for k in changed if not k.rsplit(".", 1)[-1].startswith(("running_", "num_batches"))}
    assert weights and all(k.startswith("head.") for k in weights)  # backbone and encoder convs fixed
    # ... and so are their BatchNorm statistics (the module keeps fixed parts in eval mode).
    assert changed == weights, sorted(changed - weights)
