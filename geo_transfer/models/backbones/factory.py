"""The one way to build a backbone: :func:`create_backbone` (a registry name and its settings), and
:func:`backbone_from_config` (the ``backbone`` config node, whose keys are that function's arguments)."""

from __future__ import annotations

import inspect
import os
from collections.abc import Mapping
from typing import Any

import geo_transfer.models.backbones.libraries as libraries
from geo_transfer.errors import ConfigError
from geo_transfer.models.backbones.adapters import Backbone, check_ln_post, wrap
from geo_transfer.models.backbones.registry import get_spec, input_size
from geo_transfer.models.backbones.weight_files import WeightsMismatchError, remake_command
from geo_transfer.models.backbones.weights import resolve_weights


def create_backbone(name: str, *, pretrained: bool = True, weights: str | os.PathLike | None = None,
                    weights_dir: str | os.PathLike = "weights", freeze_blocks: int = 0, frozen: bool = False,
                    img_size: int | None = None, freeze_stem: bool = False, ln_post: bool = False) -> Backbone:
    """Build a registered backbone.

    Args:
        name: registry name, one of :data:`.registry.BACKBONES`.
        pretrained: load pretrained weights (from ``weights``, else ``{weights_dir}/{name}.safetensors``,
            downloading it when absent and the hub is reachable); False gives a random initialization and
            touches neither files nor the network.
        weights: an explicit weight file (safetensors, or a ``torch.save`` state dict read with
            ``weights_only=True``) in the library's format, as written by :func:`.weights.download_weights`.
        weights_dir: folder of the default weight files.
        freeze_blocks: freeze the first k blocks (ViT) or stages (CNN); 0 freezes nothing. Must lie in
            ``[0, num_blocks]``.
        frozen: freeze the whole backbone.
        freeze_stem: also freeze the stem (patch/position embeddings and pre-LN, or a CNN's first convs) when
            ``freeze_blocks > 0``; False (the authors') keeps it trainable.
        ln_post: CLIP ViTs only: take the tokens after the final LayerNorm ``ln_post``; False (the authors') takes
            them before it.
        img_size: side in pixels of the square input; a multiple of the network stride (patch size or 32).
            None: the registry's :attr:`.registry.BackboneSpec.img_size` (224).

    Raises:
        ValueError: unknown name, ``weights`` given with ``pretrained=False``, ``freeze_blocks`` out of range,
            ``img_size`` not a multiple of the stride, or ``ln_post=True`` for a backbone that is not a CLIP ViT.
        WeightsNotFoundError: ``pretrained=True`` and the weight file is missing and cannot be downloaded.
    """
    spec = get_spec(name)
    img_size = input_size(name, img_size)
    check_ln_post(name, spec, ln_post)
    if not pretrained and weights is not None:
        raise ConfigError(f"weights={weights!s} given for backbone {name!r} with pretrained=False; "
                         f"set pretrained=True to load it or weights=None for a random initialization")
    source, digest = resolve_weights(name, weights, weights_dir) if pretrained else (None, None)
    try:
        model = libraries.library_model(spec, source, img_size)
    except (RuntimeError, KeyError) as e:  # the library's strict load: missing or unexpected tensors, shapes
        if source is None:
            raise
        detail = " ".join(line.strip() for line in str(e).strip().splitlines()) or type(e).__name__
        raise WeightsMismatchError(
            f"weight file {source} does not hold the weights of backbone {name!r} ({spec.model_id}): "
            f"{detail[:300]}{' ...' if len(detail) > 300 else ''}; "
            f"make it again with `{remake_command(name, weights_dir)}`") from None
    backbone = wrap(name, spec, model, img_size, ln_post=ln_post)
    backbone.freeze(freeze_blocks=freeze_blocks, frozen=frozen, freeze_stem=freeze_stem)
    backbone.weights_file = source  # the file the weights were read from; None for a random initialization
    backbone.weights_sha256 = digest
    return backbone


#: The settings :func:`create_backbone` takes besides the name: the ``backbone.*`` config keys it reads.
SETTINGS = tuple(p for p in inspect.signature(create_backbone).parameters if p != "name")


def backbone_from_config(cfg: Mapping[str, Any]) -> Backbone:
    """Build the backbone a ``backbone`` config node describes: ``name`` and :data:`SETTINGS` (keys that are not
    :func:`create_backbone` arguments are ignored)."""
    return create_backbone(cfg["name"], **{k: cfg[k] for k in SETTINGS if k in cfg})
