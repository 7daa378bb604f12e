"""Checkpoint files: written atomically with a free-space check (:class:`AtomicCheckpointIO`), ``last.ckpt`` of the
weights at the end of training (:class:`FinalCheckpoint`), and the checkpoint callbacks' bookkeeping of a run
directory that was moved or copied (:class:`RestoreCheckpointPaths`).

Reading a checkpoint, and the configs it stores, is :mod:`geo_transfer.run.stored_config`.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.plugins.io import TorchCheckpointIO

from geo_transfer.errors import DataError, is_no_space, no_space_error

log = logging.getLogger(__name__)

class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, through a temporary file beside the target and ``os.replace``.

    A job killed while writing ``last.ckpt`` (SIGKILL, a node failure, a SLURM time limit) then keeps
    the previous, complete file instead of a truncated one it could not resume from. A temporary file
    that a killed process left behind is removed by :func:`geo_transfer.run.resume.prepare_run`.

    The temporary file is in the checkpoint's own directory, so the rename needs no copy: Lightning's own writer
    builds the whole file in memory and stages it in the system's temporary directory, so a checkpoint needed its
    space twice, on two file systems. Before writing, the directory's free space is checked against the
    checkpoint's size; a full disk stops the run with one :class:`~geo_transfer.errors.DataError` naming the
    directory and the space needed.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        need = checkpoint_bytes(checkpoint)
        if shutil.disk_usage(path.parent).free < need:
            raise _no_space(path, need)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            with open(tmp, "wb") as f:
                torch.save(checkpoint, f)
            os.replace(tmp, path)
        except BaseException as e:  # a failed or interrupted write leaves no temporary file behind
            tmp.unlink(missing_ok=True)
            if is_no_space(e):
                raise _no_space(path, need) from None
            raise


def checkpoint_bytes(checkpoint: Any) -> int:
    """The bytes of the tensors in a checkpoint (nested containers): about the size of its file."""
    if isinstance(checkpoint, torch.Tensor):
        return checkpoint.numel() * checkpoint.element_size()
    if isinstance(checkpoint, dict):
        return sum(checkpoint_bytes(v) for v in checkpoint.values())
    if isinstance(checkpoint, (list, tuple)):
        return sum(checkpoint_bytes(v) for v in checkpoint)
    return 0


def _no_space(path: Path, need: int) -> DataError:
    return no_space_error(path, "checkpoint", need, "free some space there, or give the run a directory on a larger "
                                                    "disk (hydra.run.dir, paths.log_dir)")


class FinalCheckpoint(L.Callback):
    """When training ends, every checkpoint callback without a monitor (``last.ckpt``, conf/callbacks/default.yaml
    ``last``) saves the weights as they are, unless it saved at this very step.

    Those callbacks save at each validation only, so a run whose ``trainer.max_steps`` is not a multiple of
    ``trainer.val_check_interval`` kept the weights of its last validation in ``last.ckpt``, and ``test.ckpt=last``
    (the authors' protocol: the model at the end of training) tested them, throwing the later steps away; a run
    shorter than one interval had no checkpoint at all (nothing to resume its test from, nothing for
    ``evaluate.py``). The saving is Lightning's own (the file names, the callback's record, its rule against
    saving twice at one step), through :class:`AtomicCheckpointIO`."""

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        for cb in trainer.checkpoint_callbacks:
            if (isinstance(cb, ModelCheckpoint) and cb.monitor is None and cb.save_top_k != 0
                    and not cb._should_skip_saving_checkpoint(trainer)):
                cb._save_none_monitor_checkpoint(trainer, cb._monitor_candidates(trainer))
                log.info("the weights at the end of training (step %d): %s", trainer.global_step,
                         cb.best_model_path)


# --- a run directory that was moved or copied ------------------------------------------------------------------

#: The keys of a ``ModelCheckpoint`` state that hold paths of checkpoint files.
_PATH_KEYS = ("best_model_path", "kth_best_model_path", "last_model_path")


def moved_checkpoint_states(ckpt: dict, dirpath: str | Path) -> dict[str, dict]:
    """The ``ModelCheckpoint`` states of a checkpoint written in another directory than ``dirpath``, by
    callback state key: a run directory that was moved or copied since (``mv``, ``cp -r``, a new
    ``hydra.run.dir``)."""
    dirpath = str(dirpath)
    return {key: state for key, state in (ckpt.get("callbacks") or {}).items()
            if isinstance(state, dict) and "best_model_path" in state and state.get("dirpath") not in (None, dirpath)}


def relocate_state(state: dict, dirpath: str | Path) -> dict:
    """A ``ModelCheckpoint`` state with every file it names moved from its ``dirpath`` into ``dirpath``, by file
    name (best, k-th best, last, the top-k table). Lightning restores the best score and the top-k table only
    when the directory is the one they were written in; without them a resumed run would write ``best-v1.ckpt``
    beside the real best and test the wrong one."""
    new = str(dirpath)

    def move(p: Any) -> Any:
        return str(Path(new) / Path(p).name) if p else p

    out = dict(state, dirpath=new)
    for key in _PATH_KEYS:
        if key in out:
            out[key] = move(out[key])
    if isinstance(out.get("best_k_models"), dict):
        out["best_k_models"] = {move(k): v for k, v in out["best_k_models"].items()}
    return out


def missing_after_move(ckpt: dict, dirpath: str | Path) -> list[str]:
    """The checkpoint files a moved run's checkpoint names (its best, its top-k) that ``dirpath`` lacks."""
    missing = []
    for state in moved_checkpoint_states(ckpt, dirpath).values():
        moved = relocate_state(state, dirpath)
        for p in [moved.get("best_model_path"), *(moved.get("best_k_models") or {})]:
            if p and not Path(p).is_file() and p not in missing:
                missing.append(p)
    return missing


class RestoreCheckpointPaths(L.Callback):
    """On resume, move the checkpoint callbacks' bookkeeping to where the run directory is now
    (:func:`relocate_state`), before Lightning restores it; :func:`geo_transfer.run.resume.prepare_run` has checked
    that the files it names are there."""

    def on_load_checkpoint(self, trainer: L.Trainer, pl_module: L.LightningModule, checkpoint: dict) -> None:
        states = checkpoint.get("callbacks") or {}
        for cb in trainer.checkpoint_callbacks:
            state = states.get(cb.state_key)
            dirpath = getattr(cb, "dirpath", None)
            if isinstance(state, dict) and dirpath and state.get("dirpath") not in (None, dirpath):
                log.info("checkpoints written in %s, resumed in %s", state["dirpath"], dirpath)
                states[cb.state_key] = relocate_state(state, dirpath)
