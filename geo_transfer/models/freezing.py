"""Which parameters train: the one rule for the backbone's settings and for ``finetune``.

Two settings decide it, applied in this order:

- the backbone's (``backbone.freeze_blocks``, ``backbone.frozen``, ``backbone.freeze_stem``): which of its
  parameter groups (the stem, then one group per block or stage) are frozen (:func:`frozen_groups`);
- ``finetune`` (``full``, ``head_conv``, ``head``, ``lora``): which whole parts of the network stay fixed on top
  of that (:func:`fixed_parts`): ``full`` trains all that the backbone settings leave unfrozen, ``head_conv``
  also fixes the backbone, ``head`` also the pair encoder's convolutions; ``lora`` freezes every backbone
  parameter and trains low-rank adapters inserted into its blocks (:mod:`geo_transfer.models.lora`), with the
  encoder's convolutions and the head.

A frozen part keeps its BatchNorm statistics and dropout fixed: it stays in eval mode whenever the network is put
in training mode (:func:`keep_frozen_in_eval`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from geo_transfer.errors import ConfigError

if TYPE_CHECKING:  # torch is imported by the callers; this module only applies the rule
    from torch import nn

FINETUNE_MODES = ("full", "head_conv", "head", "lora")

#: Backbone config keys that say what trains rather than what the network is: a run that starts from a
#: stored network (cross-domain ``init_ckpt``) keeps its own (:data:`geo_transfer.run.stored_config.KEEP_FROM_RUN`).
FREEZING_KEYS = ("freeze_blocks", "frozen", "freeze_stem")


def frozen_groups(groups: Sequence[Sequence[str]], freeze_blocks: int = 0, frozen: bool = False,
                  freeze_stem: bool = False, what: str = "backbone", unit: str = "blocks") -> set[str]:
    """The parameter names a backbone's settings freeze.

    Args:
        groups: parameter names of the stem (``groups[0]``) and of each block or stage (``groups[1:]``).
        freeze_blocks: freeze the first k blocks; 0 freezes nothing; at most ``len(groups) - 1``.
        frozen: freeze every group.
        freeze_stem: with ``0 < freeze_blocks < number of blocks``, freeze the stem too; False (the authors'
            semantics) keeps the stem (patch and position embeddings, class token, pre-LN; a CNN's first convs)
            trainable. Freezing every block freezes the stem as well: the fully frozen network, the end point of
            the paper's freezing study (``experiment=freeze_grid``).
        what, unit: how the message names the backbone and its blocks (``backbone 'resnet50'``, ``stages``).

    Raises:
        ConfigError: ``freeze_blocks`` outside ``[0, number of blocks]``.
    """
    num_blocks = len(groups) - 1
    if not 0 <= freeze_blocks <= num_blocks:
        raise ConfigError(f"freeze_blocks={freeze_blocks} for {what} is outside [0, {num_blocks}] "
                          f"(its number of {unit})")
    if frozen or (num_blocks > 0 and freeze_blocks == num_blocks):
        chosen = list(groups)
    elif freeze_blocks == 0:
        chosen = []
    else:
        chosen = list(groups[int(not freeze_stem) : freeze_blocks + 1])
    return {name for group in chosen for name in group}


def check_finetune(finetune: str) -> None:
    """Raises:
        ConfigError: ``finetune`` is not one of :data:`FINETUNE_MODES`."""
    if finetune not in FINETUNE_MODES:
        raise ConfigError(f"finetune={finetune!r} is unknown; choose one of {', '.join(FINETUNE_MODES)}")


def check_lora_backbone(backbone: dict) -> None:
    """Raises:
        ConfigError: ``finetune=lora`` with a backbone setting that freezes blocks: the adapters go into every
            block of a frozen backbone, so ``backbone.freeze_blocks`` / ``backbone.frozen`` would mean nothing."""
    if backbone.get("freeze_blocks", 0) or backbone.get("frozen", False):
        raise ConfigError(f"finetune=lora freezes the whole backbone and adapts every block; backbone.freeze_blocks="
                          f"{backbone.get('freeze_blocks', 0)} and backbone.frozen={backbone.get('frozen', False)} "
                          f"must be 0 and false with it")


def fixed_parts(backbone: nn.Module, conv: nn.Module | None, finetune: str) -> list[nn.Module]:
    """The parts of the network that ``finetune`` keeps fixed: nothing (``full``; ``lora``, whose adapters train
    inside the otherwise frozen backbone), the backbone (``head_conv``), the backbone and the pair encoder's
    convolutions ``conv`` (``head``, when there are any)."""
    check_finetune(finetune)
    if finetune in ("full", "lora"):
        return []
    return [backbone] + ([conv] if finetune == "head" and conv is not None else [])


def keep_frozen_in_eval(module: nn.Module) -> None:
    """Put every submodule of ``module`` whose parameters are all frozen in eval mode (call after ``train()``)."""
    for sub in module.modules():
        params = list(sub.parameters())
        if params and not any(p.requires_grad for p in params):
            sub.eval()
