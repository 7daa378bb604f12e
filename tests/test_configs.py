"""Config composition: every backbone with every task, the task's default data, experiment configs."""

from pathlib import Path

import pytest
from hydra.utils import get_class
from omegaconf import OmegaConf

from geo_transfer.data.sample.planar_datamodule import PlanarDataModule
from geo_transfer.data.sample.sample_datamodule import SampleDataModule
from geo_transfer.models.backbones import BACKBONES as REGISTRY

from conftest import CONF_DIR, compose

BACKBONES = sorted(p.stem for p in (CONF_DIR / "backbone").glob("*.yaml") if not p.stem.startswith("_"))
DATA = sorted(p.stem for p in (CONF_DIR / "data").glob("*.yaml") if not p.stem.startswith("_"))  # _*: shared blocks
EXPERIMENTS = sorted(p.stem for p in (CONF_DIR / "experiment").glob("*.yaml"))


def test_all_paper_backbones_have_configs():
    paper = {"resnet152", "efficientnetv2_m", "clip_rn101", "clip_rn50x4", "clip_vitb32", "clip_vitb16", "dino_vitb16"}
    assert paper | {"tiny_vit", "tiny_resnet"} <= set(BACKBONES)


@pytest.mark.parametrize("task", ["rigid", "fmatrix"])
@pytest.mark.parametrize("backbone", BACKBONES)
def test_compose_every_backbone_and_task(backbone, task, tmp_path):
    cfg = compose([f"backbone={backbone}", f"task={task}"], tmp_path)
    OmegaConf.resolve(cfg)  # every interpolation resolves
    assert cfg.backbone.name == backbone and cfg.task.name == task
    get_class(cfg.data._target_)  # the data module class exists
    expected_data = {"rigid": "imagenette", "fmatrix": "kitti"}[task]
    assert Path(cfg.data._target_.split(".")[-2]).name.startswith(expected_data)


@pytest.mark.parametrize("data", DATA)
@pytest.mark.parametrize("backbone", BACKBONES)
def test_data_normalization_is_the_registry_entry(backbone, data, tmp_path):
    """Every data config gets the backbone's mean/std from the registry, value for value."""
    task = "fmatrix" if data in ("kitti", "flyingthings") else "rigid"
    cfg = compose([f"backbone={backbone}", f"data={data}", f"task={task}"], tmp_path)
    resolved = OmegaConf.to_container(cfg.data, resolve=True)
    assert tuple(resolved["mean"]) == REGISTRY[backbone].mean and tuple(resolved["std"]) == REGISTRY[backbone].std


def test_cross_domain_data_normalization_follows_the_source_network(tmp_path):
    from geo_transfer.run.stored_config import adopt_source_model

    source = OmegaConf.to_container(compose(["task=fmatrix", "backbone=clip_vitb32"], tmp_path), resolve=True)
    cfg = compose(["experiment=cross_domain", "backbone=tiny_resnet", "init_ckpt=x.ckpt"], tmp_path)
    assert tuple(cfg.data.mean) == REGISTRY["tiny_resnet"].mean != REGISTRY["clip_vitb32"].mean
    adopt_source_model(cfg, source)
    assert tuple(cfg.data.mean) == REGISTRY["clip_vitb32"].mean and tuple(cfg.data.std) == REGISTRY["clip_vitb32"].std


def test_records_that_still_hold_registry_facts_match_the_same_config(tmp_path):
    """A run directory recorded when the backbone YAMLs restated the registry is the same config, not another."""
    from geo_transfer.run.resume import config_differences

    new = OmegaConf.to_container(compose(["backbone=clip_vitb32"], tmp_path), resolve=True)
    spec = REGISTRY["clip_vitb32"]
    old = {**new, "backbone": {**new["backbone"], "family": spec.family, "mean": list(spec.mean), "std": list(spec.std),
                               "img_size": 224}}
    assert config_differences(old, new) == []
    assert config_differences({**old, "backbone": {**old["backbone"], "img_size": 384}}, new) == [
        "backbone.img_size: 384 -> 224"]


def test_command_line_data_wins_over_the_task_default(tmp_path):
    cfg = compose(["task=fmatrix", "data=sample"], tmp_path)
    assert get_class(cfg.data._target_) is PlanarDataModule  # data=sample follows the task


@pytest.mark.parametrize("task, module", [("rigid", SampleDataModule), ("fmatrix", PlanarDataModule)])
def test_sample_data_builds_the_data_module_of_the_task(task, module, tmp_path):
    from hydra.utils import instantiate

    cfg = compose([f"task={task}", "data=sample"], tmp_path)
    dm = instantiate(cfg.data)  # constructors only store and check their arguments
    assert type(dm) is module and dm.name == "sample"
    assert dm.groups["test"] == list(cfg.data.test_photos)
    # the module is picked when the config is resolved, so a task taken over later (evaluate.py: the
    # checkpoint's) still gets its own data module
    cfg.task = compose(["task=rigid" if task == "fmatrix" else "task=fmatrix"], tmp_path).task
    assert get_class(cfg.data._target_) is ({SampleDataModule, PlanarDataModule} - {module}).pop()


def test_paper_numbers_are_the_defaults(tmp_path):
    cfg = compose([], tmp_path)
    assert (cfg.task.max_angle_deg, cfg.task.max_shift_px, cfg.task.loss.alpha) == (30, 32, 10.0)
    assert list(cfg.task.head.hidden) == [512, 1024]
    assert (cfg.encoder.inputs, cfg.encoder.features, list(cfg.encoder.conv_channels)) == ("both", "conv", [256, 512])
    assert (cfg.data.image_size, cfg.data.crop_size, cfg.optim.lr) == (256, 224, 1e-4)
    f = compose(["task=fmatrix"], tmp_path)
    assert (f.task.loss.alpha, list(f.task.head.hidden)) == (1.0, [1024, 512])
    # the paper's head and loss (f_head=paper); f_head=orthonormal is the named head that learns geometry
    assert (f.task.head.parametrization, f.task.head.frame) == ("authors", "pixel")
    assert (f.task.loss.beta, f.task.loss.frame, f.task.loss.sign) == (10.0, "pixel", "fixed")
    o = compose(["task=fmatrix", "f_head=orthonormal"], tmp_path)
    assert (o.task.head.parametrization, o.task.head.frame) == ("orthonormal", "normalized")
    assert (o.task.loss.beta, o.task.loss.frame, o.task.loss.sign) == (0.0, "normalized", "align")


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_experiments_compose(experiment, tmp_path):
    cfg = compose([f"experiment={experiment}"], tmp_path)
    OmegaConf.resolve(cfg)
