"""The recipe of docs/extending.md, "add a backbone that timm knows", followed step by step: one registry entry and a
backbone file of two lines in a config folder of one's own (Hydra's search path), then ``train.py --cfg job
backbone=<it>``, the backbone built, and one training step on ``data=sample``."""

from __future__ import annotations

import runpy
import sys

import pytest
import torch
import yaml
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import OmegaConf

from geo_transfer.models.backbones import BACKBONES, BackboneSpec, backbone_from_config
from geo_transfer.models.module import GeoTransferModule

from conftest import CONF_DIR, FAST_RIGID, ROOT

NAME = "resnet18"
IMAGENET = ([0.485, 0.456, 0.406], [0.229, 0.224, 0.225])  # timm's IMAGENET_DEFAULT_MEAN / _STD


@pytest.fixture
def new_backbone(tmp_path, monkeypatch):
    """Step 1: the registry entry (timm's model name with its pretrained tag, and the family). Step 2: the backbone
    file, in a folder of one's own that Hydra searches (``hydra.searchpath``). Returns that folder."""
    monkeypatch.setitem(BACKBONES, NAME, BackboneSpec(library="timm", model_id="resnet18.a1_in1k", family="cnn"))
    folder = tmp_path / "my_conf"
    (folder / "backbone").mkdir(parents=True)
    (folder / "backbone" / f"{NAME}.yaml").write_text(f"defaults: [_defaults]\nname: {NAME}\n")
    return folder


def _cfg_job(overrides: list[str], capsys) -> dict:
    """``python train.py --cfg job --resolve <overrides>``, run in this process (so it sees the test's entry);
    Hydra's global state is put back as it was, so later compositions in this process are not affected."""
    argv, hydra_cfg = sys.argv, HydraConfig.instance().cfg
    sys.argv = ["train.py", "--cfg", "job", "--resolve", *overrides]
    try:
        runpy.run_path(str(ROOT / "train.py"), run_name="__main__")
    finally:
        sys.argv = argv
        GlobalHydra.instance().clear()
        HydraConfig.instance().cfg = hydra_cfg
    return yaml.safe_load(capsys.readouterr().out)


def test_a_timm_backbone_is_one_entry_and_a_two_line_file(new_backbone, capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("GEO_TRANSFER_ROOT", str(tmp_path))
    assert len((new_backbone / "backbone" / f"{NAME}.yaml").read_text().splitlines()) <= 3
    search = f"hydra.searchpath=[file://{new_backbone}]"
    job = _cfg_job([f"backbone={NAME}", search], capsys)
    reference = _cfg_job(["backbone=resnet152"], capsys)
    # the shared keys from conf/backbone/_defaults.yaml, the input side the registry's 224
    assert job["backbone"] == {**reference["backbone"], "name": NAME}
    assert job["backbone"]["img_size"] == 224 and job["data"]["crop_size"] == 224
    # the normalization from timm's pretrained config of resnet18.a1_in1k, never written by hand
    assert job["data"]["mean"] == pytest.approx(IMAGENET[0]) and job["data"]["std"] == pytest.approx(IMAGENET[1])
    net = backbone_from_config({**job["backbone"], "pretrained": False})  # random init: no weights here
    with torch.no_grad():
        out = net.eval()(torch.randn(2, 3, 224, 224))
    assert tuple(out.map.shape) == (2, 512, 7, 7) and net.num_blocks == 4  # resnet18: 512 x 7 x 7, four stages


def test_the_new_backbone_trains_one_step_on_the_sample_data(new_backbone, tmp_path):
    overrides = [*FAST_RIGID, f"backbone={NAME}", "backbone.pretrained=false", "data.n=4", "data.batch_size=2",
                 f"hydra.searchpath=[file://{new_backbone}]", f"paths.cache_dir={tmp_path / 'cache'}"]
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
    resolved = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("backbone", "encoder", "task", "optim")}
    model = GeoTransferModule(**resolved)
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    loss = model.task.loss(model(batch["img1"], batch["img2"]), batch)["loss"]
    loss.backward()
    optimizer.step()
    assert torch.isfinite(loss)
    moved = [n for n, p in model.named_parameters() if not torch.equal(p, before[n])]
    assert any(n.startswith("encoder.backbone.model.layer4") for n in moved)  # the new backbone itself trains
    assert any(n.startswith("head") for n in moved)
