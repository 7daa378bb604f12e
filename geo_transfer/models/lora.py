"""Low-rank adapters (LoRA; Hu et al., 2022) in a frozen backbone: ``finetune=lora``.

The adapters come from ``peft`` (its LoRA layers, injected into the library model in place with
``peft.inject_adapter_in_model``, so parameter names stay the library's with ``.base_layer`` / ``.lora_A`` /
``.lora_B`` inserted). A target is a suffix of a name inside the backbone's blocks (stages for a CNN):

- a module name: a ``Linear`` or ``Conv2d`` gets ``W x + (alpha / rank) B A x``; for a k x k convolution ``A`` is
  a k x k convolution to ``rank`` channels and ``B`` a 1 x 1 convolution back (peft's convolutional LoRA);
- a parameter name (``attn.in_proj_weight``: open_clip's fused q, k, v projection, a bare parameter, not a
  module): peft's parameter LoRA, which adds ``(alpha / rank) B A`` to the weight wherever the module uses it.

Every original backbone parameter is frozen; only the adapters train in the backbone (the pair encoder's
convolutions and the head train as with ``finetune=full``). ``B`` starts at zero, so the adapted network starts
as the pretrained one. Frozen BatchNorm layers of a CNN keep their running statistics (they stay in eval mode).

:func:`merge_lora` folds the adapters into the weights (for export); the merged network gives the same outputs.
:func:`load_plain_state` loads a network without adapters (merged, or never adapted) into one that has them or not:
a cross-domain run (``init_ckpt``) starts from any source, whatever either run's ``finetune``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from torch import Tensor, nn

from geo_transfer.errors import ConfigError

#: Default targets per library class of the tower (``(top-level package, class name)``): a ViT's attention
#: projections (q, k, v and output), a CNN's pointwise layers inside its blocks.
DEFAULT_TARGETS: dict[tuple[str, str], tuple[str, ...]] = {
    ("timm", "VisionTransformer"): ("attn.qkv", "attn.proj"),
    ("timm", "Eva"): ("attn.qkv", "attn.proj"),  # DINOv3 ViTs
    ("open_clip", "VisionTransformer"): ("attn.in_proj_weight", "attn.out_proj"),
    ("timm", "ConvNeXt"): ("mlp.fc1", "mlp.fc2"),  # the inverted-bottleneck 1x1 layers (Linear, channels last)
    ("timm", "EfficientNet"): ("conv_pw", "conv_pwl"),  # expansion and projection 1x1 convs (depthwise: none)
    ("timm", "ResNet"): ("conv1", "conv2"),
    ("open_clip", "ModifiedResNet"): ("conv1", "conv2", "conv3"),
}

_ADAPTER_MARK = "lora_"

#: The ``lora.*`` config keys, :func:`add_lora`'s arguments.
LORA_ARGS = ("rank", "alpha", "dropout", "target_modules")


def default_targets(backbone: nn.Module) -> tuple[str, ...]:
    """The default ``lora.target_modules`` of a built backbone (:data:`DEFAULT_TARGETS`)."""
    model = backbone.model
    tower = getattr(model, "trunk", model)  # open_clip towers built on a timm trunk
    key = (type(tower).__module__.split(".")[0], type(tower).__name__)
    if key not in DEFAULT_TARGETS:
        raise ConfigError(f"finetune=lora: no default lora.target_modules for backbone {backbone.name!r} "
                          f"({key[0]} {key[1]}); give them as a list of module or parameter name suffixes")
    return DEFAULT_TARGETS[key]


def _matches(name: str, suffix: str) -> bool:
    return name == suffix or name.endswith("." + suffix)


def resolve_targets(backbone: nn.Module, targets: Sequence[str]) -> tuple[list[str], list[str]]:
    """The full names that ``targets`` select inside the backbone's blocks: ``(modules, parameters)``.

    Raises:
        ConfigError: a target that matches nothing in the blocks, or a module that is neither ``Linear`` nor
            ``Conv2d`` (the message lists what it matched).
    """
    block_params = {p for group in backbone._groups[1:] for p in group}
    modules, params = [], []
    for suffix in targets:
        hit_modules = [n for n, m in backbone.model.named_modules()
                       if n and _matches(n, suffix) and any(f"{n}.{p}" in block_params for p, _ in
                                                            m.named_parameters(recurse=False))]
        hit_params = [n for n, p in backbone.model.named_parameters() if _matches(n, suffix) and n in block_params
                      and p.ndim == 2]
        if not hit_modules and not hit_params:
            raise ConfigError(f"lora.target_modules: {suffix!r} matches no module or 2-D parameter inside the "
                              f"blocks of backbone {backbone.name!r}; e.g. {', '.join(default_targets(backbone))}")
        bad = [n for n in hit_modules if not isinstance(backbone.model.get_submodule(n), nn.Linear | nn.Conv2d)]
        if bad:
            raise ConfigError(f"lora.target_modules: {suffix!r} matches {bad[0]} "
                              f"({type(backbone.model.get_submodule(bad[0])).__name__}); LoRA adapts Linear and "
                              f"Conv2d modules, or a 2-D weight parameter")
        modules += hit_modules
        params += hit_params
    return modules, params


def add_lora(backbone: nn.Module, rank: int = 8, alpha: float = 8.0, dropout: float = 0.0,
             target_modules: Sequence[str] | None = None) -> dict[str, Any]:
    """Insert LoRA adapters into ``backbone`` (a :class:`geo_transfer.models.backbones.Backbone`) in place and
    freeze everything else in it.

    Args:
        rank: r, the adapters' inner dimension (> 0).
        alpha: the update's scale is ``alpha / rank`` (peft's ``lora_alpha``; > 0).
        dropout: dropout on the adapters' input in training (peft's ``lora_dropout``; in [0, 1)).
        target_modules: name suffixes inside the blocks (see the module docstring); None: :func:`default_targets`.

    Returns:
        The record ``metrics.json`` keeps: ``{"rank", "alpha", "dropout", "target_modules", "adapted",
        "adapter_params"}`` (``adapted``: how many modules and parameters carry an adapter).

    Raises:
        ConfigError: a setting out of range or a target that selects nothing.
    """
    if int(rank) != rank or rank <= 0:
        raise ConfigError(f"lora.rank={rank} must be a positive integer")
    if not alpha > 0:
        raise ConfigError(f"lora.alpha={alpha} must be positive")
    if not 0 <= dropout < 1:
        raise ConfigError(f"lora.dropout={dropout} must lie in [0, 1)")
    targets = tuple(target_modules) if target_modules else default_targets(backbone)
    modules, params = resolve_targets(backbone, targets)
    from peft import LoraConfig, inject_adapter_in_model  # peft imports transformers: only when asked for

    config = LoraConfig(r=int(rank), lora_alpha=float(alpha), lora_dropout=float(dropout), bias="none",
                        target_modules=modules or None, target_parameters=params or None)
    inject_adapter_in_model(config, backbone.model)
    for name, p in backbone.named_parameters():
        p.requires_grad_(_ADAPTER_MARK in name)
    backbone.train(backbone.training)
    adapter_params = sum(p.numel() for n, p in backbone.named_parameters() if _ADAPTER_MARK in n)
    return {"rank": int(rank), "alpha": float(alpha), "dropout": float(dropout), "target_modules": list(targets),
            "adapted": len(modules) + len(params), "adapter_params": adapter_params}


def is_adapter_parameter(name: str) -> bool:
    """Whether a parameter name belongs to a LoRA adapter."""
    return _ADAPTER_MARK in name


def merge_lora(backbone: nn.Module) -> int:
    """Fold every adapter of ``backbone`` into the weight it adapts and remove the adapter layers (in place), so
    the network is the library's again with updated weights; returns how many were merged."""
    from peft.tuners.tuners_utils import BaseTunerLayer

    merged = 0
    # Deepest first: an adapted module can sit inside another one's base layer (open_clip's attention: the
    # out_proj adapter inside the in_proj_weight wrapper).
    for name, module in reversed(list(backbone.model.named_modules())):
        if isinstance(module, BaseTunerLayer):
            module.merge()
            parent, _, child = name.rpartition(".")
            owner = backbone.model.get_submodule(parent) if parent else backbone.model
            setattr(owner, child, module.get_base_layer())
            merged += 1
    return merged


def plain_name(name: str) -> str:
    """A parameter's name in the network without adapters: peft's wrappers (``.base_layer``) removed."""
    return name.replace(".base_layer", "")


def load_plain_state(model: nn.Module, state: Mapping[str, Tensor], source: str) -> int:
    """Load ``state``, a state dict without adapters, into ``model``, whose adapters (if any) keep their own
    initialization (``B`` = 0: the adapted network starts as ``state``'s); returns how many tensors were loaded.

    Args:
        model: the network to fill; its adapted layers' weights are matched by :func:`plain_name`.
        state: the weights (names as in the network without adapters).
        source: what ``state`` was read from, for the message.

    Raises:
        ConfigError: ``state`` holds adapters, or the two networks' tensors differ in name or shape (the message
            lists the first few of each).
    """
    if any(is_adapter_parameter(k) for k in state):
        raise ConfigError(f"{source}: holds LoRA adapters; fold them into the weights first (merge_lora)")
    shapes = model.state_dict()
    own = {plain_name(k): k for k in shapes if not is_adapter_parameter(k)}
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    if missing or unexpected:
        raise ConfigError(f"{source}: its network differs from this run's: {len(missing)} tensors missing "
                          f"({', '.join(missing[:3]) or 'none'}), {len(unexpected)} not in this run's network "
                          f"({', '.join(unexpected[:3]) or 'none'})")
    wrong = [k for k in state if tuple(state[k].shape) != tuple(shapes[own[k]].shape)]
    if wrong:
        raise ConfigError(f"{source}: {wrong[0]} has shape {tuple(state[wrong[0]].shape)}, this run's network "
                          f"{tuple(shapes[own[wrong[0]]].shape)}")
    result = model.load_state_dict({own[k]: v for k, v in state.items()}, strict=False)
    assert not result.unexpected_keys and all(is_adapter_parameter(k) for k in result.missing_keys)
    return len(state)
