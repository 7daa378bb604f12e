"""Tests of the backbone registry and factory.

References are computed independently of the factory: timm's own ``forward_features`` / ``forward_intermediates``,
open_clip's own tower forward (``output_tokens``), token-by-token indexing instead of reshapes, and hand-derived
shapes and parameter sums. Weight files go through the real library loaders.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import re
import socket
import time
from pathlib import Path

import open_clip
import pytest
import timm
import torch
from omegaconf import OmegaConf
from safetensors.torch import save_file

from geo_transfer.models.backbones import (
    BACKBONES,
    PAPER_BACKBONES,
    Backbone,
    BackboneSpec,
    WeightsMismatchError,
    WeightsNotFoundError,
    create_backbone,
    download_weights,
    input_size,
    libraries,
    spec_value,
    weights,
    weights_source,
)
from geo_transfer.models.backbones.__main__ import main
from geo_transfer.models.backbones.packaged import PACKAGED_WEIGHTS

CONF_BACKBONE = Path(__file__).resolve().parents[1] / "conf" / "backbone"

# (D, h, w) at 224 and the number of freeze units, from the architectures' definitions.
PAPER_SHAPES = {
    "resnet152": ((2048, 7, 7), 4),
    "efficientnetv2_m": ((1280, 7, 7), 7),
    "clip_rn101": ((2048, 7, 7), 4),
    "clip_rn50x4": ((2560, 7, 7), 4),
    "clip_vitb32": ((768, 7, 7), 12),
    "clip_vitb16": ((768, 14, 14), 12),
    "dino_vitb16": ((768, 14, 14), 12),
}

# Tiny open_clip architectures: the same code paths as the CLIP backbones at a fraction of the size.
_TINY_TEXT = {"context_length": 8, "vocab_size": 64, "width": 16, "heads": 2, "layers": 1}
TINY_CLIP_CONFIGS = {
    "geo-transfer-test-clip-vit": {
        "embed_dim": 16, "quick_gelu": True, "text_cfg": _TINY_TEXT,
        "vision_cfg": {"image_size": 32, "patch_size": 8, "width": 32, "layers": 3, "head_width": 16,
                       "mlp_ratio": 2.0},
    },
    "geo-transfer-test-clip-rn": {
        "embed_dim": 16, "quick_gelu": True, "text_cfg": _TINY_TEXT,
        "vision_cfg": {"image_size": 64, "layers": [1, 1, 1, 1], "width": 8, "head_width": 32},
    },
}


def _seed_all(seed: int = 0) -> None:
    torch.manual_seed(seed)


def _images(batch: int, size: int, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, 3, size, size, generator=g)


def _tokens_to_map(tokens: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Patch tokens (B, h*w, D) in row-major order to (B, D, h, w), one position at a time."""
    out = torch.empty(tokens.shape[0], tokens.shape[2], h, w, dtype=tokens.dtype)
    for i in range(h):
        for j in range(w):
            out[:, :, i, j] = tokens[:, i * w + j]
    return out


def _differs(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Whether two feature maps differ by more than 10% of their magnitude (another set of weights)."""
    return bool((a - b).abs().max() > 0.1 * b.abs().max())


def _save(model: torch.nn.Module, path: Path) -> Path:
    save_file({k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}, str(path))
    return path


@pytest.fixture(scope="module")
def tiny_clip_archs(tmp_path_factory) -> dict[str, str]:
    """Register the tiny open_clip architectures with open_clip's own config registry."""
    cfg_dir = tmp_path_factory.mktemp("open_clip_configs")
    for arch, cfg in TINY_CLIP_CONFIGS.items():
        (cfg_dir / f"{arch}.json").write_text(json.dumps(cfg))
    open_clip.add_model_config(cfg_dir)
    return {"vit": "geo-transfer-test-clip-vit", "cnn": "geo-transfer-test-clip-rn"}


@pytest.fixture
def clip_entry(tiny_clip_archs, monkeypatch):
    """Add a test-only open_clip registry entry for a family and return its name."""

    def add(family: str) -> str:
        name = f"test_clip_{family}"
        # an architecture open_clip has no pretrained config for: the entry gives its normalization
        monkeypatch.setitem(BACKBONES, name, BackboneSpec(
            library="open_clip", model_id=tiny_clip_archs[family], family=family, pretrained_tag="openai",
            normalization=(tuple(open_clip.OPENAI_DATASET_MEAN), tuple(open_clip.OPENAI_DATASET_STD))))
        return name

    return add


# ---------------------------------------------------------------- shapes and feature maps


@pytest.mark.parametrize("name, shape, has_cls, num_blocks", [
    ("tiny_vit", (64, 14, 14), True, 6),   # width 64, 224 / patch 16 = 14, depth 6
    ("tiny_resnet", (96, 7, 7), False, 4),  # last stage 96 channels, 224 / 32 = 7, 4 stages
])
def test_tiny_output_shapes(name, shape, has_cls, num_blocks):
    b = create_backbone(name, pretrained=False)
    out = b(_images(3, 224))
    assert tuple(out.map.shape) == (3, *shape)
    assert (b.out_channels, *b.grid_size) == shape
    assert b.has_cls is has_cls and b.num_blocks == num_blocks and b.img_size == 224
    assert b.family == BACKBONES[name].family
    if has_cls:
        assert tuple(out.cls.shape) == (3, shape[0])
    else:
        assert out.cls is None


def test_timm_vit_map_is_library_tokens_without_cls():
    _seed_all()
    b = create_backbone("tiny_vit", pretrained=False).eval()
    x = _images(2, 224)
    with torch.no_grad():
        out = b(x)
        tokens = b.model.forward_features(x)  # (B, 1 + 196, 64), final norm applied
        timm_map = b.model.forward_intermediates(x, indices=1, norm=True, output_fmt="NCHW",
                                                 intermediates_only=True)[0]
    assert b.model.num_prefix_tokens == 1
    torch.testing.assert_close(out.map, _tokens_to_map(tokens[:, 1:], 14, 14), rtol=0, atol=0)
    torch.testing.assert_close(out.cls, tokens[:, 0], rtol=0, atol=0)
    torch.testing.assert_close(out.map, timm_map, rtol=1e-5, atol=1e-5)


def test_timm_cnn_map_is_forward_features():
    b = create_backbone("tiny_resnet", pretrained=False).eval()
    x = _images(2, 224)
    with torch.no_grad():
        m = b.model
        ref = m.layer4(m.layer3(m.layer2(m.layer1(m.maxpool(m.act1(m.bn1(m.conv1(x))))))))
        torch.testing.assert_close(b(x).map, ref, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["tiny_vit", "tiny_resnet"])
def test_pair_batch_equals_separate_batches(name):
    """The pair is fed as one concatenated batch; in eval mode that must not mix the two image sets."""
    b = create_backbone(name, pretrained=False).eval()
    x1, x2 = _images(2, 224, seed=1), _images(2, 224, seed=2)
    with torch.no_grad():
        joint = b(torch.cat([x1, x2]))
        torch.testing.assert_close(joint.map[:2], b(x1).map, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(joint.map[2:], b(x2).map, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["tiny_vit", "tiny_resnet"])
def test_every_parameter_gets_a_gradient(name):
    """DDP without find_unused_parameters needs every parameter in the graph of the feature map."""
    b = create_backbone(name, pretrained=False)
    b(_images(2, 224)).map.square().mean().backward()
    unused = [n for n, p in b.named_parameters() if p.grad is None]
    assert not unused


def test_wrong_input_shape_raises():
    b = create_backbone("tiny_resnet", pretrained=False)
    with pytest.raises(ValueError, match=r"\(B, 3, 224, 224\)"):
        b(_images(1, 192))


def test_img_size_must_be_multiple_of_stride():
    with pytest.raises(ValueError, match="multiple of its stride 16"):
        create_backbone("tiny_vit", pretrained=False, img_size=200)
    b = create_backbone("tiny_vit", pretrained=False, img_size=160)
    assert b.grid_size == (10, 10) and tuple(b(_images(1, 160)).map.shape) == (1, 64, 10, 10)


# ---------------------------------------------------------------- freezing


def _n(params) -> int:
    return sum(p.numel() for p in params)


def test_freeze_counts_vit():
    b = create_backbone("tiny_vit", pretrained=False)
    total = _n(b.parameters())
    assert b.param_counts() == {"backbone": b.paper_params, "in_use": total, "trainable": total}

    b = create_backbone("tiny_vit", pretrained=False, freeze_blocks=2, freeze_stem=True)
    m = b.model
    stem = _n(m.patch_embed.parameters()) + m.cls_token.numel() + m.pos_embed.numel()
    first_two = _n(m.blocks[0].parameters()) + _n(m.blocks[1].parameters())
    assert b.param_counts()["trainable"] == total - stem - first_two
    assert not m.blocks[1].attn.qkv.weight.requires_grad and m.blocks[2].attn.qkv.weight.requires_grad
    assert m.norm.weight.requires_grad

    # the authors' semantics (default): only the first k blocks freeze; embeddings stay trainable
    b = create_backbone("tiny_vit", pretrained=False, freeze_blocks=2)
    m = b.model
    assert b.param_counts()["trainable"] == total - first_two
    assert m.patch_embed.proj.weight.requires_grad and m.pos_embed.requires_grad and m.cls_token.requires_grad
    assert not m.blocks[0].attn.qkv.weight.requires_grad and m.blocks[2].attn.qkv.weight.requires_grad
    # every block frozen: the stem freezes too, the fully frozen network (the end point of the freezing study)
    assert (create_backbone("tiny_vit", pretrained=False, freeze_blocks=6).param_counts()["trainable"]
            == create_backbone("tiny_vit", pretrained=False, frozen=True).param_counts()["trainable"])

    for kwargs in ({"freeze_blocks": 6, "freeze_stem": True}, {"frozen": True}):
        b = create_backbone("tiny_vit", pretrained=False, **kwargs)
        assert b.param_counts()["trainable"] == 0


def test_freeze_counts_cnn_and_batchnorm_stays_eval():
    b = create_backbone("tiny_resnet", pretrained=False, freeze_blocks=1, freeze_stem=True)
    m = b.model
    frozen = _n(m.conv1.parameters()) + _n(m.bn1.parameters()) + _n(m.layer1.parameters())
    assert b.param_counts()["trainable"] == _n(b.parameters()) - frozen

    b.train()
    assert b.training and not m.bn1.training and not m.layer1.training
    assert all(not mod.training for mod in m.layer1.modules())
    assert m.layer2.training and m.layer4[0].bn1.training

    running = m.layer1[0].bn1.running_mean.clone()
    trainable_running = m.layer2[0].bn1.running_mean.clone()
    out = b(_images(4, 224))
    assert torch.equal(m.layer1[0].bn1.running_mean, running)
    assert not torch.equal(m.layer2[0].bn1.running_mean, trainable_running)

    out.map.mean().backward()
    assert m.layer1[0].conv1.weight.grad is None and m.layer2[0].conv1.weight.grad is not None


def test_frozen_backbone_is_fully_eval_in_train_mode():
    b = create_backbone("tiny_resnet", pretrained=False, frozen=True).train()
    assert all(not mod.training for mod in b.modules())
    stats = {k: v.clone() for k, v in b.state_dict().items() if "running" in k}
    b(_images(4, 224))
    assert all(torch.equal(b.state_dict()[k], v) for k, v in stats.items())
    # refreezing replaces the previous setting
    b.freeze(0)
    b.train()
    assert b.param_counts()["trainable"] == _n(b.parameters()) and b.model.bn1.training


@pytest.mark.parametrize("name, k", [("tiny_vit", -1), ("tiny_vit", 7), ("tiny_resnet", 5)])
def test_freeze_blocks_out_of_range(name, k):
    n = {"tiny_vit": 6, "tiny_resnet": 4}[name]
    with pytest.raises(ValueError, match=rf"freeze_blocks={k}.*\[0, {n}\]"):
        create_backbone(name, pretrained=False, freeze_blocks=k)


# ---------------------------------------------------------------- weight files (timm)


@pytest.mark.parametrize("name", ["tiny_vit", "tiny_resnet"])
def test_timm_weight_file_round_trip(name, tmp_path):
    spec = BACKBONES[name]
    _seed_all(123)
    kwargs = {"img_size": 224} if spec.family == "vit" else {}
    saved = timm.create_model(spec.model_id, **kwargs).eval()
    path = _save(saved, tmp_path / "w.safetensors")
    x = _images(2, 224)

    loaded = create_backbone(name, pretrained=True, weights=path).eval()
    fresh = create_backbone(name, pretrained=False).eval()
    from_dir = create_backbone(name, pretrained=True, weights_dir=_save(saved, tmp_path / f"{name}.safetensors").parent)
    with torch.no_grad():
        ref = saved.forward_features(x)
        if spec.family == "vit":
            ref = _tokens_to_map(ref[:, 1:], 14, 14)
        out = loaded(x).map
        torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(from_dir.eval()(x).map, ref, rtol=1e-5, atol=1e-5)
        assert _differs(fresh(x).map, out)


def test_timm_torch_file_loads_and_pickles_are_refused(tmp_path):
    _seed_all(5)
    saved = timm.create_model("test_resnet.r160_in1k").eval()
    good = tmp_path / "good.pth"
    torch.save(saved.state_dict(), good)
    x = _images(1, 224)
    with torch.no_grad():
        torch.testing.assert_close(create_backbone("tiny_resnet", weights=good).eval()(x).map,
                                   saved.forward_features(x), rtol=1e-5, atol=1e-5)
    evil = tmp_path / "evil.pth"
    torch.save({"state_dict": saved.state_dict(), "obj": Path("anything")}, evil)
    with pytest.raises(Exception, match="(?i)weights_only|unpickl|unsupported global"):
        create_backbone("tiny_resnet", weights=evil)


def test_weight_file_of_another_model_is_rejected(tmp_path):
    path = _save(timm.create_model("test_resnet.r160_in1k"), tmp_path / "resnet.safetensors")
    with pytest.raises(WeightsMismatchError, match=rf"weight file {re.escape(str(path))} does not hold the weights "
                                                   r"of backbone 'tiny_vit' .*(?i:missing key|unexpected key)"):
        create_backbone("tiny_vit", weights=path)


# ---------------------------------------------------------------- weight files (open_clip)


def _clip_vit_reference(visual: torch.nn.Module, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """open_clip's own tower forward: (pooled @ proj, patch tokens after ln_post)."""
    v = copy.deepcopy(visual)
    v.output_tokens = True
    return v(x)


def _clip_round_trip(name: str, size: int, path: Path, seed: int, **kwargs):
    """Save a random open_clip model, reload it through the factory; also build a fresh random backbone.

    Returns:
        (saved CLIP model, loaded backbone, fresh backbone, images (2, 3, size, size)), all in eval mode.
    """
    _seed_all(seed)
    saved = open_clip.create_model(BACKBONES[name].model_id).eval()
    _save(saved, path)
    b = create_backbone(name, weights=path, img_size=size, **kwargs).eval()
    fresh = create_backbone(name, pretrained=False, img_size=size, **kwargs).eval()
    return saved, b, fresh, _images(2, size)


def test_open_clip_vit_round_trip(clip_entry, tmp_path):
    name = clip_entry("vit")
    saved, b, fresh, x = _clip_round_trip(name, 32, tmp_path / "clip.safetensors", seed=7, ln_post=True)
    assert (b.out_channels, *b.grid_size, b.num_blocks) == (32, 4, 4, 3)
    with torch.no_grad():
        pooled, tokens = _clip_vit_reference(saved.visual, x)
        out = b(x)
        torch.testing.assert_close(out.map, _tokens_to_map(tokens, 4, 4), rtol=1e-5, atol=1e-5)
        # the CLS token is what CLIP projects into its embedding
        torch.testing.assert_close(out.cls @ saved.visual.proj, pooled, rtol=1e-5, atol=1e-5)
        assert _differs(fresh(x).map, out.map)
    assert b.model.proj is None
    assert b.paper_params == sum(p.numel() for p in saved.visual.parameters())
    assert b.param_counts()["in_use"] == b.paper_params - saved.visual.proj.numel()
    # only the image tower is kept
    assert {n.removeprefix("model.") for n, _ in b.named_parameters()} <= set(saved.visual.state_dict())

    # default (the authors'): tokens before ln_post, which is dropped; ln_post of them gives open_clip's tokens
    pre = create_backbone(name, weights=tmp_path / "clip.safetensors", img_size=32).eval()
    with torch.no_grad():
        out = pre(x)
        ln = saved.visual.ln_post
        torch.testing.assert_close(ln(out.map.flatten(2).mT), tokens, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(ln(out.cls) @ saved.visual.proj, pooled, rtol=1e-5, atol=1e-5)
        assert _differs(out.map, b(x).map)
    assert pre.param_counts()["in_use"] == b.param_counts()["in_use"] - _n(saved.visual.ln_post.parameters())
    with pytest.raises(ValueError, match="ln_post=true applies to CLIP ViTs only"):
        create_backbone("tiny_vit", pretrained=False, ln_post=True)


def test_open_clip_refuses_pickled_objects(clip_entry, tmp_path):
    name = clip_entry("vit")
    evil = tmp_path / "evil.pt"
    torch.save({"state_dict": open_clip.create_model(BACKBONES[name].model_id).state_dict(),
                "obj": Path("anything")}, evil)
    with pytest.raises(Exception, match="(?i)weights_only|unpickl|unsupported global"):
        create_backbone(name, weights=evil, img_size=32)


def test_open_clip_vit_other_img_size_resamples_positions(clip_entry, tmp_path):
    name = clip_entry("vit")
    path = _save(open_clip.create_model(BACKBONES[name].model_id), tmp_path / "clip.safetensors")
    b = create_backbone(name, weights=path, img_size=48)
    assert tuple(b(_images(1, 48)).map.shape) == (1, 32, 6, 6)


def test_open_clip_resnet_round_trip_map_is_attnpool_input(clip_entry, tmp_path):
    name = clip_entry("cnn")
    path = tmp_path / "clip_rn.safetensors"
    saved, b, fresh, x = _clip_round_trip(name, 64, path, seed=11)
    assert (b.out_channels, *b.grid_size, b.num_blocks) == (256, 2, 2, 4)  # width 8 * 32, 64 / 32
    with torch.no_grad():
        out = b(x)
        assert out.cls is None
        torch.testing.assert_close(saved.visual.attnpool(out.map), saved.visual(x), rtol=1e-5, atol=1e-5)
        assert _differs(fresh(x).map, out.map)
    assert b.model.attnpool is None
    attnpool = sum(p.numel() for p in saved.visual.attnpool.parameters())
    assert b.param_counts()["in_use"] == b.paper_params - attnpool

    # a size other than the native one (like RN50x4 at 224) still loads the native checkpoint strictly
    b96 = create_backbone(name, weights=path, img_size=96)
    assert tuple(b96(_images(1, 96)).map.shape) == (1, 256, 3, 3)


@pytest.mark.parametrize("family", ["vit", "cnn"])
def test_open_clip_gradients_and_freezing(clip_entry, family):
    name = clip_entry(family)
    size = 32 if family == "vit" else 64
    b = create_backbone(name, pretrained=False, img_size=size)
    b(_images(2, size)).map.mean().backward()
    assert not [n for n, p in b.named_parameters() if p.grad is None]

    b = create_backbone(name, pretrained=False, img_size=size, freeze_blocks=1, freeze_stem=True)
    v = b.model
    if family == "vit":
        frozen = (_n(v.conv1.parameters()) + v.class_embedding.numel() + v.positional_embedding.numel()
                  + _n(v.ln_pre.parameters()) + _n(v.transformer.resblocks[0].parameters()))
    else:
        frozen = sum(_n(getattr(v, m).parameters()) for m in ("conv1", "bn1", "conv2", "bn2", "conv3", "bn3",
                                                             "layer1"))
        b.train()
        assert not v.bn3.training and not v.layer1.training and v.layer2.training
    assert b.param_counts()["trainable"] == _n(b.parameters()) - frozen
    assert create_backbone(name, pretrained=False, img_size=size, freeze_blocks=b.num_blocks, freeze_stem=True
                           ).param_counts()["trainable"] == 0
    # the authors' semantics (default): the stem stays trainable
    b = create_backbone(name, pretrained=False, img_size=size, freeze_blocks=1)
    v = b.model
    first = _n((v.transformer.resblocks[0] if family == "vit" else v.layer1).parameters())
    assert b.param_counts()["trainable"] == _n(b.parameters()) - first
    assert v.conv1.weight.requires_grad


# ---------------------------------------------------------------- missing weights, bad arguments


@pytest.mark.parametrize("name", ["tiny_vit", *PAPER_BACKBONES])
def test_offline_missing_weights_raise_at_once(name, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    start = time.monotonic()
    with pytest.raises(WeightsNotFoundError) as err:
        create_backbone(name, pretrained=True, weights_dir=tmp_path)
    assert time.monotonic() - start < 3.0
    msg = str(err.value)
    assert str(tmp_path / f"{name}.safetensors") in msg and "make weights" in msg and name in msg
    assert f"download --dir {tmp_path} {name}" in msg


def test_missing_file_online_is_downloaded_then_read_through_the_loader(tmp_path, monkeypatch):
    """With the hub reachable, the library's download is saved into weights_dir and loaded from there."""
    _seed_all(9)
    hub_model = timm.create_model("test_resnet.r160_in1k").eval()
    real_library_model = libraries.library_model
    calls = []

    def library_model(spec, weights, img_size):
        calls.append(weights)
        return copy.deepcopy(hub_model) if weights == "hub" else real_library_model(spec, weights, img_size)

    monkeypatch.setattr(weights, "_hub_reachable", lambda: True)
    monkeypatch.setattr(libraries, "library_model", library_model)
    b = create_backbone("tiny_resnet", weights_dir=tmp_path / "w").eval()
    assert calls == ["hub", tmp_path / "w" / "tiny_resnet.safetensors"]
    x = _images(2, 224)
    with torch.no_grad():
        torch.testing.assert_close(b(x).map, hub_model.forward_features(x), rtol=1e-5, atol=1e-5)


def test_unreachable_hub_without_offline_flag(tmp_path, monkeypatch):
    with socket.socket() as s:  # a loopback port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.setenv("HF_ENDPOINT", f"http://127.0.0.1:{port}")
    assert weights._hub_reachable() is False
    with pytest.raises(WeightsNotFoundError, match="make weights"):
        create_backbone("tiny_resnet", weights_dir=tmp_path)


def test_hub_probe_sees_a_listening_endpoint(monkeypatch):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
        monkeypatch.setenv("HF_ENDPOINT", f"http://127.0.0.1:{s.getsockname()[1]}")
        assert weights._hub_reachable() is True
        monkeypatch.setenv("HF_HUB_OFFLINE", "1")
        assert weights._hub_reachable() is False


def test_missing_explicit_weights_file(tmp_path):
    path = tmp_path / "nope.safetensors"
    with pytest.raises(WeightsNotFoundError, match=str(path)):
        create_backbone("tiny_vit", weights=path)


def test_weights_with_pretrained_false_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="pretrained=False"):
        create_backbone("tiny_vit", pretrained=False, weights=tmp_path / "w.safetensors")


def test_unknown_name_lists_choices():
    with pytest.raises(ValueError) as err:
        create_backbone("resnet9000", pretrained=False)
    assert "resnet9000" in str(err.value)
    assert all(name in str(err.value) for name in BACKBONES)


def test_download_keeps_present_files_and_refuses_offline(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    present = _save(timm.create_model("test_vit.r160_in1k"), tmp_path / "tiny_vit.safetensors")
    assert download_weights(["tiny_vit"], tmp_path) == [present]
    with pytest.raises(ConnectionError, match="tiny_resnet"):
        download_weights(["tiny_vit", "tiny_resnet"], tmp_path)
    with pytest.raises(ValueError, match="dino_vitb16"):
        download_weights(["bogus"], tmp_path)


def test_cli(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    assert main(["list", "--dir", str(tmp_path)]) == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in BACKBONES) and "hf-hub:timm/vit_base_patch16_224.dino" in listing
    # the project's errors: one `error:` line, exit 2 (errors.run_command)
    assert main(["download", "--dir", str(tmp_path), "clip_vitb32"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "unreachable" in err and len(err.strip().splitlines()) == 1
    assert main(["download", "bogus"]) == 2
    assert "resnet152" in capsys.readouterr().err
    assert main(["list", "--tag", "tiny"]) == 0
    rows = [line.split()[0] for line in capsys.readouterr().out.splitlines()[1:]]
    assert rows == ["tiny_vit", "tiny_resnet"]


def test_cli_bug_keeps_its_traceback(monkeypatch):
    """Anything but the project's errors is a bug: it propagates (a traceback, exit 1), never an `error:` line."""
    import geo_transfer.models.backbones.__main__ as cli

    def broken(*args, **kwargs):
        raise ValueError("a bug, not bad input")

    monkeypatch.setattr(cli, "download_weights", broken)
    with pytest.raises(ValueError, match="a bug"):
        main(["download", "tiny_vit"])


# ---------------------------------------------------------------- registry and configs


@pytest.mark.parametrize("name", list(BACKBONES))
def test_registry_matches_library_metadata(name):
    spec = BACKBONES[name]
    assert spec.family in ("cnn", "vit")
    if spec.library == "timm":
        cfg = timm.models.get_pretrained_cfg(spec.model_id)
        assert cfg is not None, f"timm has no pretrained cfg {spec.model_id}"
        lib_mean, lib_std = cfg.mean, cfg.std
        if name in PACKAGED_WEIGHTS:  # weights from an installed package, not the hub
            assert weights_source(name).startswith(f"package:{PACKAGED_WEIGHTS[name].distribution}")
        else:
            assert weights_source(name) == f"hf-hub:{cfg.hf_hub_id}"
    else:
        cfg = open_clip.get_pretrained_cfg(spec.model_id, spec.pretrained_tag)
        assert cfg, f"open_clip has no {spec.model_id}/{spec.pretrained_tag}"
        lib_mean, lib_std = cfg["mean"], cfg["std"]
        if spec.pretrained_tag == "openai":  # the paper's CLIP towers (other pretrainings: test_backbones_beyond)
            assert cfg["quick_gelu"] and open_clip.get_model_config(spec.model_id)["quick_gelu"]
            assert tuple(lib_mean) == tuple(open_clip.OPENAI_DATASET_MEAN)
            assert tuple(lib_std) == tuple(open_clip.OPENAI_DATASET_STD)
        assert cfg["hf_hub"].rstrip("/") in weights_source(name)
    assert spec.mean == pytest.approx(tuple(lib_mean), abs=1e-9)
    assert spec.std == pytest.approx(tuple(lib_std), abs=1e-9)


def backbone_file(name: str) -> dict:
    """``conf/backbone/<name>.yaml`` merged over ``_defaults.yaml``, as its defaults list says (checked)."""
    own = OmegaConf.to_container(OmegaConf.load(CONF_BACKBONE / f"{name}.yaml"))
    assert own.pop("defaults") == ["_defaults"]
    defaults = OmegaConf.to_container(OmegaConf.load(CONF_BACKBONE / "_defaults.yaml"))
    return {**defaults, **own}


def test_config_files_cover_the_registry():
    assert sorted(p.stem for p in CONF_BACKBONE.glob("*.yaml") if not p.stem.startswith("_")) == sorted(BACKBONES)


@pytest.mark.parametrize("name", list(BACKBONES))
def test_config_file_is_its_name_and_what_differs(name):
    """A backbone file is at most 3 lines: the shared keys' defaults list, its name, and one choice of its own
    (a CLIP ViT's ``ln_post``, a test model's ``pretrained: false``)."""
    lines = (CONF_BACKBONE / f"{name}.yaml").read_text().splitlines()
    assert len(lines) <= 3 and lines[:2] == ["defaults: [_defaults]", f"name: {name}"], lines


@pytest.mark.parametrize("name", list(BACKBONES))
def test_config_file_holds_only_user_choices(name):
    """A backbone YAML holds its name and the factory's knobs, never a registry fact (nothing to keep in sync)."""
    raw = backbone_file(name)
    spec = BACKBONES[name]
    registry_facts = {f.name for f in dataclasses.fields(BackboneSpec)} - {"img_size"}
    assert not set(raw) & (registry_facts | {"params", "num_blocks", "out_channels"}), set(raw) & registry_facts
    factory_args = set(inspect.signature(create_backbone).parameters)
    # open_clip's own ViTs (not a timm trunk, as SigLIP 2's) have the ln_post choice
    clip_vit = (spec.library == "open_clip" and spec.family == "vit"
                and "timm_model_name" not in open_clip.get_model_config(spec.model_id)["vision_cfg"])
    if not clip_vit:
        factory_args -= {"ln_post"}  # a CLIP-ViT-only choice
    assert set(raw) == factory_args
    assert raw["name"] == name and raw["weights_dir"] == "${paths.weights_dir}"
    assert raw["img_size"] == "${backbone_spec:${backbone.name},img_size}"  # the registry's, unless the user sets one
    assert raw["pretrained"] is (not name.startswith("tiny_"))
    assert raw["weights"] is None and raw["freeze_blocks"] == 0 and raw["frozen"] is False
    assert raw["freeze_stem"] is False  # the authors' freezing: embeddings stay trainable
    if clip_vit:
        assert raw["ln_post"] is False  # the authors' tokens, before the final LayerNorm


def test_default_input_size_comes_from_the_registry():
    assert input_size("tiny_vit") == BACKBONES["tiny_vit"].img_size == 224
    assert input_size("tiny_vit", 160) == 160
    assert create_backbone("tiny_resnet", pretrained=False).img_size == BACKBONES["tiny_resnet"].img_size
    cfg = OmegaConf.create({"backbone": backbone_file("clip_rn50x4"), "paths": {"weights_dir": "w"}})
    assert cfg.backbone.img_size == 224 != open_clip.get_model_config("RN50x4-quickgelu")["vision_cfg"]["image_size"]
    with pytest.raises(ValueError, match="must be one of mean, std, img_size"):
        spec_value("tiny_vit", "paper_params")


# ---------------------------------------------------------------- paper backbones (slow)


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_BACKBONES)
def test_paper_backbone(name):
    (channels, h, w), num_blocks = PAPER_SHAPES[name]
    b = create_backbone(name, pretrained=False)
    assert isinstance(b, Backbone) and b.num_blocks == num_blocks
    assert abs(b.paper_params / BACKBONES[name].paper_params - 1) < 0.05, b.param_counts()
    pair = torch.cat([_images(2, 224, seed=1), _images(2, 224, seed=2)])
    with torch.no_grad():
        out = b.eval()(pair)
    assert tuple(out.map.shape) == (4, channels, h, w) and (b.out_channels, *b.grid_size) == (channels, h, w)
    assert torch.isfinite(out.map).all()
    if b.family == "vit":
        assert tuple(out.cls.shape) == (4, channels)
    else:
        assert out.cls is None
    b.freeze(frozen=True)
    assert b.param_counts()["trainable"] == 0
    b.freeze(freeze_blocks=num_blocks, freeze_stem=True)
    assert b.param_counts()["trainable"] == 0


@pytest.mark.slow
def test_clip_vitb32_round_trip(tmp_path):
    _seed_all(3)
    saved = open_clip.create_model("ViT-B-32-quickgelu").eval()
    path = _save(saved, tmp_path / "clip_vitb32.safetensors")
    b = create_backbone("clip_vitb32", weights_dir=tmp_path, ln_post=True).eval()
    x = _images(2, 224)
    with torch.no_grad():
        pooled, tokens = _clip_vit_reference(saved.visual, x)
        out = b(x)
    torch.testing.assert_close(out.map, _tokens_to_map(tokens, 7, 7), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(out.cls @ saved.visual.proj, pooled, rtol=1e-4, atol=1e-4)
    assert path.is_file()
