"""The run record: the schema of ``metrics.json``, ``failed.json`` and ``interrupted.json``, their writer and their
reader, side by side, so the format cannot drift. This docstring is the one description of the record.

Every other module (training, sweeps, the launchers, ``results/``, the CLI) writes and reads a run's records
through this one; it imports neither torch nor Lightning, so ``geo_transfer.results`` stays light. It is over 400
lines because the schema (this docstring), the three record types and their checks on reading are one concern.

Run directory
-------------
A single run lives in ``hydra.run.dir``; a sweep job in ``<sweep dir>/<run name>`` (:func:`geo_transfer.run.naming.run_name`,
:func:`~geo_transfer.run.naming.sweep_dir_name`). Inside it::

    .hydra/config.yaml, overrides.yaml   written by Hydra when the job starts
    checkpoints/best.ckpt, last.ckpt      written atomically (geo_transfer.run.checkpoints.AtomicCheckpointIO)
    metrics.json                          the run record, written last: the run is complete
    failed.json                           the failure record of a run that raised (removed when it runs again)
    interrupted.json                      the record of a run stopped by a signal (removed when it runs again)
    run.lock                              held while a process runs in the directory (:class:`geo_transfer.run.lock.RunLock`)

``metrics.json`` (:class:`RunRecord`)
-------------------------------------
One JSON object. Every key below is written (``null`` where unknown or not applicable); a reader treats a missing
key as ``null`` and ignores keys it does not know. Only ``test`` is required: a ``metrics.json`` without a ``test``
object does not count as a completed run.

====================== ============= =================================================================================
key                    type          meaning
====================== ============= =================================================================================
task                   str           ``rigid`` or ``fmatrix``
data                   str           data module name (``kitti``, ``flyingthings``, ``imagenette``, ``sample``)
pairing                str | null    how F pairs are made (``stereo``, ``sequential``...); null for rigid pairs
backbone               str | null    registry name; null for a baseline evaluation
family                 str | null    ``cnn`` or ``vit``
n_train                int           training pairs (0 for zero-shot)
split                  int | null    which random training subset (``data.split``)
seed                   int | null    ``seed``
freeze_blocks          int | null    ``backbone.freeze_blocks``
frozen                 bool | null   ``backbone.frozen``
finetune               str | null    ``full``, ``head_conv``, ``head`` or ``lora``
lora                   object | null with ``finetune=lora``: ``{"rank": int, "alpha": number, "dropout": number,
                                     "target_modules": [str], "adapted": int, "adapter_params": int}`` (the
                                     adapters; ``params.trainable`` counts them with the encoder and head)
encoder                object | null ``{"inputs": str, "features": str}``
source                 str | null    the dataset a cross-domain run's ``init_ckpt`` was trained on
zero_shot              bool | null   tested without training
params                 object | null ``{"backbone": int, "trainable": int, "total": int}`` parameter counts
weights                object | null ``{"pretrained": bool, "file": str | null, "sha256": str | null}`` (and
                                     ``converted_from`` for packaged weights, ``source`` from the file's
                                     provenance record): the weights' file
skipped_pairs          object | null ``{reason: int}`` pairs a data module left out at setup (null: none)
test_skipped_no_points int | null    F test pairs left out of every score (too few GT-consistent points)
subset_mode            str | null    how F training pairs were drawn (``data.subset_mode``)
ratio                  number | null ``data.ratio``: the share of each sequence the training windows take (the
                                     authors' size axis; ``n_train`` is the pairs it gave); null for ``data.n``
test                   object        ``{metric: number}`` test metrics in the task's units (``sed``, ``ad``,
                                     ``sampson`` in pixels; ``shift_l2_px`` in pixels, ``angle_mae_deg`` in degrees;
                                     ``loss``); with ``test.passes > 1`` the mean, ``<metric>_std`` and ``passes``
val_best               object | null ``{metric: number}``: the checkpoint monitor's best validation value (the
                                     checkpoint tested with ``test.ckpt=best``), e.g. ``{"sed": 1.9}``
baselines              object | null ``{baseline: {metric: number}}`` on the same test pairs
training               object | null the training length and stopping (``budget.mode=epochs``, or a step budget
                                     under the authors' rule, ``budget_unit: validations``):
                                     ``{"epochs_budget": int, "epochs_run": int, "budget_unit": "epochs" |
                                     "validations", "stopping": "authors" | "observed",
                                     "stopped_by": "ready_to_break" | "not_learning" | null, "not_learning": bool |
                                     null}``; ``not_learning`` is the authors' criterion, checked once at 2/5 of the
                                     budget (null: not reached, or not an F run) whatever the stopping rule
retry_of               str | null    the run directory (name) whose not-learning result this run, with the next
                                     seed of ``retry.seeds``, replaces (:func:`geo_transfer.run.sweeps.retry_dir`)
checkpoint             str | null    the checkpoint tested (or evaluated)
baseline               str | null    the baseline an ``evaluate.py baseline=...`` run scored
overrides              list | null   the Hydra overrides of the run
run_dir                str | null    the run directory when written (readers use where they found the file)
wall_time_s            number | null seconds from start to the record (training runs)
config                 object | null the resolved config as requested, which a later run in this directory is
                                     compared with before it is skipped (:func:`geo_transfer.run.resume.config_differences`)
====================== ============= =================================================================================

Every number is finite: the files are strict JSON (no ``NaN`` or ``Infinity``). A metric with no value (no pair
counted, e.g. every test pair lacked correspondences) is written as ``null``; a non-finite loss or prediction stops
the run before it writes a record (:mod:`geo_transfer.run.finite`). A record that holds ``NaN`` or ``Infinity`` (written
before that rule) is read as non-finite (:class:`NonFiniteRecordError`), never as a completed run.

``failed.json`` (:class:`FailureRecord`)
----------------------------------------
``{"exception": "Type: message", "traceback": str, "overrides": [str], "config": object, "result": object | null}``
(the config unresolved). ``result`` is what a run measured when its ``metrics.json`` could not be written (a full
disk): ``{"test", "val_best", "baselines", "checkpoint"}`` as in ``metrics.json``; null otherwise.

``interrupted.json`` (:class:`InterruptedRecord`)
-------------------------------------------------
``{"signal": "SIGTERM", "step": int | null, "checkpoint": str | null, "host": str, "pid": int, "time": str}``: the
run was stopped by a signal (preemption, a time limit, ``kill``, Ctrl-C) after saving ``checkpoint`` at optimizer
step ``step``; it is not a failure, and running it again resumes from that checkpoint
(:mod:`geo_transfer.run.preemption`).

Writes go through a temporary file and ``os.replace``, so a reader never sees a half-written record.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from geo_transfer.errors import ConfigError, DataError, is_no_space, no_space_error

log = logging.getLogger(__name__)

METRICS_FILE = "metrics.json"
FAILED_FILE = "failed.json"
INTERRUPTED_FILE = "interrupted.json"


class RecordError(DataError):
    """A ``metrics.json`` or ``failed.json`` that cannot be read as a record; the message names the file."""


class UnwrittenRecordError(DataError):
    """A ``metrics.json`` that could not be written (a full disk). ``result`` is what the run measured
    (:meth:`RunRecord.result`), which ``failed.json`` keeps; the message names the directory, the space and the test
    metrics."""

    def __init__(self, message: str, result: dict[str, Any]) -> None:
        super().__init__(message)
        self.result = result


class NonFiniteRecordError(RecordError):
    """A ``metrics.json`` holding ``NaN`` or ``Infinity`` (a diverged run recorded before runs stopped on
    non-finite values): not a completed run; the message names the file and the keys."""



# --- writing and reading JSON ------------------------------------------------------------------


def write_json(path: Path, data: Mapping[str, Any]) -> None:
    """Write ``data`` as strict JSON through a temporary file, so a reader never sees a half-written file.

    Tensors and numpy scalars become numbers (a one-element tensor) or lists; anything else unknown its ``str``.

    Raises:
        ValueError: ``data`` holds a ``NaN`` or infinite number (the file would not be strict JSON); nothing is
            written.
        DataError: the disk is full (:func:`~geo_transfer.errors.no_space_error`: the directory and the space);
            nothing is written, an earlier file at ``path`` is kept.
    """
    path = Path(path)
    text = json.dumps(data, indent=2, default=_json_default, allow_nan=False) + "\n"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException as e:  # a failed write leaves no temporary file behind
        tmp.unlink(missing_ok=True)
        if is_no_space(e):
            raise no_space_error(path, "the record", len(text.encode()), "free some space there, or give the run a "
                                 "directory on a larger disk (hydra.run.dir)") from None
        raise


def _json_default(x: Any) -> Any:
    if hasattr(x, "numel") and hasattr(x, "tolist"):  # a torch tensor (torch is not imported here)
        return x.item() if x.numel() == 1 else x.tolist()
    if hasattr(x, "item"):
        return x.item()
    return str(x)


def read_json(path: Path) -> Any:
    """Parse a JSON file.

    Raises:
        RecordError: invalid JSON (the message names the file, line and column) or not UTF-8 text.
        OSError: the file cannot be opened.
    """
    try:
        return json.loads(Path(path).read_text())
    except json.JSONDecodeError as err:
        raise RecordError(f"{path}: invalid JSON at line {err.lineno} column {err.colno}: {err.msg}") from err
    except UnicodeDecodeError as err:
        raise RecordError(f"{path}: not UTF-8 text ({err})") from err


def read_object(path: Path) -> Mapping[str, Any]:
    """Parse a JSON file that must hold an object (a record).

    Raises:
        RecordError: invalid JSON, not UTF-8, or not a JSON object (the message names the file).
        OSError: the file cannot be opened.
    """
    data = read_json(path)
    if not isinstance(data, Mapping):
        raise RecordError(f"{path}: expected a JSON object")
    return data


# --- the records -------------------------------------------------------------------------------

# How each typed key of a record is checked on reading; keys not listed are taken as they are.
_INTEGERS = ("n_train", "split", "seed", "freeze_blocks", "test_skipped_no_points")
_NUMBERS = ("wall_time_s", "ratio")
_METRIC_BLOCKS = ("test", "val_best")
_MAPPINGS = ("encoder", "params", "weights", "skipped_pairs", "baselines", "config", "training")


@dataclass
class RunRecord:
    """The content of ``metrics.json`` (the schema, with types and units, is in the module docstring)."""

    test: dict[str, float]
    task: str | None = None
    data: str | None = None
    pairing: str | None = None
    backbone: str | None = None
    family: str | None = None
    n_train: int | None = None
    split: int | None = None
    seed: int | None = None
    freeze_blocks: int | None = None
    frozen: bool | None = None
    finetune: str | None = None
    lora: dict[str, Any] | None = None
    encoder: dict[str, str] | None = None
    source: str | None = None
    zero_shot: bool | None = None
    params: dict[str, int] | None = None
    weights: dict[str, Any] | None = None
    skipped_pairs: dict[str, int] | None = None
    test_skipped_no_points: int | None = None
    subset_mode: str | None = None
    ratio: float | None = None
    val_best: dict[str, float] | None = None
    baselines: dict[str, dict[str, float]] | None = None
    training: dict[str, Any] | None = None
    retry_of: str | None = None
    checkpoint: str | None = None
    baseline: str | None = None
    overrides: list[str] | None = None
    run_dir: str | None = None
    wall_time_s: float | None = None
    config: dict[str, Any] | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        """The record as written to ``metrics.json``: every key, ``test`` after the identifying ones.

        A metric without a value (``NaN``: no pair was counted) is ``null``, so the file is strict JSON.
        """
        d = asdict(self)
        d["test"] = _no_value_as_null(d["test"], "test")
        d["val_best"] = _no_value_as_null(d["val_best"], "val_best")
        if d["baselines"]:
            d["baselines"] = {b: _no_value_as_null(m, f"baselines.{b}") for b, m in d["baselines"].items()}
        test = d.pop("test")
        order = [f.name for f in fields(self)]
        out = {k: d[k] for k in order[1 : order.index("val_best")]}
        out["test"] = test
        out.update({k: d[k] for k in order[order.index("val_best"):]})
        return out

    def write(self, run_dir: Path) -> Path:
        """Write ``<run_dir>/metrics.json`` atomically; returns its path.

        Raises:
            UnwrittenRecordError: the disk is full; the error holds the test result (:meth:`result`), and its
                message the test metrics, so neither is lost with the file.
        """
        path = Path(run_dir) / METRICS_FILE
        d = self.to_dict()
        try:
            write_json(path, d)
        except DataError as e:
            numbers = ", ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in d["test"].items())
            raise UnwrittenRecordError(f"{e}. The test result it would have held: {numbers} (all of it in "
                                       f"{FAILED_FILE}, when that could be written)", self.result()) from None
        return path

    def result(self) -> dict[str, Any]:
        """What a run measured, without its description: ``test``, ``val_best``, ``baselines``, ``checkpoint``."""
        d = self.to_dict()
        return {k: d[k] for k in ("test", "val_best", "baselines", "checkpoint")}

    @classmethod
    def from_dict(cls, data: Any, where: Path | str = METRICS_FILE) -> RunRecord:
        """A record from parsed JSON, its typed keys checked; unknown keys are ignored.

        Args:
            data: the parsed ``metrics.json``.
            where: the file, for messages.

        Raises:
            RecordError: not an object, no ``test`` object, or a value of the wrong type (named with the file).
        """
        if not isinstance(data, Mapping):
            raise RecordError(f"{where}: expected a JSON object, got {type(data).__name__}")
        if "test" not in data:
            raise RecordError(f"{where}: missing required key(s) test")
        if not isinstance(data["test"], Mapping):
            raise RecordError(f"{where}: 'test' should be a JSON object, got {data['test']!r}")
        for key in _MAPPINGS + _METRIC_BLOCKS:
            _check_mapping(data.get(key), key, where)
        for key in _METRIC_BLOCKS:
            for name, value in (data.get(key) or {}).items():
                _check_number(value, f"{key}.{name}", where)
        for baseline, block in (data.get("baselines") or {}).items():
            _check_mapping(block, f"baselines.{baseline}", where)
            for name, value in (block or {}).items():
                _check_number(value, f"baselines.{baseline}.{name}", where)
        for key in _INTEGERS:
            _check_integer(data.get(key), key, where)
        for name, value in (data.get("params") or {}).items():
            _check_integer(value, f"params.{name}", where)
        for key in _NUMBERS:
            _check_number(data.get(key), key, where)
        bad = _non_finite(data)
        if bad:
            raise NonFiniteRecordError(f"{where}: non-finite values {', '.join(bad[:5])}"
                                       f"{' ...' if len(bad) > 5 else ''}: the run diverged; it does not count as "
                                       f"completed (run it again: runs now stop with an error on a non-finite value)")
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in known})

    @property
    def not_learning(self) -> bool:
        """Whether the run met the authors' not-learning criterion (``training.not_learning``; ``False`` if unknown)."""
        return bool((self.training or {}).get("not_learning"))

    @classmethod
    def read(cls, path: Path) -> RunRecord:
        """Read a ``metrics.json``.

        Raises:
            RecordError: invalid JSON, or content that is not a record (:meth:`from_dict`).
            OSError: the file cannot be opened.
        """
        return cls.from_dict(read_json(path), path)


def completed_record(run_dir: Path) -> RunRecord | None:
    """The record of a completed run in ``run_dir``, or ``None`` when ``metrics.json`` is missing or unreadable
    (logged: the job then runs again)."""
    path = Path(run_dir) / METRICS_FILE
    if not path.is_file():
        return None
    try:
        return RunRecord.read(path)
    except (OSError, RecordError) as e:
        log.warning("%s cannot be read as a completed run (%s): the job runs again", path, e)
        return None


def training_run_files(run_dir: Path) -> list[str]:
    """What in ``run_dir`` only a training run writes: ``checkpoints/``, a ``metrics.json`` that holds its config
    (an evaluation's holds none), a ``failed.json``. ``evaluate.py`` writes into none of these directories."""
    run_dir = Path(run_dir)
    found = ["checkpoints/"] if any((run_dir / "checkpoints").glob("*.ckpt")) else []
    record = completed_record(run_dir)
    if record is not None and record.config is not None:
        found.append(f"{METRICS_FILE} of a training run")
    if (run_dir / FAILED_FILE).is_file():
        found.append(FAILED_FILE)
    return found


@dataclass
class FailureRecord:
    """The content of ``failed.json``: why a run stopped."""

    exception: str
    traceback: str = ""
    overrides: list[str] | None = None
    config: dict[str, Any] | None = field(default=None, repr=False)
    result: dict[str, Any] | None = None

    def write(self, run_dir: Path) -> Path:
        """Write ``<run_dir>/failed.json`` atomically; returns its path. A non-finite number in the config (the
        ``optim.lr=nan`` that made the run fail) is written as its text, ``"nan"``."""
        path = Path(run_dir) / FAILED_FILE
        write_json(path, _non_finite_as_text(asdict(self)))
        return path

    @classmethod
    def read(cls, path: Path) -> FailureRecord:
        """Read a ``failed.json``; ``overrides`` is ``None`` unless the file holds a list (errors: :func:`read_object`)."""
        data = read_object(path)
        overrides = data.get("overrides")
        return cls(exception=str(data.get("exception", "")), traceback=str(data.get("traceback", "")),
                   overrides=[str(o) for o in overrides] if isinstance(overrides, list) else None,
                   config=data.get("config") if isinstance(data.get("config"), Mapping) else None,
                   result=data.get("result") if isinstance(data.get("result"), Mapping) else None)


@dataclass
class InterruptedRecord:
    """The content of ``interrupted.json``: a run stopped by a signal, and where it resumes from.

    Attributes:
        signal: the signal's name (``SIGTERM``, ``SIGUSR1``, ``SIGUSR2``, ``SIGINT``).
        step: the optimizer step of ``checkpoint`` (``None`` when the run stopped before training).
        checkpoint: the checkpoint a re-run resumes from (``None``: none was written).
        host, pid: the process that stopped.
        time: when it stopped (ISO 8601, local time).
    """

    signal: str
    step: int | None = None
    checkpoint: str | None = None
    host: str = ""
    pid: int = 0
    time: str = ""

    def write(self, run_dir: Path) -> Path:
        """Write ``<run_dir>/interrupted.json`` atomically; returns its path."""
        path = Path(run_dir) / INTERRUPTED_FILE
        write_json(path, asdict(self))
        return path

    @classmethod
    def read(cls, path: Path) -> InterruptedRecord:
        """Read an ``interrupted.json`` (errors: :func:`read_object`)."""
        data = read_object(path)
        step = data.get("step")
        return cls(signal=str(data.get("signal", "")), step=step if isinstance(step, int) else None,
                   checkpoint=str(data["checkpoint"]) if data.get("checkpoint") else None,
                   host=str(data.get("host", "")), pid=int(data.get("pid") or 0), time=str(data.get("time", "")))


def _no_value_as_null(block: Mapping[str, Any] | None, key: str) -> dict[str, Any] | None:
    """``block`` with each non-finite number as ``None`` (logged): a metric that no pair was counted in."""
    if block is None:
        return None
    out = {}
    for name, value in block.items():
        if isinstance(value, float) and not math.isfinite(value):
            log.warning("%s.%s has no value (%s: no pair was counted in it); written as null", key, name, value)
            value = None
        out[name] = value
    return out


def _non_finite(node: Any, prefix: str = "") -> list[str]:
    """``key=value`` of every non-finite number in ``node`` (nested mappings and lists)."""
    if isinstance(node, float) and not math.isfinite(node):
        return [f"{prefix}={node}"]
    if isinstance(node, Mapping):
        return [b for k, v in node.items() for b in _non_finite(v, f"{prefix}.{k}" if prefix else str(k))]
    if isinstance(node, list):
        return [b for i, v in enumerate(node) for b in _non_finite(v, f"{prefix}[{i}]")]
    return []


def _non_finite_as_text(node: Any) -> Any:
    """``node`` with every non-finite number replaced by its text (``nan``, ``inf``)."""
    if isinstance(node, float) and not math.isfinite(node):
        return str(node)
    if isinstance(node, Mapping):
        return {k: _non_finite_as_text(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_non_finite_as_text(v) for v in node]
    return node


def _check_mapping(value: Any, key: str, where: Path | str) -> None:
    if value is not None and not isinstance(value, Mapping):
        raise RecordError(f"{where}: {key!r} should be a JSON object, got {value!r}")


def _check_number(value: Any, key: str, where: Path | str) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise RecordError(f"{where}: {key!r} should be a number, got {value!r}")


def _check_integer(value: Any, key: str, where: Path | str) -> None:
    if value is None or (isinstance(value, float) and value.is_integer()):
        return
    if isinstance(value, bool) or not isinstance(value, int):
        raise RecordError(f"{where}: {key!r} should be an integer, got {value!r}")


def refuse_training_run_dir(out: Path) -> None:
    """Stop ``evaluate.py`` before it writes anything into a training run's directory (its ``metrics.json`` would
    replace the run's record, and Hydra its ``.hydra/``).

    Raises:
        ConfigError: ``out`` holds what only a training run writes (:func:`~geo_transfer.run.record.training_run_files`).
    """
    found = training_run_files(out)
    if found:
        raise ConfigError(f"{out} is a training run's directory ({', '.join(found)}): evaluate.py never writes "
                          f"into one; give it a directory of its own (another hydra.run.dir, or none: a new one)")
