"""Reading checkpoints written by ``train.py``, with one clear error for every way a file can be unusable.

A checkpoint carries two configs: ``geo_transfer_config``, the resolved config the network was built
from (what :func:`geo_transfer.training.evaluate` rebuilds), and ``geo_transfer_requested_config``, the
config as composed from the command line before the run adapted it (budget, cross-domain source), which
resuming compares with the new command line (:func:`geo_transfer.sweeps.config_differences`).
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch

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
