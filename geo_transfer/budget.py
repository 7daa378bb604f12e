"""The training budget: how long a run trains for its number of training pairs (``budget`` in the experiment configs).

``budget.mode=steps`` (the project default) keeps ``trainer.max_steps``; ``budget.mode=epochs`` sets the epochs,
the validation interval and the early-stopping patience from ``{size: value}`` tables, as the authors' code did.
:func:`apply_budget` sets the Trainer of a run (``geo_transfer.training``); ``python -m geo_transfer.sweeps plan``
prints the budget of every job of a sweep before it is submitted (:mod:`geo_transfer.plan`).
"""

from __future__ import annotations

import bisect
import logging
from collections.abc import Mapping
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from geo_transfer.errors import ConfigError

log = logging.getLogger(__name__)


def epochs_for(n_train: int, epochs: int | Mapping[int, int]) -> int:
    """Number of epochs for a training set of ``n_train`` pairs.

    Args:
        n_train: training pairs.
        epochs: one number for every size, or a table ``{size: epochs}``: the entry of the largest
            listed size not above ``n_train`` (the smallest size's entry below all of them).

    Raises:
        ConfigError: an empty table, or a size or number of epochs that is not a positive integer.
    """
    if isinstance(epochs, Mapping):
        if not epochs:
            raise ConfigError("budget.epochs is an empty table; give {size: epochs} entries or one number")
        table = sorted((int(k), v) for k, v in epochs.items())
        for size, e in table:
            if size < 1 or not isinstance(e, int) or isinstance(e, bool) or e < 1:
                raise ConfigError(f"budget.epochs entry {size}: {e!r}; expected a positive size and number of epochs")
        sizes = [size for size, _ in table]
        return table[max(0, bisect.bisect_right(sizes, n_train) - 1)][1]
    if not isinstance(epochs, int) or isinstance(epochs, bool) or epochs < 1:
        raise ConfigError(f"budget.epochs={epochs!r}; expected a positive number of epochs or a {{size: epochs}} table")
    return epochs


def apply_budget(cfg: DictConfig, n_train: int) -> None:
    """Set the Trainer's length from ``cfg.budget`` (in place; nothing to do without one).

    ``budget.mode``:
        ``steps``: ``trainer.max_steps`` optimizer steps at every size, validating every
        ``trainer.val_check_interval`` steps (the project default).
        ``epochs``: ``epochs_for(n_train, budget.epochs)`` epochs, validating every
        ``budget.val_every_n_epochs`` epochs (at the epoch's end), as the authors' code did. Both may be one
        number or a ``{size: value}`` table. ``budget.patience_epochs`` (optional, number or table) sets the
        early-stopping patience in epochs: ``ceil(patience_epochs / val_every_n_epochs)`` validation rounds.

    Raises:
        ConfigError: an unknown mode.
    """
    budget = cfg.get("budget")
    if not budget:
        return
    mode = budget.get("mode", "steps")
    if mode == "steps":
        return
    if mode != "epochs":
        raise ConfigError(f"budget.mode={mode!r} is unknown; choose steps or epochs")
    epochs = OmegaConf.to_container(budget.epochs) if OmegaConf.is_config(budget.epochs) else budget.epochs
    n_epochs = epochs_for(n_train, epochs)
    every = epochs_for(n_train, _table(budget.get("val_every_n_epochs", 1)))
    with open_dict(cfg):
        cfg.trainer.max_epochs = n_epochs
        cfg.trainer.max_steps = -1
        cfg.trainer.check_val_every_n_epoch = every
        cfg.trainer.val_check_interval = 1.0
        patience = budget.get("patience_epochs")
        stopping = cfg.get("callbacks", {}).get("early_stopping") if cfg.get("callbacks") else None
        if patience is not None and stopping:
            stopping.patience = -(-epochs_for(n_train, _table(patience)) // every)
    log.info("budget: %d epochs for %d training pairs, validating every %d", n_epochs, n_train, every)


def _table(value: Any) -> Any:
    """A plain int or dict from a config value (budget entries are a number or a ``{size: value}`` table)."""
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value
