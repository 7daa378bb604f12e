"""Adapters: every library tower behind one :class:`Backbone`, whose forward maps normalized images
``(B, 3, S, S)`` to a spatial feature map ``(B, D, S/s, S/s)`` (for a ViT of patch size ``s``: ``(D, sqrt N, sqrt N)``
over its ``N`` patch tokens) and, for ViTs with one, the CLS token ``(B, D)``.

Each adapter knows one kind of tower (:func:`.libraries.tower_kind`): where its feature map is, which parameters
form the stem and each block or stage (so that freezing means the same thing everywhere), and which heads it drops
(so that every kept parameter receives a gradient, as DDP requires). The towers arrive built; no adapter imports a
library.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from torch import Tensor, nn

import geo_transfer.models.backbones.libraries as libraries
from geo_transfer.errors import ConfigError
from geo_transfer.models.backbones.registry import BackboneSpec
from geo_transfer.models.backbones.towers import TowerLayout, convnext_layout, timm_trunk_layout
from geo_transfer.models.freezing import frozen_groups, keep_frozen_in_eval


@dataclass
class BackboneOutput:
    """What a backbone returns for a batch of images.

    Attributes:
        map: ``(B, D, h, w)`` feature map on the ``grid_size`` grid; cell ``(i, j)`` (row, column) sits over the
            input pixels ``[i*s, (i+1)*s) x [j*s, (j+1)*s)`` for the network stride ``s = img_size / h``: exactly
            its patch for ViTs, the centre of a wider receptive field for CNNs.
        cls: ``(B, D)`` CLS token after the final norm for ViTs; None for CNNs.
    """

    map: Tensor
    cls: Tensor | None


def _count(params) -> int:
    return sum(p.numel() for p in params)


def _has_prefix(param_name: str, prefix: str) -> bool:
    return param_name == prefix or param_name.startswith(prefix + ".")


class Backbone(nn.Module):
    """A pretrained feature tower with one output convention for every library and family.

    Subclasses adapt one kind of library model; they set the geometry attributes and say which parameters form
    the stem and each block, so that freezing means the same thing everywhere.

    Attributes:
        name: registry name (``"dino_vitb16"``).
        family: ``"cnn"`` or ``"vit"``.
        out_channels: D, channels of the feature map (and of the CLS token).
        grid_size: ``(h, w)`` of the feature map at ``img_size``.
        img_size: side in pixels of the square input this backbone was built for.
        mean, std: RGB input normalization the data pipeline must apply (images in [0, 1]).
        has_cls: whether ``forward`` returns a CLS token.
        num_blocks: transformer blocks (ViT) or stages (CNN): the unit of ``freeze_blocks``.
        paper_params: parameters of the whole pretrained tower as released, heads included (ImageNet classifier,
            CLIP attention pool / projection): our counting rule, the paper gives counts only (docs/results.md
            compares ours with Table 1's).
        model: the library module (timm model, or the open_clip image tower), stripped of parts the forward
            does not use so that every parameter receives a gradient (as DDP requires).
        weights_file: the local file the pretrained weights were read from (set by :func:`create_backbone`);
            None for a random initialization.
    """

    weights_file: Path | None = None
    weights_sha256: str | None = None  # of weights_file, computed when it was checked before loading

    def __init__(self, name: str, spec: BackboneSpec, model: nn.Module, *, img_size: int, stride: int,
                 out_channels: int, has_cls: bool, paper_params: int, stem: Sequence[str],
                 blocks: Sequence[str]):
        super().__init__()
        if img_size <= 0 or img_size % stride:
            raise ConfigError(f"img_size={img_size} for backbone {name!r} must be a positive multiple of its "
                             f"stride {stride}")
        self.name = name
        self.family = spec.family
        self.mean = spec.mean
        self.std = spec.std
        self.model = model
        self.img_size = img_size
        self.grid_size = (img_size // stride, img_size // stride)
        self.out_channels = out_channels
        self.has_cls = has_cls
        self.paper_params = paper_params
        self.num_blocks = len(blocks)
        self._groups = self._partition(stem, blocks)

    def _partition(self, stem: Sequence[str], blocks: Sequence[str]) -> list[list[str]]:
        """Assign every parameter name of ``self.model`` to the stem (group 0) or one block (groups 1..n).

        Parameters after the last block (final norm, CNN head conv) join the last block, so freezing all
        blocks freezes the whole tower.
        """
        groups: list[list[str]] = [[] for _ in range(len(blocks) + 1)]
        for pname, _ in self.model.named_parameters():
            if any(_has_prefix(pname, p) for p in stem):
                groups[0].append(pname)
                continue
            idx = next((i for i, p in enumerate(blocks, start=1) if _has_prefix(pname, p)), len(blocks))
            groups[idx].append(pname)
        if not groups[0]:
            # The library renamed its stem: freezing would silently leave it trainable.
            raise RuntimeError(f"backbone {self.name!r}: no parameter matches the stem prefixes {list(stem)}")
        return groups

    def freeze(self, freeze_blocks: int = 0, frozen: bool = False, freeze_stem: bool = False) -> None:
        """Set which parameters train: the first ``freeze_blocks`` blocks (and the stem), or everything.

        ``freeze_blocks=0`` trains everything; ``frozen=True`` trains nothing. With ``freeze_stem=False`` (the
        authors' semantics) the stem (patch and position embeddings, class token, pre-LN; a CNN's first convs)
        stays trainable whatever ``freeze_blocks`` is; ``freeze_stem=True`` freezes it together with the first
        ``freeze_blocks`` blocks (nothing when ``freeze_blocks=0``). Calling it again replaces the previous setting.
        The rule is :func:`geo_transfer.models.freezing.frozen_groups`.
        """
        unit = "blocks" if self.family == "vit" else "stages"
        frozen_names = frozen_groups(self._groups, freeze_blocks, frozen, freeze_stem, f"backbone {self.name!r}", unit)
        for pname, p in self.model.named_parameters():
            p.requires_grad_(pname not in frozen_names)
        self.train(self.training)

    def train(self, mode: bool = True) -> Backbone:
        """Set train/eval mode; submodules whose parameters are all frozen always stay in eval mode.

        This keeps BatchNorm running statistics and dropout of frozen layers fixed when the training loop
        calls ``model.train()``.
        """
        super().train(mode)
        if mode:
            keep_frozen_in_eval(self)
        return self

    def param_counts(self) -> dict[str, int]:
        """Parameter counts: ``backbone`` (paper convention, see ``paper_params``), ``in_use`` (this module as
        built) and ``trainable`` (those with ``requires_grad``)."""
        return {
            "backbone": self.paper_params,
            "in_use": _count(self.parameters()),
            "trainable": _count(p for p in self.parameters() if p.requires_grad),
        }

    def _features(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        raise NotImplementedError

    def forward(self, x: Tensor) -> BackboneOutput:
        """Features of a batch of images.

        Args:
            x: ``(B, 3, img_size, img_size)`` images already normalized with ``mean``/``std``. Each sample is
                processed independently (apart from BatchNorm statistics in train mode).

        Returns:
            :class:`BackboneOutput` with ``map`` ``(B, out_channels, *grid_size)`` and ``cls`` ``(B, out_channels)``
            or None.
        """
        expected = (3, self.img_size, self.img_size)
        if x.ndim != 4 or tuple(x.shape[1:]) != expected:
            raise ValueError(f"backbone {self.name!r} expects input (B, {', '.join(map(str, expected))}), "
                             f"got {tuple(x.shape)}")
        fmap, cls = self._features(x)
        return BackboneOutput(map=fmap, cls=cls)

    def extra_repr(self) -> str:
        return (f"name={self.name!r}, family={self.family!r}, out_channels={self.out_channels}, "
                f"grid_size={self.grid_size}, num_blocks={self.num_blocks}")


class _TimmViT(Backbone):
    """timm VisionTransformer: ``forward_features`` tokens (after the final norm), prefix tokens dropped."""

    def __init__(self, name: str, spec: BackboneSpec, model: nn.Module, img_size: int):
        paper_params = _count(model.parameters())
        model.reset_classifier(0)
        super().__init__(
            name, spec, model, img_size=img_size, stride=model.patch_embed.patch_size[0],
            out_channels=model.num_features, has_cls=model.cls_token is not None, paper_params=paper_params,
            stem=["patch_embed", "cls_token", "reg_token", "pos_embed", "norm_pre"],
            blocks=[f"blocks.{i}" for i in range(len(model.blocks))],
        )

    def _features(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        tokens = self.model.forward_features(x)  # (B, prefix + h*w, D)
        h, w = self.grid_size
        patches = tokens[:, self.model.num_prefix_tokens:]
        fmap = patches.reshape(x.shape[0], h, w, -1).permute(0, 3, 1, 2).contiguous()
        return fmap, (tokens[:, 0] if self.has_cls else None)


class _TimmCNN(Backbone):
    """timm ResNet / EfficientNet: the last ``forward_features`` map (EfficientNet's head conv included)."""

    def __init__(self, name: str, spec: BackboneSpec, model: nn.Module, img_size: int):
        paper_params = _count(model.parameters())
        model.reset_classifier(0)
        stem, blocks = libraries.timm_cnn_stages(name, model)
        super().__init__(
            name, spec, model, img_size=img_size, stride=model.feature_info[-1]["reduction"],
            out_channels=model.num_features, has_cls=False, paper_params=paper_params, stem=stem, blocks=blocks,
        )

    def _features(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        return self.model.forward_features(x), None


class _OpenClipViT(Backbone):
    """open_clip VisionTransformer: last-block tokens via ``forward_intermediates``, before ``ln_post`` (as the
    authors' HF ``CLIPVisionModel.last_hidden_state``) or, with ``ln_post=True``, after it.

    The output projection ``proj`` maps only the pooled token into the joint text-image space; it is dropped,
    and so is ``ln_post`` when it is not applied (every kept parameter must receive a gradient under DDP).
    """

    def __init__(self, name: str, spec: BackboneSpec, visual: nn.Module, img_size: int, ln_post: bool = False):
        paper_params = _count(visual.parameters())
        use_ln_post = bool(ln_post)
        visual.prune_intermediate_layers(indices=1, prune_norm=not use_ln_post, prune_head=True)
        super().__init__(
            name, spec, visual, img_size=img_size, stride=visual.patch_size[0], out_channels=visual.transformer.width,
            has_cls=True, paper_params=paper_params,
            stem=["conv1", "class_embedding", "positional_embedding", "ln_pre"],
            blocks=[f"transformer.resblocks.{i}" for i in range(len(visual.transformer.resblocks))],
        )
        self.ln_post = use_ln_post

    def _features(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        out = self.model.forward_intermediates(
            x, indices=1, normalize_intermediates=self.ln_post, intermediates_only=True, output_extra_tokens=True)
        return out["image_intermediates"][0], out["image_intermediates_prefix"][0][:, 0]


class _OpenClipResNet(Backbone):
    """open_clip ModifiedResNet: the ``layer4`` map, before the attention pool (which is dropped).

    The attention pool's positional embedding is sized for the native resolution (288 for RN50x4), so the
    tower is always built at its native size; the convolutional trunk itself runs at any multiple of 32.
    """

    def __init__(self, name: str, spec: BackboneSpec, visual: nn.Module, img_size: int):
        paper_params = _count(visual.parameters())
        out_channels = visual.attnpool.k_proj.in_features
        visual.attnpool = None
        super().__init__(
            name, spec, visual, img_size=img_size, stride=visual.image_size[0] // visual.grid_size[0],
            out_channels=out_channels, has_cls=False, paper_params=paper_params,
            stem=["conv1", "bn1", "conv2", "bn2", "conv3", "bn3"], blocks=["layer1", "layer2", "layer3", "layer4"],
        )

    def _features(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        out = self.model.forward_intermediates(x, indices=1, intermediates_only=True)
        return out["image_intermediates"][0], None


class _LayoutTower(Backbone):
    """A tower described by a :class:`.towers.TowerLayout`: timm ConvNeXt (DINOv3, and
    open_clip's CLIP ConvNeXt trunk), open_clip towers on a timm ViT trunk (SigLIP 2)."""

    def __init__(self, name: str, spec: BackboneSpec, model: nn.Module, img_size: int, layout: TowerLayout):
        super().__init__(name, spec, model, img_size=img_size, stride=layout.stride, out_channels=layout.out_channels,
                         has_cls=layout.has_cls, paper_params=layout.paper_params, stem=layout.stem,
                         blocks=layout.blocks)
        self._tower_features = layout.features

    def _features(self, x: Tensor) -> tuple[Tensor, Tensor | None]:
        return self._tower_features(self.model, x, self.grid_size)


def check_ln_post(name: str, spec: BackboneSpec, ln_post: bool) -> None:
    """Raises:
        ConfigError: ``ln_post=True`` for a backbone that is not a CLIP ViT (known from its entry alone)."""
    if ln_post and (spec.library == "timm" or spec.family != "vit"):
        raise ConfigError(f"backbone.ln_post=true applies to CLIP ViTs only; {name!r} is not one (set ln_post=false)")


def wrap(name: str, spec: BackboneSpec, model: nn.Module, img_size: int, ln_post: bool = False) -> Backbone:
    """The :class:`Backbone` around a built library model (a timm model, or a whole open_clip CLIP model whose
    image tower is kept).

    Raises:
        ConfigError: ``ln_post=True`` for a backbone that is not a CLIP ViT with an ``ln_post``.
    """
    check_ln_post(name, spec, ln_post)
    tower = libraries.image_tower(spec.library, model)
    kind = libraries.tower_kind(spec.library, spec.family, tower)
    if kind == "layout":
        if ln_post:
            raise ConfigError(f"backbone.ln_post=true applies to CLIP ViTs with an ln_post; {name!r} has a timm "
                              f"trunk whose tokens are taken after its final norm (set ln_post=false)")
        layout = convnext_layout(tower) if spec.library == "timm" else timm_trunk_layout(name, tower)
        return _LayoutTower(name, spec, tower, img_size, layout)
    if kind == "open_clip_vit":
        return _OpenClipViT(name, spec, tower, img_size, ln_post=ln_post)
    adapter = {"timm_vit": _TimmViT, "timm_cnn": _TimmCNN, "open_clip_resnet": _OpenClipResNet}[kind]
    return adapter(name, spec, tower, img_size)
