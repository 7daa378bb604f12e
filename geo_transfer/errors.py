"""The project's own error types: input a user can fix (a config value, a data file, a checkpoint).

Each is a ``ValueError``, so callers that catch ``ValueError`` keep working. Every command line prints any of them
as one ``error:`` line and exits with status 2 (:func:`report_user_error`, :func:`run_command`): ``train.py`` and
``evaluate.py`` through :mod:`geo_transfer.run.cli`, ``python -m geo_transfer.results``, ``… .run.sweeps
plan``, ``… .data``, ``… .models.backbones`` and ``… .demo``. Everything else keeps its traceback and exits with
status 1: that is a bug to see.
"""

from __future__ import annotations

import errno
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

#: Exit status of a command stopped by bad input (as argparse exits for bad arguments); a bug exits with 1.
USER_ERROR_STATUS = 2


class GeoTransferError(ValueError):
    """Bad input that the message names (the key, file or directory) together with what was expected."""


class ConfigError(GeoTransferError):
    """A config value that cannot give a right result: out of range, of the wrong type, unknown or
    disagreeing with another key or with the run directory it is used in."""


class DataError(GeoTransferError):
    """A data file that cannot be read completely, or a cache or output directory that cannot be written."""


class CheckpointError(GeoTransferError):
    """A checkpoint that is missing, truncated, empty, not written by ``train.py``, or refused as unsafe."""


class NonFiniteError(GeoTransferError):
    """A loss or prediction that became NaN or infinite while a run trained, validated or tested: the run
    diverged (a learning rate or loss weight too large for it) and its result would be wrong."""


class DataNotFoundError(DataError, FileNotFoundError):
    """A data file or folder that does not exist (the message names the path and the layout expected); still a
    ``FileNotFoundError`` for callers that catch that."""


class DataKeyError(DataError, KeyError):
    """An entry that a data file lacks (a frame missing from a camera file); still a ``KeyError``, as indexing a
    mapping raises."""

    __str__ = BaseException.__str__  # the message as written, not KeyError's quoted repr of it


def is_no_space(error: BaseException) -> bool:
    """Whether ``error`` is a full disk: no space or no inode left (``ENOSPC``), or a quota reached (``EDQUOT``)."""
    return isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT)


def no_space_error(path: str | Path, what: str, need: int | None, fix: str) -> DataError:
    """The one error of a write that found its disk full: the directory, the file (``what`` it is), the space it
    needs (``need`` bytes, when known) and the space free there now, and ``fix``, what to do."""
    path = Path(path)
    try:
        free = _size(shutil.disk_usage(path.parent).free)
    except OSError:
        free = "no space"
    needs = f"it needs about {_size(need)} and {free} are free" if need is not None else f"{free} are free"
    return DataError(f"no space left in {path.parent} for {what} {path.name}: {needs}; {fix}")


def _size(n: int) -> str:
    return f"{n / 2**20:.0f} MiB" if n >= 2**20 else f"{n / 2**10:.0f} KiB"


def report_user_error(error: GeoTransferError) -> int:
    """Print ``error`` as one ``error: <message>`` line on stderr; returns :data:`USER_ERROR_STATUS`."""
    print(f"error: {error}", file=sys.stderr)
    return USER_ERROR_STATUS


def run_command(command: Callable[[], int]) -> int:
    """The exit status of a command line's body ``command``, or :data:`USER_ERROR_STATUS` (with one ``error:``
    line) when it stops on bad input (:class:`GeoTransferError`). Any other exception propagates with its
    traceback (status 1): that is a bug, not the user's input."""
    try:
        return command()
    except GeoTransferError as e:
        return report_user_error(e)
