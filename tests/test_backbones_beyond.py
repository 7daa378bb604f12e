"""The backbones beyond the paper: DINOv3 ConvNeXt-B / ViT-B/16, CLIP LAION-400M ConvNeXt-B / ViT-B/16, DINOv2
ViT-B/14 with registers, SigLIP 2 ViT-B/16.

Fast tests build the same library classes at a fraction of their size (``small``: timm's and open_clip's own
builders with fewer blocks and channels) and go through the real factory, weight files and loaders; references
come from the library modules themselves (``forward_features``, token indexing). Facts of the full models
(parameter counts, grids, blocks) are read on the meta device, which allocates nothing; the full models with
random weights are built in the ``slow`` tests.
"""

from __future__ import annotations

import copy

import open_clip
import pytest
import timm
import torch
from safetensors.torch import save_file

from geo_transfer.models.backbones import (
    BACKBONES,
    BEYOND_PAPER_BACKBONES,
    WeightsNotFoundError,
    controlled_pairs,
    create_backbone,
    weights_source,
)
from geo_transfer.models.backbones.__main__ import main
from geo_transfer.models.backbones.libraries import library_model

from conftest import FAST_COMMON, compose

# timm architectures shrunk: same classes and code paths, a few thousand parameters per block.
SMALL_TIMM = {
    "convnext_base": {"depths": (1, 1, 1, 1), "dims": (16, 24, 32, 40)},
    "vit_base_patch16_dinov3": {"depth": 2, "embed_dim": 32, "num_heads": 2},
    "vit_base_patch14_reg4_dinov2": {"depth": 2, "embed_dim": 32, "num_heads": 2},
    "vit_base_patch16_siglip_224": {"depth": 2, "embed_dim": 32, "num_heads": 2},
}
_SMALL_TEXT = {"context_length": 8, "vocab_size": 64, "width": 16, "heads": 2, "layers": 1}
# open_clip architectures shrunk in open_clip's own config registry (the text tower is built and dropped).
SMALL_OPEN_CLIP = {
    "convnext_base": {"embed_dim": 16, "text_cfg": _SMALL_TEXT},
    "ViT-B-16": {"embed_dim": 16, "text_cfg": _SMALL_TEXT,
                 "vision_cfg": {"image_size": 224, "layers": 2, "width": 32, "patch_size": 16, "head_width": 16}},
    "ViT-B-16-SigLIP2": {"embed_dim": 32, "text_cfg": {**_SMALL_TEXT, "width": 32}},
}

# (D, h, w) at 224, number of freeze units, CLS token: from the architectures' definitions.
FULL_SHAPES = {
    "dinov3_convnext_b": ((1024, 7, 7), 4, False),
    "dinov3_vitb16": ((768, 14, 14), 12, True),
    "laion_convnext_b": ((1024, 7, 7), 4, False),
    "laion_vitb16": ((768, 14, 14), 12, True),
    "dinov2_vitb14_reg4": ((768, 16, 16), 12, True),   # 224 / 14 = 16 patches a side
    "siglip2_vitb16": ((768, 14, 14), 12, False),       # SigLIP: no CLS token
}
# Tokens before the patches: CLS + 4 registers (DINOv2 reg4, DINOv3), CLS (CLIP), none (SigLIP 2).
PREFIX_TOKENS = {"dinov3_vitb16": 5, "dinov2_vitb14_reg4": 5, "laion_vitb16": 1, "siglip2_vitb16": 0}


def shrink_libraries(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make timm and open_clip build the six architectures small (:data:`SMALL_TIMM`, :data:`SMALL_OPEN_CLIP`)
    until ``monkeypatch`` is undone; also used by the subprocesses of the fake-hub download test."""
    real = timm.create_model

    def create_model(name, *args, **kwargs):
        arch = name.split(".")[0]
        return real(name, *args, **{**kwargs, **SMALL_TIMM.get(arch, {})})

    monkeypatch.setattr(timm, "create_model", create_model)
    for arch, change in SMALL_OPEN_CLIP.items():
        cfg = copy.deepcopy(open_clip.factory._MODEL_CONFIGS[arch])
        for key, value in change.items():
            cfg[key] = {**cfg[key], **value} if isinstance(value, dict) else value
        monkeypatch.setitem(open_clip.factory._MODEL_CONFIGS, arch, cfg)


@pytest.fixture
def small(monkeypatch):
    """The six architectures built small, for one test."""
    shrink_libraries(monkeypatch)


def _images(batch: int, size: int = 224, seed: int = 1) -> torch.Tensor:
    return torch.randn(batch, 3, size, size, generator=torch.Generator().manual_seed(seed))


def _library_tower(name: str) -> torch.nn.Module:
    """The library's image tower of ``name`` at random init (timm model, or open_clip ``visual``)."""
    model = library_model(BACKBONES[name], None, 224)
    return model if BACKBONES[name].library == "timm" else model.visual


# ---------------------------------------------------------------- registry facts (meta device: nothing allocated)


@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_full_model_facts_on_the_meta_device(name):
    (channels, h, w), blocks, has_cls = FULL_SHAPES[name]
    with torch.device("meta"):
        b = create_backbone(name, pretrained=False)
        tower = _library_tower(name)
    assert (b.out_channels, *b.grid_size) == (channels, h, w) and b.num_blocks == blocks and b.has_cls is has_cls
    assert b.param_counts()["backbone"] == sum(p.numel() for p in tower.parameters())  # the tower as released
    assert 80e6 < b.param_counts()["in_use"] <= b.param_counts()["backbone"] < 95e6  # ViT-B / ConvNeXt-B class


@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_registry_facts_come_from_the_libraries(name):
    spec = BACKBONES[name]
    if spec.library == "timm":
        cfg = timm.models.get_pretrained_cfg(spec.model_id)
        assert weights_source(name) == f"hf-hub:{cfg.hf_hub_id}" and cfg.hf_hub_id == f"timm/{spec.model_id}"
        mean, std = cfg.mean, cfg.std
    else:
        cfg = open_clip.get_pretrained_cfg(spec.model_id, spec.pretrained_tag)
        assert cfg["hf_hub"].strip("/") in weights_source(name)
        mean, std = cfg["mean"], cfg["std"]
    assert spec.mean == tuple(mean) and spec.std == tuple(std) and spec.img_size == 224
    assert spec.paper_params is None and spec.pretraining


def test_registry_pairs_hold_the_pretraining_fixed():
    assert controlled_pairs() == {"DINOv3 LVD-1689M": ("dinov3_convnext_b", "dinov3_vitb16"),
                                  "CLIP LAION-400M": ("laion_convnext_b", "laion_vitb16")}
    # the same normalization within a pair: the libraries' configs agree
    for cnn, vit in controlled_pairs().values():
        assert BACKBONES[cnn].mean == BACKBONES[vit].mean and BACKBONES[cnn].std == BACKBONES[vit].std


def test_list_prints_the_six_with_parameter_counts(tmp_path, capsys):
    assert main(["list", "--dir", str(tmp_path)]) == 0
    rows = {line.split()[0]: line.split() for line in capsys.readouterr().out.splitlines()[1:]}
    for name in BEYOND_PAPER_BACKBONES:
        with torch.device("meta"):
            counts = create_backbone(name, pretrained=False).param_counts()
        # the last columns: params, in_use, table1, weights (the source may hold spaces)
        assert rows[name][-4:-2] == [f"{counts['backbone'] / 1e6:.2f}M", f"{counts['in_use'] / 1e6:.2f}M"]
        assert rows[name][-2:] == ["-", "missing"]
    assert rows["dinov3_vitb16"][-4] == "85.64M" and rows["resnet152"][-2] == "60.00M"  # the paper's Table 1 beside


# ---------------------------------------------------------------- feature maps (small library models)


@pytest.mark.parametrize("name", ["dinov3_vitb16", "dinov2_vitb14_reg4", "siglip2_vitb16"])
def test_vit_map_is_the_patch_tokens_without_cls_and_registers(name, small):
    torch.manual_seed(0)
    b = create_backbone(name, pretrained=False).eval()
    trunk = getattr(b.model, "trunk", b.model)
    x = _images(2)
    with torch.no_grad():
        out = b(x)
        tokens = trunk.forward_features(x)  # the library's tokens after its final norm
    h, w = b.grid_size
    assert trunk.num_prefix_tokens == PREFIX_TOKENS[name] and tokens.shape[1] == PREFIX_TOKENS[name] + h * w
    for i in range(h):
        for j in range(w):  # token by token: row-major patches after the prefix
            torch.testing.assert_close(out.map[:, :, i, j], tokens[:, PREFIX_TOKENS[name] + i * w + j], rtol=0, atol=0)
    if b.has_cls:
        torch.testing.assert_close(out.cls, tokens[:, 0], rtol=0, atol=0)
    else:
        assert out.cls is None


def test_dinov2_at_224_sees_16_by_16_patches_of_14_pixels(small):
    """DINOv2 is trained at 518 (37 x 37 patches); at the paper's 224 the encoder gets 16 x 16 patches of 14 px,
    and a native-size weight file loads with its positions resampled to that grid."""
    b = create_backbone("dinov2_vitb14_reg4", pretrained=False)
    assert b.grid_size == (16, 16) and b.img_size // b.grid_size[0] == 14
    assert tuple(b.model.pos_embed.shape[1:]) == (16 * 16, 32)  # no prefix positions (registers carry none)
    assert tuple(b(_images(1)).map.shape) == (1, 32, 16, 16)
    native = timm.create_model("vit_base_patch14_reg4_dinov2")  # 518: the released file's positions
    assert tuple(native.pos_embed.shape[1:]) == (37 * 37, 32)
    with pytest.raises(ValueError, match="multiple of its stride 14"):
        create_backbone("dinov2_vitb14_reg4", pretrained=False, img_size=224 + 8)


@pytest.mark.parametrize("name", ["dinov3_convnext_b", "laion_convnext_b"])
def test_convnext_map_is_the_last_stage(name, small):
    torch.manual_seed(0)
    b = create_backbone(name, pretrained=False).eval()
    trunk = getattr(b.model, "trunk", b.model)
    x = _images(2)
    with torch.no_grad():
        ref = x
        ref = trunk.stem(ref)
        for stage in trunk.stages:
            ref = stage(ref)
        out = b(x)
    assert out.cls is None and tuple(out.map.shape) == (2, 40, 7, 7)
    torch.testing.assert_close(out.map, ref, rtol=0, atol=0)


@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_every_parameter_gets_a_gradient_and_heads_are_gone(name, small):
    b = create_backbone(name, pretrained=False)
    b(_images(2)).map.square().mean().backward()
    assert not [n for n, p in b.named_parameters() if p.grad is None]
    names = [n for n, _ in b.named_parameters()]
    assert not [n for n in names if n.startswith(("model.head.", "model.trunk.head.", "model.trunk.attn_pool.",
                                                  "model.proj"))]


@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_freezing_by_blocks_and_stages(name, small):
    b = create_backbone(name, pretrained=False)
    groups = b._groups
    for k in range(b.num_blocks + 1):
        b.freeze(freeze_blocks=k)
        trainable = {n for n, p in b.model.named_parameters() if p.requires_grad}
        frozen_blocks = {n for g in groups[1 : k + 1] for n in g}
        if k == b.num_blocks:
            assert not trainable  # every block frozen: the stem too, the fully frozen network
        else:
            assert trainable == {n for g in groups for n in g} - frozen_blocks  # the stem stays trainable
    b.freeze(freeze_blocks=1, freeze_stem=True)
    assert not any(p.requires_grad for n, p in b.model.named_parameters() if n in set(groups[0]) | set(groups[1]))
    stem = {n.split(".")[1 if n.startswith("trunk.") else 0] for n in groups[0]}
    assert stem <= {"stem", "patch_embed", "cls_token", "reg_token", "pos_embed", "norm_pre", "class_embedding",
                    "positional_embedding", "conv1", "ln_pre"}


@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_weight_file_round_trip_through_the_library_loader(name, small, tmp_path):
    """A file as `download` writes it (the library model's state dict) is read back by the library's loader:
    the backbone computes what the saved model computes."""
    torch.manual_seed(3)
    spec = BACKBONES[name]
    saved = library_model(spec, None, None).eval()  # native size: DINOv2's file has 37 x 37 positions
    save_file({k: v.detach().contiguous().clone() for k, v in saved.state_dict().items()},
              str(tmp_path / f"{name}.safetensors"))
    b = create_backbone(name, weights_dir=tmp_path).eval()
    fresh = create_backbone(name, pretrained=False).eval()
    x = _images(2)
    with torch.no_grad():
        out = b(x).map
        assert (out - fresh(x).map).abs().max() > 1e-3  # not the random initialization
        if name != "dinov2_vitb14_reg4":  # same input size: compare with the saved model's own tokens
            tower = saved if spec.library == "timm" else saved.visual
            trunk = getattr(tower, "trunk", tower)
            if spec.library == "open_clip" and trunk is tower:  # open_clip's ViT: last-block tokens, before ln_post
                ref = tower.forward_intermediates(x, indices=1, intermediates_only=True)["image_intermediates"][0]
            else:
                ref = trunk.forward_features(x)
                if ref.ndim == 3:
                    p = trunk.num_prefix_tokens
                    ref = ref[:, p:].transpose(1, 2).reshape(out.shape)
            torch.testing.assert_close(out, ref, rtol=1e-5, atol=1e-5)
    assert b.weights_file == tmp_path / f"{name}.safetensors"


@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_offline_missing_weights_name_the_file_and_the_command(name, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(WeightsNotFoundError, match=rf"{name}\.safetensors.*download --dir .* {name}`"):
        create_backbone(name, weights_dir=tmp_path)


def test_ln_post_is_refused_for_a_timm_trunk(small):
    with pytest.raises(ValueError, match="ln_post=true applies to CLIP ViTs"):
        create_backbone("siglip2_vitb16", pretrained=False, ln_post=True)
    create_backbone("laion_vitb16", pretrained=False, ln_post=True)  # open_clip's own ViT has one


@pytest.mark.parametrize("task", ["rigid", "fmatrix"])
@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_two_training_steps_on_the_sample_data(name, task, small, tmp_path):
    from geo_transfer.run.training import train

    m = train(compose([f"task={task}", "data=sample", *FAST_COMMON, f"backbone={name}", "backbone.pretrained=false",
                       "trainer.max_steps=2", "data.batch_size=2", "data.n=4", "+trainer.limit_val_batches=1",
                       "+trainer.limit_test_batches=1", "test.baselines=false", "encoder.conv_channels=[8,16]",
                       "task.head.hidden=[16,16]", "panel_pairs=0"], tmp_path))
    assert m["backbone"] == name and m["family"] == BACKBONES[name].family and m["test"]
    assert all(v == v for k, v in m["test"].items() if not k.endswith("_std"))  # finite, not NaN


# ---------------------------------------------------------------- the full models (random weights)


@pytest.mark.slow
@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_full_backbone(name):
    (channels, h, w), blocks, has_cls = FULL_SHAPES[name]
    b = create_backbone(name, pretrained=False).eval()
    with torch.no_grad():
        out = b(torch.cat([_images(2, seed=1), _images(2, seed=2)]))
    assert tuple(out.map.shape) == (4, channels, h, w) and torch.isfinite(out.map).all()
    assert (out.cls is not None) is has_cls and b.num_blocks == blocks
    b.freeze(freeze_blocks=blocks)
    assert b.param_counts()["trainable"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("task", ["rigid", "fmatrix"])
@pytest.mark.parametrize("name", BEYOND_PAPER_BACKBONES)
def test_full_backbone_trains_two_steps(name, task, tmp_path):
    from geo_transfer.run.training import train

    m = train(compose([f"task={task}", "data=sample", *FAST_COMMON, f"backbone={name}", "backbone.pretrained=false",
                       "trainer.max_steps=2", "data.batch_size=2", "data.n=4", "+trainer.limit_val_batches=1",
                       "+trainer.limit_test_batches=1", "test.baselines=false", "panel_pairs=0"], tmp_path))
    assert m["backbone"] == name and m["params"]["backbone"] > 80e6
