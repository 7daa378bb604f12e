"""The project's own error types: input a user can fix (a config value, a data file, a checkpoint).

Each is a ``ValueError``, so callers that catch ``ValueError`` keep working; ``train.py`` and
``evaluate.py`` print any of them as one ``error:`` line and exit with status 2 (see
:mod:`geo_transfer.cli`). Everything else keeps its traceback: that is a bug to see.
"""

from __future__ import annotations


class GeoTransferError(ValueError):
    """Bad input that the message names (the key, file or directory) together with what was expected."""


class ConfigError(GeoTransferError):
    """A config value that cannot give a right result: out of range, of the wrong type, unknown or
    disagreeing with another key or with the run directory it is used in."""


class DataError(GeoTransferError):
    """A data file that cannot be read completely, or a cache or output directory that cannot be written."""


class CheckpointError(GeoTransferError):
    """A checkpoint that is missing, truncated, empty, not written by ``train.py``, or refused as unsafe."""


class DataNotFoundError(DataError, FileNotFoundError):
    """A data file or folder that does not exist (the message names the path and the layout expected); still a
    ``FileNotFoundError`` for callers that catch that."""


class DataKeyError(DataError, KeyError):
    """An entry that a data file lacks (a frame missing from a camera file); still a ``KeyError``, as indexing a
    mapping raises."""

    __str__ = BaseException.__str__  # the message as written, not KeyError's quoted repr of it
