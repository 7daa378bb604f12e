"""Stopping a run on a non-finite value, so that a diverged run never writes a ``metrics.json``.

:class:`StopOnNonFinite` raises :class:`~geo_transfer.errors.NonFiniteError` (one ``error:`` line, exit 2; the
run leaves ``failed.json``) naming the stage, the optimizer step and the value, when

- a training loss is NaN or infinite (checked every ``trainer.log_every_n_steps`` steps, before every validation
  and at the end of training, without a device sync at every step; the first bad step is the one named);
- a prediction of a validation or test batch is (checked per batch: the metrics skip non-finite per-pair values by
  design, e.g. a pair without correspondences, so a diverged prediction would otherwise vanish from a mean);
- the validation or test loss is (checked at the end of the stage, before its checkpoints are written).

Learning rates and loss weights outside the ranges a run can train with are refused before anything starts
(:mod:`geo_transfer.run.schema`).
"""

from __future__ import annotations

from typing import Any

import lightning as L
import torch

from geo_transfer.errors import NonFiniteError


class StopOnNonFinite(L.Callback):
    """Raise :class:`NonFiniteError` on a non-finite loss or prediction (module docstring).

    Args:
        every: check the training losses every this many steps (``None``: ``trainer.log_every_n_steps``).
    """

    def __init__(self, every: int | None = None) -> None:
        self.every = every
        self._losses: list[tuple[int, torch.Tensor]] = []

    # --- training ---------------------------------------------------------------------------------------------

    def on_train_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, *args: Any) -> None:
        loss = outputs.get("loss") if isinstance(outputs, dict) else outputs
        if isinstance(loss, torch.Tensor):
            self._losses.append((trainer.global_step, loss.detach()))
        every = self.every or max(1, int(trainer.log_every_n_steps or 1))
        if len(self._losses) >= every:
            self._check_losses(trainer, pl_module)

    def on_validation_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._check_losses(trainer, pl_module)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._check_losses(trainer, pl_module)

    def _check_losses(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        losses, self._losses = self._losses, []
        if not losses:
            return
        values = torch.stack([v.float().reshape(()) for _, v in losses])
        finite = torch.isfinite(values)
        if bool(finite.all()):  # one sync for the steps since the last check
            return
        first = int((~finite).nonzero()[0, 0])
        raise NonFiniteError(_message("training loss", values[first].item(), losses[first][0], pl_module))

    # --- validation and test ----------------------------------------------------------------------------------

    def on_validation_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                                batch_idx: int, dataloader_idx: int = 0) -> None:
        self._check_prediction("validation", outputs, batch_idx, trainer, pl_module)

    def on_test_batch_end(self, trainer: L.Trainer, pl_module: L.LightningModule, outputs: Any, batch: Any,
                          batch_idx: int, dataloader_idx: int = 0) -> None:
        self._check_prediction("test", outputs, batch_idx, trainer, pl_module)

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.sanity_checking:
            self._check_logged("val", "validation", trainer, pl_module)

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._check_logged("test", "test", trainer, pl_module)

    @staticmethod
    def _check_prediction(stage: str, pred: Any, batch_idx: int, trainer: L.Trainer,
                          pl_module: L.LightningModule) -> None:
        if not isinstance(pred, torch.Tensor) or bool(torch.isfinite(pred).all()):
            return
        value = pred.detach().flatten()[~torch.isfinite(pred.detach().flatten())][0].item()
        raise NonFiniteError(_message(f"{stage} prediction (batch {batch_idx})", value, trainer.global_step,
                                      pl_module))

    @staticmethod
    def _check_logged(prefix: str, stage: str, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        loss = trainer.callback_metrics.get(f"{prefix}/loss")
        if loss is not None and not bool(torch.isfinite(torch.as_tensor(loss)).all()):
            raise NonFiniteError(_message(f"{stage} loss", float(loss), trainer.global_step, pl_module))


def _message(what: str, value: float, step: int, pl_module: L.LightningModule) -> str:
    """The one line of a non-finite value: what, which value, when, and what to try."""
    lr = (getattr(pl_module, "optim_cfg", None) or {}).get("lr")
    weights = {k: v for k, v in (getattr(getattr(pl_module, "task", None), "loss_cfg", None) or {}).items()
               if k in ("alpha", "beta")}
    knobs = [f"a smaller optim.lr (now {lr:g})" if isinstance(lr, int | float) else "a smaller optim.lr"]
    if weights:
        knobs.append("smaller loss weights (" + ", ".join(f"task.loss.{k}={v:g}" for k, v in weights.items()) + ")")
    knobs.append("trainer.gradient_clip_val=1.0")
    return (f"the {what} is {value} at step {step}: the run diverged and its result would be wrong, so it stops "
            f"without metrics.json; try {', or '.join(knobs)}")
