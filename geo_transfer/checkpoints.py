"""Writing checkpoints atomically, and reading those written by ``train.py`` with one clear error for every way a
file can be unusable.

A checkpoint carries two configs: ``geo_transfer_config``, the resolved config the network was built
from (what :func:`geo_transfer.training.evaluate` rebuilds), and ``geo_transfer_requested_config``, the
config as composed from the command line before the run adapted it (budget, cross-domain source), which
resuming compares with the new command line (:func:`geo_transfer.runs.config_differences`).
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from geo_transfer.errors import CheckpointError

CONFIG_KEY = "geo_transfer_config"
REQUESTED_KEY = "geo_transfer_requested_config"


def load_checkpoint(path: str | Path, key: str = "ckpt_path") -> dict:
    """Load a checkpoint safely (``weights_only=True``: tensors and plain containers only).

    Args:
        path: the checkpoint file.
        key: the config key or role that named the file, for the message (``ckpt_path``, ``init_ckpt``).

    Raises:
        CheckpointError: the file is missing, empty, truncated or otherwise unreadable, holds pickled Python
            objects, or was not written by geo_transfer's ``train.py``. The message names the file.
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(f"{key}={path}: checkpoint not found")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{key}={path}: the checkpoint file is empty (an interrupted copy or write?)")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive, whose directory is at the end
        raise CheckpointError(f"{key}={path}: cannot be read, the file is truncated or damaged (not a complete "
                              f"torch.save archive)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if "weights only" in first.lower() or "weights_only" in first.lower():
            raise CheckpointError(
                f"{key}={path}: refused, the file holds pickled Python objects besides tensors and plain "
                f"containers, and geo_transfer loads only those (code inside a checkpoint could run on load); "
                f"use a checkpoint written by train.py") from None
        raise CheckpointError(f"{key}={path}: cannot be read as a checkpoint ({first})") from None
    except (RuntimeError, EOFError, OSError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{key}={path}: cannot be read, the file is truncated or damaged ({first})") from None
    if not isinstance(ckpt, dict) or CONFIG_KEY not in ckpt or "state_dict" not in ckpt:
        raise CheckpointError(f"{key}={path} carries no {CONFIG_KEY!r}: it was not written by geo_transfer's train.py")
    return ckpt


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, through a temporary file and ``os.replace``.

    A job killed while writing ``last.ckpt`` (SIGKILL, a node failure, a SLURM time limit) then keeps
    the previous, complete file instead of a truncated one it could not resume from. A temporary file
    that a killed process left behind is removed by :func:`geo_transfer.runs.prepare_run`.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        path = Path(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            super().save_checkpoint(checkpoint, tmp, storage_options)
            os.replace(tmp, path)
        except BaseException:  # a failed or interrupted write leaves no temporary file behind
            tmp.unlink(missing_ok=True)
            raise
