"""Layouts of timm ConvNeXt and of open_clip towers built on a timm trunk, for the backbone adapter.

- ConvNeXt (:func:`convnext_layout`): a timm ConvNeXt, alone (``convnext_base.dinov3_lvd1689m``) or as the trunk
  of an open_clip image tower (CLIP ConvNeXt-B, LAION-400M). The feature map is the last stage's output (stride
  32), before the classifier head (global pool, LayerNorm, projection), which is dropped.
- timm ViT trunk (:func:`trunk_vit_layout`): the trunk of an open_clip image tower (SigLIP 2 ViT-B/16). SigLIP has
  no CLS token; its embedding is an attention-pool head (``attn_pool``, a learned query attending to the tokens)
  after the final norm. The feature map is the tokens after the final norm, before that head, which is dropped.

timm ViTs with registers (DINOv2 ``reg4``, DINOv3) need no layout of their own: the generic timm ViT adapter in
:mod:`geo_transfer.models.backbones.adapters` drops ``num_prefix_tokens`` tokens, which counts the CLS token and the
registers.

A layout says what :class:`geo_transfer.models.backbones.adapters.Backbone` needs (stride, channels, the stem's and each
block's parameter prefixes, the tower's parameter count as released) and how to compute the feature map. The
library modules arrive built; this module only reads their structure, so it imports neither timm nor open_clip
(:mod:`.libraries` does).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import Tensor, nn


@dataclass(frozen=True)
class TowerLayout:
    """What the backbone adapter needs of a library tower (heads it does not use already dropped).

    Attributes:
        stride: input pixels per feature-map cell.
        out_channels: D, channels of the map.
        has_cls: whether ``features`` returns a CLS token.
        paper_params: parameters of the tower as released, heads included.
        stem, blocks: parameter-name prefixes of the stem and of each block / stage, in order.
        features: ``features(model, x, grid) -> (map (B, D, h, w), cls (B, D) or None)``.
    """

    stride: int
    out_channels: int
    has_cls: bool
    paper_params: int
    stem: list[str]
    blocks: list[str]
    features: Callable[[nn.Module, Tensor, tuple[int, int]], tuple[Tensor, Tensor | None]]


def _trunk(model: nn.Module) -> tuple[nn.Module, str]:
    """The timm model inside ``model`` and the prefix of its parameter names: ``model`` itself (a timm model)
    or its ``trunk`` (an open_clip ``TimmModel``)."""
    trunk = getattr(model, "trunk", None)
    return (model, "") if trunk is None else (trunk, "trunk.")


def _drop_heads(model: nn.Module, trunk: nn.Module, *names: str) -> None:
    """Replace the trunk's ``names`` (classifier, pools) and an open_clip tower's projection ``head`` by identities,
    so that every kept parameter is in the graph of the feature map (as DDP requires)."""
    for attr in names:
        if getattr(trunk, attr, None) is not None:
            setattr(trunk, attr, nn.Identity())
    if model is not trunk:
        model.head = nn.Identity()


def _count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _convnext_features(model: nn.Module, x: Tensor, grid: tuple[int, int]) -> tuple[Tensor, Tensor | None]:
    return _trunk(model)[0].forward_features(x), None  # stages, then norm_pre (an identity for these ConvNeXts)


def convnext_layout(model: nn.Module) -> TowerLayout:
    """A timm ConvNeXt (alone or as an open_clip trunk): the last stage's map ``(B, C, S/32, S/32)``; the four
    stages are the freezing units, the 4x4 patchify conv and its LayerNorm the stem. Drops the head in place."""
    trunk, prefix = _trunk(model)
    paper_params = _count(model)
    _drop_heads(model, trunk, "head")
    return TowerLayout(stride=trunk.feature_info[-1]["reduction"], out_channels=trunk.num_features, has_cls=False,
                       paper_params=paper_params, stem=[f"{prefix}stem"],
                       blocks=[f"{prefix}stages.{i}" for i in range(len(trunk.stages))], features=_convnext_features)


def _trunk_vit_features(model: nn.Module, x: Tensor, grid: tuple[int, int]) -> tuple[Tensor, Tensor | None]:
    trunk, _ = _trunk(model)
    tokens = trunk.forward_features(x)  # (B, prefix + h*w, D), final norm applied
    fmap = tokens[:, trunk.num_prefix_tokens:].reshape(x.shape[0], *grid, -1).permute(0, 3, 1, 2).contiguous()
    return fmap, (tokens[:, 0] if trunk.cls_token is not None else None)


def trunk_vit_layout(model: nn.Module) -> TowerLayout:
    """The timm ViT trunk of an open_clip tower: tokens after the final norm without the prefix tokens (none for
    SigLIP) as a map ``(B, D, S/p, S/p)``; no CLS when the trunk has none. Drops the pool and heads in place."""
    trunk, prefix = _trunk(model)
    paper_params = _count(model)
    _drop_heads(model, trunk, "attn_pool", "fc_norm", "head")
    return TowerLayout(
        stride=trunk.patch_embed.patch_size[0], out_channels=trunk.num_features, has_cls=trunk.cls_token is not None,
        paper_params=paper_params,
        stem=[f"{prefix}{p}" for p in ("patch_embed", "cls_token", "reg_token", "pos_embed", "norm_pre")],
        blocks=[f"{prefix}blocks.{i}" for i in range(len(trunk.blocks))], features=_trunk_vit_features)


def timm_trunk_layout(name: str, visual: nn.Module) -> TowerLayout:
    """The layout of an open_clip ``TimmModel`` image tower, by its trunk: a ConvNeXt or a ViT."""
    trunk, _ = _trunk(visual)
    if hasattr(trunk, "stages") and hasattr(trunk, "stem"):
        return convnext_layout(visual)
    if hasattr(trunk, "blocks") and hasattr(trunk, "patch_embed"):
        return trunk_vit_layout(visual)
    raise TypeError(f"backbone {name!r}: no layout known for the open_clip timm trunk {type(trunk).__name__}")
