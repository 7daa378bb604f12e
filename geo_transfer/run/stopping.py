"""The authors' stopping rule (``budget.stopping=authors``, :mod:`geo_transfer.run.budget`) and the callback that applies it.

Pure functions of a val-loss history, written as the authors' ``utils.py`` writes them (``not_decreasing``,
``ready_to_break``, ``not_learning``), and :class:`StoppingRule`, the epoch loop of their ``train_model``; the
versions read are cited in ``docs/protocol.md``. :class:`BudgetMonitor` applies a rule to a Lightning run and keeps
its history in every checkpoint, so that a resumed run stops at the epoch an uninterrupted one would.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import lightning as L

from geo_transfer.errors import ConfigError

log = logging.getLogger(__name__)


def not_decreasing(val_loss: Sequence[float], num_epochs: int) -> bool:
    """The authors' ``utils.not_decreasing``: the last ``x = int(num_epochs / 8)`` val losses sum to more than the
    ``x`` before them plus ``0.05 x``. Python's slices as theirs, also for ``x = 0`` (``val_loss[-0:]`` is the whole
    history and ``val_loss[-0:-0]`` empty)."""
    x = int(num_epochs / 8)
    return sum(val_loss[-x:]) > sum(val_loss[-2 * x : -x]) + 0.05 * x


def ready_to_break(val_loss: Sequence[float]) -> bool:
    """The authors' ``utils.ready_to_break``: the last val loss is below each of the four before it (strictly).
    ``False`` with fewer than five values (where theirs would raise ``IndexError``)."""
    if len(val_loss) < 5:
        return False
    return all(val_loss[-1] < v for v in val_loss[-5:-1])


@dataclass(frozen=True)
class NotLearning:
    """The authors' "not learning" criterion (``utils.not_learning``, called by ``FMatrixRegressor.train_model``).

    Attributes:
        metric: the logged validation metric it reads (theirs: the val RE1, ``val/re1``: ≈ (x2ᵀ F x1)² / 2 pooled
            over the points of a batch, :class:`geo_transfer.metrics.RE1Pooled`; not the Sampson distance).
        at_share: checked once, at 0-based epoch ``int(num_epochs * at_share)`` (theirs: 2/5).
        window: the mean is ``sum(last window values) / window``, also when fewer values exist (as theirs: 100).
        threshold: the run is not learning when that mean is above this (theirs: 200).
    """

    metric: str = "val/re1"
    at_share: float = 0.4
    window: int = 100
    threshold: float = 200.0

    def met(self, values: Sequence[float]) -> bool:
        return sum(values[-self.window :]) / self.window > self.threshold


@dataclass
class StoppingState:
    """What the rule has seen: one val loss (and not-learning metric value) per epoch, the flag, the outcome."""

    val_loss: list[float] = field(default_factory=list)
    metric: list[float] = field(default_factory=list)
    flag: bool = False
    not_learning: bool | None = None
    stopped_epoch: int | None = None   # 1-based epoch after which the rule stopped the run
    stopped_by: str | None = None      # ready_to_break | not_learning


@dataclass(frozen=True)
class StoppingRule:
    """The authors' stopping rule for a budget of ``num_epochs`` (module docstring).

    Attributes:
        num_epochs: the budget ``N``.
        min_share: before 0-based epoch ``int(N * min_share)`` the flag is only raised past ``N``.
        not_learning: the F runs' criterion, or ``None`` (rigid).
        stops: ``False`` observes only (records ``not_learning``, never stops): for runs under another rule.
    """

    num_epochs: int
    min_share: float = 0.75
    not_learning: NotLearning | None = None
    stops: bool = True

    def update(self, state: StoppingState, val_loss: float, metric: float | None = None,
               epoch: int | None = None) -> str | None:
        """Add a validation; the reason to stop after it (``None``: go on).

        Args:
            epoch: the 0-based epoch just validated; ``None``: one validation per epoch (the authors' loop), so the
                number of validations so far. An observing rule (``stops=False``) may validate less often; it then
                checks the not-learning criterion at its first validation from ``int(N * at_share)`` on.
        """
        e = len(state.val_loss) if epoch is None else int(epoch)
        state.val_loss.append(float(val_loss))
        if metric is not None:
            state.metric.append(float(metric))
        n = self.num_epochs
        due = int(n * self.not_learning.at_share) if self.not_learning is not None else None
        if due is not None and state.not_learning is None and e >= due and state.metric:
            state.not_learning = self.not_learning.met(state.metric)
            if state.not_learning and self.stops:
                return self._stop(state, e, "not_learning")
        if not self.stops:
            return None
        if (e > int(n * self.min_share) and not_decreasing(state.val_loss, n)) or e > n:
            state.flag = True
        if state.flag and ready_to_break(state.val_loss):
            return self._stop(state, e, "ready_to_break")
        return None

    @staticmethod
    def _stop(state: StoppingState, e: int, why: str) -> str:
        state.stopped_epoch, state.stopped_by = e + 1, why
        return why

    def run(self, val_losses: Sequence[float], metric: Sequence[float] | None = None) -> StoppingState:
        """Apply the rule to a whole history (at most ``2 N`` epochs, the authors' loop): the state where it stops."""
        state = StoppingState()
        for e, loss in enumerate(val_losses[: 2 * self.num_epochs]):
            if self.update(state, loss, None if metric is None else metric[e]):
                break
        return state


class BudgetMonitor(L.Callback):
    """Applies a :class:`StoppingRule` after every validation of a run and keeps its state in every checkpoint.

    Reads ``val/loss`` and the not-learning metric from the trainer's logged metrics; under DDP every rank gets the
    same synchronised values and the decision is reduced over the ranks. :meth:`record` gives the ``training`` block
    of ``metrics.json``.
    """

    monitor = "val/loss"

    def __init__(self, rule: StoppingRule, unit: str = "epochs") -> None:
        self.rule, self.state, self.unit = rule, StoppingState(), unit  # unit: what the rule counts

    epochs_run = 0

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.epochs_run = trainer.current_epoch  # epochs completed, resumed ones included

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or trainer.testing:
            return
        logged = trainer.callback_metrics
        if self.monitor not in logged:
            raise ConfigError(f"the stopping rule reads {self.monitor}, which this run does not log")
        name = self.rule.not_learning.metric if self.rule.not_learning else None
        if name and name not in logged:
            raise ConfigError(f"the not-learning check reads {name}, which this run does not log (budget "
                              f"not_learning.metric; an F run logs val/re1)")
        metric = float(logged[name]) if name else None
        why = self.rule.update(self.state, float(logged[self.monitor]), metric,
                               None if self.rule.stops else trainer.current_epoch)
        stop = trainer.strategy.reduce_boolean_decision(why is not None, all=False)
        if stop:
            trainer.should_stop = True
            log.info("stopping rule: %s after epoch %d of a budget of %d", why or self.state.stopped_by,
                     len(self.state.val_loss), self.rule.num_epochs)

    def state_dict(self) -> dict[str, Any]:
        return {k: getattr(self.state, k) for k in StoppingState.__dataclass_fields__}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.state = StoppingState(**state_dict)

    def record(self) -> dict[str, Any]:
        """``{"epochs_budget", "epochs_run", "budget_unit", "stopping", "stopped_by", "not_learning"}`` for
        ``metrics.json``; on a step budget ``budget_unit`` is ``validations``: ``epochs_budget`` counts validation
        rounds (:func:`geo_transfer.run.budget.step_rounds`) and ``validations_run`` those done."""
        out = {"epochs_budget": self.rule.num_epochs, "epochs_run": self.epochs_run, "budget_unit": self.unit,
               "stopping": "authors" if self.rule.stops else "observed", "stopped_by": self.state.stopped_by,
               "not_learning": self.state.not_learning}
        if self.unit == "validations":
            out["validations_run"] = len(self.state.val_loss)
        return out
