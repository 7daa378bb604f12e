"""Stopping a run cleanly on a signal: SLURM's preemption and time limit, submitit's warning, ``kill``, Ctrl-C.

On ``SIGTERM`` (what SLURM and ``kill`` send), ``SIGUSR1``, ``SIGUSR2`` (submitit's ``--signal``, or the one
``SUBMITIT_PREEMPT_SIGNAL`` names) or ``SIGINT`` (Ctrl-C), a training run

1. finishes the optimizer step under way and writes ``checkpoints/last.ckpt`` at once; when that step is one that
   validates, the validation runs first and its own ``last.ckpt`` is the point to resume from (a checkpoint
   written before a step's validation would make Lightning skip that validation on resume);
2. writes ``interrupted.json`` (:class:`geo_transfer.run.record.InterruptedRecord`: the signal, the step, the checkpoint):
   the run is not a failure, and no ``failed.json`` is written;
3. exits with status 128 + the signal's number (143 for ``SIGTERM``, 138 for ``SIGUSR1``, 130 for ``SIGINT``),
   so a ``run && next`` chain or a scheduler sees that the run did not finish.

Outside training (data setup, test, baselines) the run stops at once, with the same record and status: nothing
there is worth waiting for, and every file is written atomically. Running the command again resumes from
``last.ckpt`` (``resume=true``, the default) to the same final metrics as an uninterrupted run.

Schedulers. Under submitit (``hydra/launcher=slurm``, ``submitit_local``), submitit's own handler of its signal
(``SIGUSR2``: checkpoint the job and requeue it with ``scontrol requeue``, counting ``max_num_timeout``) runs after
the checkpoint and the record are written, and its exit stands; its handler of ``SIGTERM`` only logs, and runs too.
Lightning's own SLURM auto-requeue is turned off (:func:`cluster_plugins`): it would requeue on ``SIGUSR1`` a
second time, beside submitit, and write ``hpc_ckpt_*.ckpt`` into the working directory, which a later run there
would load in place of ``last.ckpt`` without the config check of :func:`geo_transfer.run.resume.prepare_run`; its
``SIGTERM`` flag is not used either (it stops mid-validation). Under DDP the ranks agree on the step to stop at.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
from pathlib import Path
from typing import Any

import lightning as L
import torch

from geo_transfer.run.lock import is_global_zero
from geo_transfer.run.record import INTERRUPTED_FILE, InterruptedRecord

log = logging.getLogger(__name__)


def stop_signals() -> tuple[signal.Signals, ...]:
    """The signals that stop a run: ``SIGTERM``, ``SIGUSR1``, submitit's preemption signal (``SIGUSR2`` unless
    ``SUBMITIT_PREEMPT_SIGNAL`` names another) and ``SIGINT``."""
    submitit = getattr(signal, "SIG" + os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2"), signal.SIGUSR2)
    return tuple(dict.fromkeys((signal.SIGTERM, signal.SIGUSR1, submitit, signal.SIGINT)))


class RunInterrupted(SystemExit):
    """The run stopped on a signal: exits with status 128 + the signal's number, after the record is written.

    A ``SystemExit``: neither Lightning nor Hydra treat it as an error to report, and nothing records it as a
    failure.
    """

    def __init__(self, signum: int, step: int | None = None, checkpoint: Path | None = None) -> None:
        super().__init__(128 + int(signum))
        self.signum, self.step, self.checkpoint = int(signum), step, checkpoint

    def __str__(self) -> str:
        at = f" after step {self.step}" if self.step is not None else ""
        return f"interrupted by {signal.Signals(self.signum).name}{at}"


def cluster_plugins() -> list:
    """Trainer plugins for the cluster: under SLURM, Lightning's environment without its auto-requeue (see
    the module docstring); nothing elsewhere."""
    from lightning.fabric.plugins.environments import SLURMEnvironment

    return [SLURMEnvironment(auto_requeue=False)] if SLURMEnvironment.detect() else []


class StopOnSignal(L.Callback):
    """Turn a stop signal into a checkpoint, an ``interrupted.json`` and :class:`RunInterrupted` (module docstring).

    Used as a context manager around the whole run (signal handlers installed on entry, the previous ones put
    back on exit) and as a Lightning callback of its Trainer (the checkpoint at the end of the step under way).

    Args:
        run_dir: the run directory (``interrupted.json``).
        last_ckpt: where the resume checkpoint goes (``checkpoints/last.ckpt``).
    """

    def __init__(self, run_dir: Path, last_ckpt: Path | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.last_ckpt = Path(last_ckpt) if last_ckpt is not None else None
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}
        self._training = False  # in fit: wait for the end of the step; elsewhere: stop at once
        self._stopping = False
        self._after_validation = False

    # --- signal handlers --------------------------------------------------------------------------------------

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in stop_signals():
                self._previous[sig] = signal.getsignal(sig)
                signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
        self._previous = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:  # a second signal while stopping: Ctrl-C again means now
            if signum == signal.SIGINT and not self._stopping:
                raise KeyboardInterrupt
            log.warning("%s received again: already stopping", signal.Signals(signum).name)
            return
        self.signum = signum
        if self._training:
            log.warning("%s received: stopping after this step, with a checkpoint", signal.Signals(signum).name)
        else:
            log.warning("%s received: stopping", signal.Signals(signum).name)
            self.stop(None, save=False)

    def stop(self, trainer: L.Trainer | None, save: bool) -> None:
        """Write the checkpoint (``save``) and the record, run a scheduler's own handler, and raise
        :class:`RunInterrupted`."""
        self._stopping = True
        signum = self.signum if self.signum is not None else signal.SIGTERM
        step, checkpoint = None, None
        if trainer is not None and self.last_ckpt is not None:
            step = trainer.global_step
            if save:
                trainer.save_checkpoint(self.last_ckpt)  # every rank: the strategy gathers what it needs
            checkpoint = self.last_ckpt if self.last_ckpt.is_file() else None
        elif self.last_ckpt is not None and self.last_ckpt.is_file():
            checkpoint = self.last_ckpt  # outside training: the last checkpoint written is where a re-run resumes
            step = _step_of(self.last_ckpt)
        stopped = RunInterrupted(signum, step, checkpoint)
        if is_global_zero():
            try:
                InterruptedRecord(signal=signal.Signals(signum).name, step=step,
                                       checkpoint=str(checkpoint) if checkpoint else None,
                                       host=socket.gethostname(), pid=os.getpid(),
                                       time=time.strftime("%Y-%m-%dT%H:%M:%S")).write(self.run_dir)
            except OSError as e:
                log.warning("cannot write %s: %s", self.run_dir / INTERRUPTED_FILE, e)
        log.warning("run %s %s%s: running it again resumes from there", self.run_dir, stopped,
                    f", checkpoint {checkpoint}" if checkpoint else "")
        self._chain(signum)
        raise stopped

    def _chain(self, signum: int) -> None:
        """Run the handler that was installed before this one (submitit's requeue), now that the checkpoint is
        written; Python's own ``SIGINT`` handler (``KeyboardInterrupt``) and the defaults are not run."""
        previous = self._previous.get(signum)
        if callable(previous) and previous is not signal.default_int_handler:
            previous(signum, None)

    # --- Lightning hooks --------------------------------------------------------------------------------------

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._training = True
        # Lightning installs its own SIGTERM handler after on_fit_start; ours replaces it (its flag would stop
        # the run in the middle of a validation, without a checkpoint). Lightning puts back the handlers it
        # found, ours, when fit ends.
        if self._previous and threading.current_thread() is threading.main_thread():
            for sig in self._previous:
                signal.signal(sig, self._handle)

    def on_fit_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self._training = False
        if self.signum is not None and not self._stopping:  # arrived after the last step: stop now
            self.stop(None, save=False)

    def on_exception(self, trainer: L.Trainer, pl_module: L.LightningModule, exception: BaseException) -> None:
        self._training = False

    def on_train_batch_end(self, trainer: L.Trainer, *args: Any) -> None:
        if not self._requested(trainer):
            return
        if trainer.fit_loop.epoch_loop._should_check_val_fx(trainer.fit_loop._data_fetcher):
            self._after_validation = True  # the validation of this step writes the checkpoint to resume from
            return
        self.stop(trainer, save=True)

    def on_train_batch_start(self, trainer: L.Trainer, *args: Any) -> None:
        if self._after_validation and self._saved_at_validation(trainer):
            self.stop(trainer, save=False)

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._requested(trainer):
            self.stop(trainer, save=not (self._after_validation and self._saved_at_validation(trainer)))
        self._training = False  # from here on a signal stops the run at once

    def _requested(self, trainer: L.Trainer) -> bool:
        """Whether any rank received a stop signal (one all-reduce per step under DDP)."""
        asked = self.signum is not None
        if trainer.world_size > 1:
            asked = bool(trainer.strategy.reduce_boolean_decision(asked, all=False))
            if asked and self.signum is None:
                self.signum = signal.SIGTERM
        return asked

    def _saved_at_validation(self, trainer: L.Trainer) -> bool:
        """Whether a checkpoint callback without a monitor wrote ``last_ckpt`` at this step's validation."""
        return any(getattr(cb, "monitor", "") is None
                   and Path(cb.dirpath or "") / f"{cb.filename}.ckpt" == self.last_ckpt
                   and getattr(cb, "_last_global_step_saved", -1) == trainer.global_step
                   for cb in trainer.checkpoint_callbacks)


def _step_of(path: Path) -> int | None:
    """The optimizer step a checkpoint was written at (read lazily: ``mmap``), for the record only."""
    try:
        return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["global_step"])
    except Exception:  # noqa: BLE001 (the record only; a resume reads the file again and reports what is wrong)
        return None
