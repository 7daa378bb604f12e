"""The one module of the project that imports timm and open_clip.

Everything the backbones need of the two libraries goes through here:

- a model's facts from the pretrained config the library ships inside its package (:func:`pretrained_facts`:
  normalization, native input size, hub repository), readable with no weights and no network;
- building a model, loading a local weight file through the library's own loader (:func:`library_model`);
- what kind of tower a built model is, so that :mod:`.adapters` can wrap it without knowing the libraries
  (:func:`tower_kind`, :func:`timm_cnn_stages`).

The rest of :mod:`geo_transfer.models.backbones` sees library models as plain ``nn.Module`` s.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import open_clip
import timm
import torch
from torch import nn

from geo_transfer.errors import ConfigError

LIBRARIES = ("timm", "open_clip")


@cache
def pretrained_facts(library: str, model_id: str, pretrained_tag: str | None = None) -> dict:
    """What a library's own pretrained config says of a model, read from the package (no weights, no network).

    Args:
        library: ``"timm"`` or ``"open_clip"``.
        model_id: timm model name with its pretrained tag (``"resnet152.tv_in1k"``), or open_clip architecture.
        pretrained_tag: open_clip pretrained tag (``"openai"``); None for timm.

    Returns:
        ``{"mean": (r, g, b), "std": (r, g, b), "input_size": int, "hf_hub": str}``: the input normalization for
        images in [0, 1], the side in pixels the weights were trained at (the native size), and the hub
        repository the weights are fetched from (``"timm/resnet152.tv_in1k"``).

    Raises:
        ConfigError: the library does not know the model (or the pretrained tag), or has no normalization for it.
    """
    if library == "timm":
        cfg = timm.models.get_pretrained_cfg(model_id)
        if cfg is None:
            raise ConfigError(f"timm has no pretrained config {model_id!r} (a model name with its pretrained tag, "
                              f"e.g. resnet18.a1_in1k; `timm.list_pretrained('{model_id.split('.')[0]}*')` lists them)")
        return {"mean": tuple(float(v) for v in cfg.mean), "std": tuple(float(v) for v in cfg.std),
                "input_size": int(cfg.input_size[-1]), "hf_hub": cfg.hf_hub_id}
    if library == "open_clip":
        cfg = open_clip.get_pretrained_cfg(model_id, pretrained_tag) if pretrained_tag else {}
        model_cfg = open_clip.get_model_config(model_id)
        if not cfg.get("mean") or model_cfg is None:
            raise ConfigError(f"open_clip has no pretrained config {model_id}/{pretrained_tag} "
                              f"(`open_clip.list_pretrained()` lists the architecture / tag pairs)")
        return {"mean": tuple(float(v) for v in cfg["mean"]), "std": tuple(float(v) for v in cfg["std"]),
                "input_size": int(model_cfg["vision_cfg"]["image_size"]), "hf_hub": cfg["hf_hub"].strip("/")}
    raise ConfigError(f"unknown backbone library {library!r}; expected one of {', '.join(LIBRARIES)}")


def library_model(spec, weights: Path | str | None, img_size: int | None) -> nn.Module:
    """Build the full library model, loading ``weights`` through the library's own loader.

    Args:
        spec: the registry entry (:class:`.registry.BackboneSpec`: ``library``, ``model_id``, ``family``,
            ``pretrained_tag``).
        weights: a local weight file, ``"hub"`` to let the library download its pretrained weights, or None for
            random initialization.
        img_size: input side for ViTs (positional embeddings are resampled on load); None keeps the native size.

    Returns:
        The timm model with its classifier, or the whole open_clip CLIP model (text tower included, because
        open_clip reads full CLIP checkpoints strictly).
    """
    library, model_id, family, pretrained_tag = spec.library, spec.model_id, spec.family, spec.pretrained_tag
    if library == "timm":
        kwargs = {}
        if weights == "hub":
            kwargs["pretrained"] = True
        elif weights is not None:
            kwargs.update(pretrained=True, pretrained_cfg_overlay=dict(file=str(weights)))
        if img_size is not None and family == "vit":
            kwargs["img_size"] = img_size
        # The default classifier is kept while loading so that timm loads the checkpoint strictly (it relaxes
        # strictness when num_classes differs); callers reset it afterwards.
        return timm.create_model(model_id, **kwargs)
    if library == "open_clip":
        pretrained = pretrained_tag if weights == "hub" else (str(weights) if weights is not None else None)
        vision_cfg = open_clip.get_model_config(model_id)["vision_cfg"]
        extra = {}
        if "timm_model_name" in vision_cfg:  # a timm trunk (ConvNeXt, SigLIP 2's ViT)
            is_vit = family == "vit"
            # No stochastic depth (open_clip's ConvNeXt config trains with 0.1): no other backbone here has it.
            extra["vision_cfg"] = {**vision_cfg, "timm_drop_path": None}
            if img_size is not None and is_vit:
                extra["vision_cfg"]["image_size"] = img_size
        else:
            is_vit = not isinstance(vision_cfg["layers"], (list, tuple))
        force_size = img_size if is_vit and img_size is not None else None
        # Patch dropout would remove tokens and break the feature grid. The device is the default one, so that
        # `list` counts parameters on the meta device without allocating them.
        return open_clip.create_model(model_id, pretrained=pretrained, force_image_size=force_size,
                                      force_patch_dropout=0.0, weights_only=True,
                                      device=torch.get_default_device(), **extra)
    raise ConfigError(f"unknown backbone library {library!r}; expected one of {', '.join(LIBRARIES)}")


def image_tower(library: str, model: nn.Module) -> nn.Module:
    """The image tower of a library model: the timm model itself, or an open_clip CLIP model's ``visual``."""
    return model if library == "timm" else model.visual


def tower_kind(library: str, family: str, tower: nn.Module) -> str:
    """Which adapter a library image tower needs (:data:`.adapters.ADAPTERS`):

    ``"layout"`` (a timm ConvNeXt, alone or as an open_clip trunk; an open_clip tower on a timm ViT trunk:
    :mod:`.towers`), ``"timm_vit"``, ``"timm_cnn"`` (ResNet, EfficientNet), ``"open_clip_vit"``,
    ``"open_clip_resnet"`` (ModifiedResNet).
    """
    if library == "timm":
        if isinstance(tower, timm.models.ConvNeXt):
            return "layout"
        return "timm_vit" if family == "vit" else "timm_cnn"
    if isinstance(tower, open_clip.timm_model.TimmModel):
        return "layout"
    return "open_clip_vit" if family == "vit" else "open_clip_resnet"


def timm_cnn_stages(name: str, model: nn.Module) -> tuple[list[str], list[str]]:
    """Parameter prefixes of a timm CNN's stem and of each of its stages: ``(stem, stages)``.

    Raises:
        TypeError: a timm class whose stage layout is not known here (ResNet and EfficientNet are).
    """
    if isinstance(model, timm.models.ResNet):
        return ["conv1", "bn1"], ["layer1", "layer2", "layer3", "layer4"]
    if isinstance(model, timm.models.EfficientNet):
        return ["conv_stem", "bn1"], [f"blocks.{i}" for i in range(len(model.blocks))]
    raise TypeError(f"backbone {name!r}: no stage layout known for timm class {type(model).__name__}")


def plain_timm_model(model_id: str, **kwargs) -> nn.Module:
    """A timm model at random init with its default head (``kwargs``: e.g. a ViT's ``img_size``): the key names
    and shapes a converted state dict must match."""
    return timm.create_model(model_id, **kwargs)
