"""``finetune=lora``: low-rank adapters in a frozen backbone (geo_transfer/models/lora.py).

References: the parameters before and after an optimizer step (which ones moved), the unmerged network's outputs
against the merged one's, and LoRA's definition ``W + (alpha / r) B A`` computed by hand from the adapter tensors.
"""

from __future__ import annotations

import json

import pytest
import torch
from omegaconf import open_dict

from geo_transfer.errors import ConfigError
from geo_transfer.models.backbones import create_backbone, get_spec
from geo_transfer.models.backbones.adapters import _OpenClipViT
from geo_transfer.models.lora import add_lora, default_targets, is_adapter_parameter, merge_lora
from geo_transfer.models.module import GeoTransferModule

from conftest import FAST_RIGID, StopAtStep, compose


def _images(batch: int, size: int = 224, seed: int = 1) -> torch.Tensor:
    return torch.randn(batch, 3, size, size, generator=torch.Generator().manual_seed(seed))


def _small_clip_vit() -> _OpenClipViT:
    """open_clip's own ViT class (q, k, v in one bare ``in_proj_weight``), two blocks of width 32."""
    import open_clip

    clip = open_clip.model.CLIP(
        embed_dim=16, quick_gelu=True,
        vision_cfg=dict(image_size=224, layers=2, width=32, patch_size=32, head_width=16),
        text_cfg=dict(context_length=8, vocab_size=64, width=16, heads=2, layers=1))
    b = _OpenClipViT("clip_vitb32", get_spec("clip_vitb32"), clip.visual, 224)
    b.freeze()
    return b


def _randomize_adapters(backbone, std: float = 0.05) -> None:
    """B starts at zero (the adapted network starts as the pretrained one); give it values to test with."""
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():
        for n, p in backbone.named_parameters():
            if is_adapter_parameter(n):
                p.copy_(torch.randn(p.shape, generator=g) * std)


def test_defaults_per_tower():
    assert default_targets(create_backbone("tiny_vit", pretrained=False)) == ("attn.qkv", "attn.proj")
    assert default_targets(_small_clip_vit()) == ("attn.in_proj_weight", "attn.out_proj")
    assert default_targets(create_backbone("efficientnet_lite0", pretrained=False)) == ("conv_pw", "conv_pwl")


def test_adapters_sit_in_every_block_and_start_as_the_pretrained_network():
    torch.manual_seed(0)
    b = create_backbone("tiny_vit", pretrained=False).eval()
    x = _images(2)
    with torch.no_grad():
        before = b(x).map
    record = add_lora(b, rank=4, alpha=8)
    # tiny_vit: 6 blocks x (qkv 64 -> 192, proj 64 -> 64); A is (r, in), B is (out, r)
    assert record == {"rank": 4, "alpha": 8.0, "dropout": 0.0, "target_modules": ["attn.qkv", "attn.proj"],
                      "adapted": 12, "adapter_params": 6 * (4 * 64 + 192 * 4 + 4 * 64 + 64 * 4)}
    trainable = [n for n, p in b.named_parameters() if p.requires_grad]
    assert trainable and all(is_adapter_parameter(n) for n in trainable)
    assert b.param_counts()["trainable"] == record["adapter_params"]
    with torch.no_grad():
        torch.testing.assert_close(b.eval()(x).map, before, rtol=0, atol=0)  # B = 0


def test_adapter_is_w_plus_scaled_ba():
    b = create_backbone("tiny_vit", pretrained=False).eval()
    add_lora(b, rank=4, alpha=2)
    _randomize_adapters(b)
    layer = b.model.blocks[0].attn.qkv
    a, bb, w = layer.lora_A["default"].weight, layer.lora_B["default"].weight, layer.base_layer.weight
    x = torch.randn(3, 64)
    with torch.no_grad():
        torch.testing.assert_close(layer(x), x @ (w + 2 / 4 * bb @ a).T + layer.base_layer.bias, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("build", [
    lambda: create_backbone("tiny_vit", pretrained=False),
    _small_clip_vit,  # peft's parameter LoRA on in_proj_weight, a module LoRA on out_proj inside it
    lambda: create_backbone("efficientnet_lite0", pretrained=False),  # 1x1 conv LoRA; BatchNorm in eval
], ids=["timm_vit", "open_clip_vit", "efficientnet_lite0"])
def test_merged_adapters_give_the_same_outputs(build):
    torch.manual_seed(0)
    b = build()
    add_lora(b, rank=4, alpha=8)
    _randomize_adapters(b)
    b.eval()
    x = _images(2)
    with torch.no_grad():
        unmerged = b(x).map
        base_only = {n: p.clone() for n, p in b.named_parameters() if not is_adapter_parameter(n)}
        assert merge_lora(b) > 0
        merged = b(x).map
    assert not any(is_adapter_parameter(n) for n, _ in b.named_parameters())  # the library's modules again
    assert ".base_layer." not in " ".join(n for n, _ in b.named_parameters())
    assert len(dict(b.named_parameters())) == len(base_only)
    assert (unmerged - base_only_output(build, base_only, x)).abs().max() > 1e-4  # the adapters did something
    torch.testing.assert_close(merged, unmerged, rtol=1e-4, atol=1e-4 * float(unmerged.abs().max()))


def base_only_output(build, base_params: dict, x: torch.Tensor) -> torch.Tensor:
    """The output of the same network without adapters (its base weights)."""
    torch.manual_seed(0)
    ref = build().eval()
    with torch.no_grad():
        for n, p in ref.named_parameters():
            p.copy_(next(v for k, v in base_params.items() if k.replace(".base_layer", "") == n))
        return ref(x).map


def _module(finetune: str = "lora", **lora) -> GeoTransferModule:
    return GeoTransferModule(
        backbone={"name": "tiny_vit", "pretrained": False}, encoder={"conv_channels": [8, 16]},
        task={"name": "rigid", "head": {"hidden": [16]}}, optim={"lr": 1e-2}, finetune=finetune, lora=lora)


def test_a_training_step_changes_only_adapters_encoder_and_head():
    torch.manual_seed(0)
    model = _module(rank=4).train()
    before = {n: p.detach().clone() for n, p in model.named_parameters()}
    buffers = {n: b.clone() for n, b in model.encoder.backbone.named_buffers()}
    opt = model.configure_optimizers()
    for _ in range(2):  # B moves at the first step, A (whose gradient is 0 while B = 0) from the second
        img1, img2 = _images(2, seed=1), _images(2, seed=2)
        loss = model(img1, img2).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    changed = {n for n, p in model.named_parameters() if not torch.equal(p, before[n])}
    in_backbone = {n for n in changed if n.startswith("encoder.backbone.")}
    assert in_backbone and all(is_adapter_parameter(n) for n in in_backbone)
    assert {n for n in before if is_adapter_parameter(n)} == in_backbone  # every adapter trained
    assert {n for n in changed - in_backbone} == {n for n in before if not n.startswith("encoder.backbone.")}
    assert all(torch.equal(b, buffers[n]) for n, b in model.encoder.backbone.named_buffers())


def test_settings_are_checked():
    with pytest.raises(ConfigError, match="lora.rank=0"):
        _module(rank=0)
    with pytest.raises(ConfigError, match="'attn.nothing' matches no module"):
        _module(target_modules=["attn.nothing"])
    with pytest.raises(ConfigError, match="matches .*norm1 .*LayerNorm"):
        _module(target_modules=["norm1"])
    with pytest.raises(ConfigError, match="freeze_blocks=2 and backbone.frozen=False must be 0 and false"):
        GeoTransferModule(backbone={"name": "tiny_vit", "pretrained": False, "freeze_blocks": 2}, encoder={},
                          task={"name": "rigid"}, optim={}, finetune="lora", lora={})


def test_a_cnn_keeps_its_batchnorm_statistics():
    model = GeoTransferModule(backbone={"name": "tiny_resnet", "pretrained": False}, encoder={"conv_channels": [8, 16]},
                              task={"name": "rigid", "head": {"hidden": [16]}}, optim={}, finetune="lora",
                              lora={"rank": 2}).train()
    stats = {n: b.clone() for n, b in model.backbone.named_buffers() if "running_mean" in n}
    model(_images(2, seed=1), _images(2, seed=2))
    assert stats and all(torch.equal(b, stats[n]) for n, b in model.backbone.named_buffers() if n in stats)


LORA_RUN = [*FAST_RIGID, "backbone=tiny_vit", "finetune=lora", "lora.rank=4", "lora.alpha=16",
            "encoder.conv_channels=[16,32]", "task.head.hidden=[32,32]", "panel_pairs=0", "data.n=4",
            "data.batch_size=2", "trainer.max_steps=8", "trainer.val_check_interval=4", "+trainer.limit_val_batches=1",
            "+trainer.limit_test_batches=2",
            "test.baselines=false"]


def test_metrics_record_the_adapters_and_evaluate_rebuilds_the_checkpoint(tmp_path):
    from geo_transfer.run.training import evaluate, train

    m = train(compose(LORA_RUN, tmp_path))
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["finetune"] == "lora" and on_disk["lora"] == m["lora"]
    assert m["lora"]["rank"] == 4 and m["lora"]["alpha"] == 16 and m["lora"]["target_modules"] == ["attn.qkv", "attn.proj"]
    from geo_transfer.run.training import build_module

    model = build_module(compose(LORA_RUN, tmp_path / "again"))  # the same network
    head_and_encoder = sum(p.numel() for n, p in model.named_parameters() if not n.startswith("encoder.backbone."))
    assert m["lora"]["adapter_params"] == 6 * (4 * 64 + 192 * 4 + 4 * 64 + 64 * 4)
    assert m["params"]["trainable"] == m["lora"]["adapter_params"] + head_and_encoder < m["params"]["total"]
    ckpt = m["checkpoint"]
    state = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
    assert any(".lora_B." in k for k in state)
    e = evaluate(compose(["logger=none", "trainer=cpu", f"ckpt_path={ckpt}", "+trainer.limit_test_batches=2"],
                         tmp_path / "eval", config_name="eval"),
                 overrides=[f"ckpt_path={ckpt}"])
    assert e["finetune"] == "lora" and e["lora"] == m["lora"]
    assert e["test"] == pytest.approx(m["test"], rel=1e-6)


@pytest.mark.slow  # three LoRA runs; the fast suite keeps one (above), and tests/test_last_checkpoint.py resumes a plain run
def test_resume_is_bit_identical(tmp_path, monkeypatch, caplog):
    import logging

    from geo_transfer.run.training import train

    whole = train(compose(LORA_RUN, tmp_path / "whole"))
    cfg = compose(LORA_RUN, tmp_path / "stopped")
    with open_dict(cfg):
        cfg.callbacks.stop = {"_target_": "conftest.StopAtStep", "step": 6}
    with pytest.raises(RuntimeError, match="interrupted after step 6"):
        train(cfg)
    monkeypatch.setattr(StopAtStep, "armed", False)
    with caplog.at_level(logging.INFO, logger="geo_transfer"):
        resumed = train(cfg)
    assert f"resuming from {tmp_path / 'stopped' / 'run' / 'checkpoints' / 'last.ckpt'}" in caplog.text
    assert resumed["test"] == whole["test"]  # exactly: the same steps on the same batches from the same state


def test_a_cross_domain_run_starts_from_the_function_its_source_computed(tmp_path):
    """``init_ckpt`` from a LoRA run into a run without adapters, and into one with new adapters, and from a run
    without adapters into a LoRA run: tested zero-shot on the same pairs, each gives its source's test numbers
    (the adapters folded into the weights give the same outputs; new adapters start at B = 0)."""
    from geo_transfer.run.training import train

    lora_source = train(compose(LORA_RUN, tmp_path / "lora"))
    plain_run = [o for o in LORA_RUN if not o.startswith(("finetune=", "lora."))]
    plain_source = train(compose(plain_run, tmp_path / "plain"))
    for source, target, name in [(lora_source, ["finetune=head"], "lora_to_head"),
                                 (lora_source, ["finetune=lora", "lora.rank=2"], "lora_to_lora"),
                                 (plain_source, ["finetune=lora"], "plain_to_lora")]:
        zero_shot = train(compose([*plain_run, *target, f"init_ckpt={source['checkpoint']}", "+zero_shot=true"],
                                  tmp_path / name))
        assert zero_shot["test"] == pytest.approx(source["test"], rel=1e-4, abs=1e-6), name


def test_an_init_ckpt_of_another_network_is_refused_with_the_tensors_that_differ():
    from geo_transfer.models.lora import load_plain_state

    model = torch.nn.Sequential(torch.nn.Linear(4, 3))
    with pytest.raises(ConfigError, match=r"x.ckpt: its network differs.*1 tensors missing \(0.bias\)"):
        load_plain_state(model, {"0.weight": torch.zeros(3, 4)}, "x.ckpt")
    with pytest.raises(ConfigError, match=r"x.ckpt: 0.weight has shape \(3, 5\), this run's network \(3, 4\)"):
        load_plain_state(model, {"0.weight": torch.zeros(3, 5), "0.bias": torch.zeros(3)}, "x.ckpt")
    with pytest.raises(ConfigError, match="holds LoRA adapters"):
        load_plain_state(model, {"0.lora_A.default.weight": torch.zeros(1, 4)}, "x.ckpt")
