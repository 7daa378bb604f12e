"""The training budget: how long a run trains, and when it stops (``budget`` in the experiment configs).

``budget.mode=steps`` (the project default, a plain run) keeps ``trainer.max_steps`` as the budget (under the
authors' rule, counted in validation rounds: :func:`step_rounds`); ``budget.mode=epochs`` sets the epochs,
the validation interval and the stopping rule from the budget of the run's study: ``budget.tables[budget.study]``,
written once per protocol in ``conf/protocol/{authors,ours}.yaml`` (any key set directly under ``budget`` wins).
:func:`check_budget` checks it before any data is read (:func:`geo_transfer.run.prepare.prepare_config`),
:func:`apply_budget` sets the Trainer of a run once the training set's size is known, :func:`budget_callbacks` adds the
stopping rule (:mod:`geo_transfer.run.stopping`), and ``python -m geo_transfer.run.sweeps plan`` prints the budget of every job of a sweep before it is
submitted (:mod:`geo_transfer.run.plan`).

Stopping rules (``budget.stopping``):

``authors``
    The loop of the authors' ``train_model`` (``FMatrixRegressor.py`` and ``AffineRegressor.py``, with ``utils.py``
    ``not_decreasing``, ``ready_to_break``, ``not_learning``; ``docs/protocol.md`` cites the versions). With ``N``
    the budget's epochs and ``e`` the 0-based epoch just validated: the run may stop once a flag is raised, which
    happens when ``e > int(N * min_share)`` and the val loss is not decreasing (:func:`geo_transfer.run.stopping.not_decreasing`), or when
    ``e > N``; from then on it stops at the first epoch whose val loss is below each of the previous four
    (:func:`~geo_transfer.run.stopping.ready_to_break`); it never runs more than ``2 N`` epochs. F runs are also stopped at
    ``e == int(N * not_learning.at_share)`` when the mean of the last ``window`` values of ``not_learning.metric``
    is above ``threshold`` (:class:`~geo_transfer.run.stopping.NotLearning`): such a run is recorded as not learning, and a sweep may train it
    again with the next seed (``retry``, :mod:`geo_transfer.run.sweeps`). The rule's history is part of every
    checkpoint, so a resumed run stops where an uninterrupted one would.
``early_stopping``
    Lightning's early stopping on ``callbacks.early_stopping.monitor`` with ``patience_epochs`` (ours).
``none``
    The whole budget.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from geo_transfer.errors import ConfigError

log = logging.getLogger(__name__)

STOPPING_RULES = ("authors", "early_stopping", "none")
SIZE_AXES = ("n", "ratio")
#: Keys of a study's budget (``budget.tables.<study>``) that :func:`study_budget` reads.
BUDGET_FIELDS = ("size_axis", "epochs", "val_every_n_epochs", "patience_epochs", "stopping", "min_share",
                 "min_share_by_backbone", "max_factor", "not_learning")


# --- the budget of a run ---------------------------------------------------------------------------------------


def epochs_for(n_train: int | float, epochs: int | Mapping[Any, int], exact: bool = False) -> int:
    """Number of epochs for a training set of ``n_train`` pairs (or of data ratio ``n_train``).

    Args:
        n_train: training pairs, or the data ratio when ``exact``.
        epochs: one number for every size, or a table ``{size: epochs}``: the entry of the largest listed size not
            above ``n_train`` (the smallest size's entry below all of them).
        exact: the table is keyed by data ratios, which have no order between entries: ``n_train`` must be one of
            its keys (the authors' chained conditional gives 0 epochs, "Invalid data ratio", for any other).

    Raises:
        ConfigError: an empty table, a size or number of epochs that is not positive (:func:`check_epochs`), or
            (``exact``) a ratio the table does not list.
    """
    table = check_epochs(epochs, exact)
    if table is None:
        return epochs
    if exact:
        found = [e for size, e in table if math.isclose(size, float(n_train), rel_tol=1e-9, abs_tol=0.0)]
        if not found:
            raise ConfigError(f"data.ratio={n_train} has no entry in the budget's epochs table; its ratios are "
                              f"{', '.join(f'{s:g}' for s, _ in table)}")
        return found[0]
    sizes = [size for size, _ in table]
    return table[max(0, bisect.bisect_right(sizes, n_train) - 1)][1]


def check_epochs(epochs: int | Mapping[Any, int], exact: bool = False) -> list[tuple[int | float, int]] | None:
    """Check a number of epochs or a ``{size: epochs}`` table (:func:`epochs_for`) without looking a size up.

    Returns:
        The table as ``[(size, epochs)]`` sorted by size, or ``None`` for one number.

    Raises:
        ConfigError: an empty table, or a size or number of epochs that is not positive.
    """
    if isinstance(epochs, Mapping):
        if not epochs:
            raise ConfigError("budget.epochs is an empty table; give {size: epochs} entries or one number")
        table = sorted((float(k) if exact else int(k), v) for k, v in epochs.items())
        for size, e in table:
            if size <= 0 or not isinstance(e, int) or isinstance(e, bool) or e < 1:
                raise ConfigError(f"budget.epochs entry {size}: {e!r}; expected a positive size and number of epochs")
        return table
    if not isinstance(epochs, int) or isinstance(epochs, bool) or epochs < 1:
        raise ConfigError(f"budget.epochs={epochs!r}; expected a positive number of epochs or a {{size: epochs}} table")
    return None


def study_budget(cfg: DictConfig, study: str | None = None) -> dict[str, Any]:
    """The budget of a run as a plain dict: ``budget.tables[budget.study]`` (the protocol's entry for the study, or
    for ``study`` where given), overlaid with every non-null key set directly under ``budget`` (``mode`` and
    ``study`` included).

    Raises:
        ConfigError: a ``budget.study`` the protocol has no table for.
    """
    budget = _plain(cfg.get("budget") or {})
    tables = budget.pop("tables", None) or {}
    study = study or budget.get("study")
    out: dict[str, Any] = {}
    if study is not None:
        if study not in tables:
            raise ConfigError(f"budget.study={study!r} has no table in protocol={cfg.get('protocol')}; it has "
                              f"{', '.join(sorted(tables)) or 'none'} (conf/protocol/)")
        out.update(tables[study])
    out.update({k: v for k, v in budget.items() if v is not None})
    return out


def size_of(cfg: DictConfig, spec: Mapping[str, Any], n_train: int | None) -> tuple[int | float | None, bool]:
    """``(key, exact)``: what the budget's tables are looked up by, ``data.ratio`` (exactly) or the training pairs.

    Raises:
        ConfigError: a ratio-keyed budget for a run that gives ``data.n`` instead of ``data.ratio``.
    """
    axis = spec.get("size_axis", "n")
    if axis not in SIZE_AXES:
        raise ConfigError(f"budget size_axis={axis!r}; expected one of {SIZE_AXES}")
    if axis == "n":
        return n_train, False
    ratio = OmegaConf.select(cfg, "data.ratio", default=None)
    if ratio is None:
        raise ConfigError("this budget gives epochs per data ratio (the authors' table): set data.ratio=... (the "
                          "grid's axis) instead of data.n, or budget.size_axis=n with a {size: epochs} table")
    return float(ratio), True


def min_share(spec: Mapping[str, Any], backbone: str | None) -> float:
    """The share of the budget before which the authors' rule never stops (3/4; some backbones 3/5)."""
    by_backbone = spec.get("min_share_by_backbone") or {}
    return float(by_backbone.get(backbone, spec.get("min_share", 0.75)))


def check_budget(cfg: DictConfig) -> None:
    """Check every value of the run's budget before any data is read (:func:`geo_transfer.run.prepare.prepare_config`):
    the mode, the study, the epochs and validation tables, the size axis (and a ``data.ratio`` the table lists),
    the stopping rule and its not-learning criterion. Only what needs the training set's size is left to
    :func:`apply_budget`: a per-size validation interval under the authors' rule.

    Raises:
        ConfigError: an unknown mode, study or stopping rule, ``budget.mode=epochs`` without epochs, a table entry
            that is not positive, a ratio-keyed budget without ``data.ratio`` or whose table lacks it, the authors'
            rule with validation less often than every epoch, or a not-learning criterion with unknown keys.
    """
    if not cfg.get("budget"):
        return
    spec = study_budget(cfg)
    mode = spec.get("mode", "steps")
    if mode == "steps":
        if spec.get("stopping") not in (None, *STOPPING_RULES):
            raise ConfigError(f"budget.stopping={spec['stopping']!r} is unknown; choose one of "
                              f"{', '.join(STOPPING_RULES)}")
        if spec.get("stopping") == "authors":
            step_rounds(cfg)
        return
    if mode != "epochs":
        raise ConfigError(f"budget.mode={mode!r} is unknown; choose steps or epochs")
    if spec.get("epochs") is None:
        raise ConfigError("budget.mode=epochs needs the epochs of a study (budget.study=rigid|kitti|flyingthings, "
                          "tables in conf/protocol/) or budget.epochs=<number or {size: epochs} table>")
    key, exact = size_of(cfg, spec, None)
    if exact:
        epochs_for(key, spec["epochs"], exact)  # the ratio has an entry
    else:
        check_epochs(spec["epochs"])
    every = spec.get("val_every_n_epochs", 1)
    every_table = check_epochs(every)
    if spec.get("patience_epochs") is not None:
        check_epochs(spec["patience_epochs"])
    rule = spec.get("stopping", "early_stopping")
    if rule not in STOPPING_RULES:
        raise ConfigError(f"budget.stopping={rule!r} is unknown; choose one of {', '.join(STOPPING_RULES)}")
    if rule == "authors" and every_table is None and every != 1:
        raise ConfigError(f"budget.stopping=authors counts epochs and needs a validation every epoch, but "
                          f"val_every_n_epochs is {every}; set budget.val_every_n_epochs=1")
    if spec.get("not_learning"):
        from geo_transfer.run.stopping import NotLearning

        try:
            NotLearning(**spec["not_learning"])
        except TypeError:
            raise ConfigError(f"budget not_learning={spec['not_learning']}: expected the keys metric, at_share, "
                              f"window, threshold") from None


#: The Trainer keys that ``budget.mode=epochs`` sets (:func:`apply_budget`): a command line that sets one is refused.
BUDGET_SETS = ("trainer.max_epochs", "trainer.max_steps", "trainer.val_check_interval", "trainer.check_val_every_n_epoch")


def check_budget_overrides(cfg: DictConfig, overrides: Sequence[str]) -> None:
    """Refuse a command-line override of a Trainer key that the budget sets (:data:`BUDGET_SETS`), which would be
    silently replaced: ``experiment=rigid_grid trainer.max_steps=10`` would train the grid's epochs.

    Raises:
        ConfigError: naming the override, the budget that wins and how to change it.
    """
    if not cfg.get("budget") or study_budget(cfg).get("mode", "steps") != "epochs":
        return
    for override in overrides:
        key = str(override).lstrip("+~").split("=", 1)[0]
        if key in BUDGET_SETS:
            study = OmegaConf.select(cfg, "budget.study", default=None)
            raise ConfigError(
                f"{override} cannot take effect: budget.mode=epochs{f' (budget.study={study})' if study else ''} sets "
                f"{', '.join(BUDGET_SETS)} from the budget's epochs; give budget.epochs=<epochs> for another length, "
                f"or budget.mode=steps to train by trainer.max_steps")


def apply_budget(cfg: DictConfig, n_train: int) -> None:
    """Set the Trainer's length and stopping from the run's budget (in place; nothing to do without one), once
    the training set's size is known; every value was checked before any data was read (:func:`check_budget`,
    called again here).

    ``budget.mode``:
        ``steps``: ``trainer.max_steps`` optimizer steps at every size, validating every
        ``trainer.val_check_interval`` steps (the project default).
        ``epochs``: the study's epochs for this size (:func:`epochs_for`, by ``data.ratio`` or by training pairs,
        :func:`size_of`), validating every ``val_every_n_epochs`` epochs (at the epoch's end). With
        ``stopping: authors`` the Trainer may run ``max_factor`` (2) times the epochs, and the rule
        (:class:`geo_transfer.run.stopping.StoppingRule`) ends it; with ``early_stopping`` ``patience_epochs`` sets the patience
        (``ceil(patience_epochs / val_every_n_epochs)`` validation rounds); ``none`` trains the whole budget.

    Raises:
        ConfigError: a budget :func:`check_budget` refuses, or the authors' rule with a per-size validation interval
            that gives less often than every epoch at this size (their rule counts epochs).
    """
    check_budget(cfg)
    if not cfg.get("budget"):
        return
    spec = study_budget(cfg)
    if spec.get("mode", "steps") == "steps":
        rounds = step_rounds(cfg) if spec.get("stopping") == "authors" else 0
        if rounds:
            steps_spec = study_budget(cfg, plain_study(cfg))
            with open_dict(cfg):
                cfg.trainer.max_steps = int(cfg.trainer.max_steps) * int(steps_spec.get("max_factor", 2))
                cfg.budget.rounds = rounds  # N, for budget_callbacks (max_steps is now the loop's cap)
            log.info("budget: %d validation rounds of %d steps (trainer.max_steps), up to %d steps, stopping: authors",
                     rounds, int(cfg.trainer.val_check_interval), int(cfg.trainer.max_steps))
        return
    key, exact = size_of(cfg, spec, n_train)
    n_epochs = epochs_for(key, spec["epochs"], exact)
    every = epochs_for(n_train, spec.get("val_every_n_epochs", 1))
    rule = spec.get("stopping", "early_stopping")
    if rule == "authors" and every != 1:
        raise ConfigError(f"budget.stopping=authors counts epochs and needs a validation every epoch, but "
                          f"val_every_n_epochs gives {every} for {n_train} pairs; set budget.val_every_n_epochs=1")
    with open_dict(cfg):
        cfg.trainer.max_epochs = n_epochs * int(spec.get("max_factor", 2)) if rule == "authors" else n_epochs
        cfg.trainer.max_steps = -1
        cfg.trainer.check_val_every_n_epoch = every
        cfg.trainer.val_check_interval = 1.0
        stopping = cfg.get("callbacks", {}).get("early_stopping") if cfg.get("callbacks") else None
        if rule != "early_stopping" and stopping:
            cfg.callbacks.early_stopping = None  # the authors' rule (or none) replaces it
        patience = spec.get("patience_epochs")
        if rule == "early_stopping" and patience is not None and stopping:
            stopping.patience = -(-epochs_for(n_train, patience) // every)
    log.info("budget: %d epochs for %s, validating every %d, stopping: %s", n_epochs,
             f"data.ratio={key:g} ({n_train} pairs)" if exact else f"{n_train} training pairs", every, rule)


def budget_callbacks(cfg: DictConfig, n_train: int) -> list:
    """The Lightning callbacks of the budget: the stopping rule's :class:`BudgetMonitor` in ``budget.mode=epochs``
    (it also records, for every rule, whether the run met the authors' not-learning criterion); none otherwise."""
    if not cfg.get("budget"):
        return []
    from geo_transfer.run.stopping import BudgetMonitor, NotLearning, StoppingRule

    spec = study_budget(cfg)
    if spec.get("mode", "steps") != "epochs":
        # a step budget: the authors' rule counts validation rounds (apply_budget has doubled trainer.max_steps)
        rounds = (spec.get("rounds") or step_rounds(cfg)) if spec.get("stopping") == "authors" else 0
        if not rounds:
            return []
        num, unit, stops, spec = rounds, "validations", True, study_budget(cfg, plain_study(cfg))
    else:
        key, exact = size_of(cfg, spec, n_train)
        num, unit = epochs_for(key, spec["epochs"], exact), "epochs"
        stops = spec.get("stopping", "early_stopping") == "authors"
    rule = StoppingRule(
        num_epochs=num,
        min_share=min_share(spec, OmegaConf.select(cfg, "backbone.name", default=None)),
        not_learning=NotLearning(**spec["not_learning"]) if spec.get("not_learning") else None,
        stops=stops,
    )
    return [BudgetMonitor(rule, unit=unit)]


def plain_study(cfg: DictConfig) -> str | None:
    """The study whose rule constants (``min_share``, ``not_learning``, ``max_factor``) a run on a step budget
    takes: ``budget.study`` when given, else the task's (``rigid``; F: ``flyingthings`` for FlyingThings3D data,
    else ``kitti``), where the protocol has a table for it."""
    study = OmegaConf.select(cfg, "budget.study", default=None)
    if study is None:
        task = OmegaConf.select(cfg, "task.name", default=None)
        target = str(OmegaConf.select(cfg, "data._target_", default="") or "")
        study = "rigid" if task == "rigid" else "flyingthings" if "flyingthings" in target else "kitti"
    tables = OmegaConf.select(cfg, "budget.tables", default=None) or {}
    return study if study in tables else None


def step_rounds(cfg: DictConfig) -> int:
    """``N`` of the authors' rule on a step budget (a plain run, ``budget.mode=steps``): the validation rounds in
    ``trainer.max_steps``, ``max_steps // val_check_interval``. Their rule counts epochs, each validated once; a
    step budget validates every ``val_check_interval`` steps, and each validation counts as one of their epochs.
    The Trainer may then run ``max_factor`` (2) times ``max_steps``, as their loop runs ``2 N`` epochs. ``0`` when
    no validation falls within the budget (the rule has nothing to read; the run trains ``max_steps``), and for a
    zero-shot run or ``max_steps=0`` (refused later, :func:`geo_transfer.run.prepare.check_training_length`).

    Raises:
        ConfigError: a step budget without a positive ``trainer.max_steps`` or an integer
            ``trainer.val_check_interval`` (steps) under the authors' rule.
    """
    steps = OmegaConf.select(cfg, "trainer.max_steps", default=None)
    every = OmegaConf.select(cfg, "trainer.val_check_interval", default=None)
    per_epoch = OmegaConf.select(cfg, "trainer.check_val_every_n_epoch", default=None)
    if cfg.get("zero_shot") or steps == 0:  # nothing trains (check_training_length refuses max_steps=0)
        return 0
    ok = lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0  # noqa: E731
    if not ok(steps) or not ok(every) or per_epoch is not None:
        raise ConfigError(f"budget.stopping=authors on a step budget (budget.mode=steps) counts validations every "
                          f"trainer.val_check_interval steps within trainer.max_steps; got max_steps={steps!r}, "
                          f"val_check_interval={every!r}, check_val_every_n_epoch={per_epoch!r}: give both in steps "
                          f"(check_val_every_n_epoch=null), or budget.stopping=none for the whole max_steps")
    return steps // every


def _plain(value: Any) -> Any:
    """A plain container from a config value (budget entries are numbers, tables and nested blocks)."""
    return OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value) else value
