"""Collect the run directories of one or more sweeps into a tidy table, one row per completed run.

A run directory is any folder holding ``.hydra/config.yaml``, ``metrics.json``, ``failed.json`` or
``interrupted.json`` (Hydra writes the first when a job starts; the training code writes one of the others
when it ends). A run with ``metrics.json`` is *completed*, one with ``failed.json`` *failed*, one with
``interrupted.json`` *interrupted* (stopped by a signal; re-running it resumes), one with none of them
*incomplete* (killed, or still running). A ``metrics.json`` that cannot be parsed is reported as *malformed*,
one holding ``NaN`` or ``Infinity`` (a diverged run recorded before runs stopped on non-finite values) as
*non-finite*; neither gives a row, and neither is ever dropped silently. A baseline evaluation
(``evaluate.py baseline=...``: ``backbone`` null, ``baseline`` set) is a completed run whose values fill the
``<baseline>_<metric>`` columns. Every record is read through :mod:`geo_transfer.run.record`, which writes them and
documents their schema.

The module is over 400 lines because it is one concern, records in and the table out: finding run directories,
the row of a record, the table's columns and types, the retry rule's choice of attempts and the metric helpers
every table and figure reads the table with.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from geo_transfer.errors import ConfigError, DataNotFoundError
from geo_transfer.run.naming import flat_config, in_result
from geo_transfer.run.record import (
    FAILED_FILE,
    INTERRUPTED_FILE,
    METRICS_FILE,
    FailureRecord,
    InterruptedRecord,
    NonFiniteRecordError,
    RecordError,
    RunRecord,
)

HYDRA_CONFIG = Path(".hydra") / "config.yaml"
HYDRA_OVERRIDES = Path(".hydra") / "overrides.yaml"

#: Headline metric of each task, used where a requested metric is absent for that task.
PRIMARY_METRIC = {"fmatrix": "sed", "rigid": "shift_l2_px"}

#: Identifying columns of the tidy table, in order; metric columns follow them.
ID_COLUMNS = (
    "task",
    "data",
    "pairing",
    "backbone",
    "family",
    "params",
    "trainable",
    "n_train",
    "split",
    "seed",
    "freeze_blocks",
    "frozen",
    "finetune",
    "inputs",
    "features",
    "source",
    "target",
    "zero_shot",
    "pretrained",
    "baseline",
)
#: Columns that describe how a backbone was trained; runs of one comparison share them.
SETTING_COLUMNS = ("freeze_blocks", "frozen", "finetune", "inputs", "features", "pretrained")
#: Columns after the metric columns.
TAIL_COLUMNS = ("params_total", "wall_time_s", "ratio", "not_learning", "retry_of", "overrides", "run_dir")
#: How :func:`select_attempts` treats runs retried under the authors' retry rule (``--retries``).
RETRY_MODES = ("first", "replace", "all")
#: Key columns that identify one comparison (one table, one learning-curve figure).
GROUP_COLUMNS = ("task", "data", "pairing")
#: Prefix of the columns that hold a config key in which the sweep's runs differ (``config.optim.lr``).
CONFIG_PREFIX = "config."
#: Config keys whose runs a table's cell averages by design: the repetitions (split and seed; a retry's own record).
REPETITION_KEYS = ("seed", "data.split", "retry_of")

_INT_COLUMNS = ("params", "trainable", "params_total", "n_train", "split", "seed", "freeze_blocks")
_BOOL_COLUMNS = ("frozen", "zero_shot", "not_learning")
#: Keys every record has; a model run also names its ``backbone``, a baseline evaluation its ``baseline``.
_REQUIRED_KEYS = ("task", "data", "n_train", "test")


@dataclass(frozen=True)
class FailedRun:
    """A run that raised: its directory, the exception's text and the Hydra overrides that made it."""

    run_dir: Path
    exception: str
    overrides: tuple[str, ...] = ()


@dataclass(frozen=True)
class InterruptedRun:
    """A run stopped by a signal (``interrupted.json``): which, at which step, and the checkpoint it resumes from."""

    run_dir: Path
    signal: str
    step: int | None = None
    checkpoint: str | None = None
    overrides: tuple[str, ...] = ()


@dataclass(frozen=True)
class IncompleteRun:
    """A run that started (Hydra wrote its config) but wrote neither metrics nor a failure record."""

    run_dir: Path
    overrides: tuple[str, ...] = ()


@dataclass(frozen=True)
class MalformedRun:
    """A ``metrics.json`` that could not be turned into a row, and why."""

    path: Path
    error: str


@dataclass
class RunCollection:
    """Everything found under the given sweep directories.

    Attributes:
        df: tidy table, one row per completed run (columns: :data:`ID_COLUMNS`, ``test_<metric>``,
            ``val_best_<metric>``, ``<baseline>_<metric>``, then :data:`TAIL_COLUMNS`).
        failed, interrupted, incomplete, malformed, nonfinite: the runs that produced no row.
        pooled: ``{config key: its values}`` that cells were allowed to average over (:func:`check_pooling`).
    """

    df: pd.DataFrame
    failed: list[FailedRun] = field(default_factory=list)
    incomplete: list[IncompleteRun] = field(default_factory=list)
    malformed: list[MalformedRun] = field(default_factory=list)
    interrupted: list[InterruptedRun] = field(default_factory=list)
    nonfinite: list[MalformedRun] = field(default_factory=list)
    pooled: dict[str, list[str]] = field(default_factory=dict)

    def report(self) -> str:
        """Plain-text account of the sweep: counts, then every run that gave no row and why."""
        baselines = int(self.df["baseline"].notna().sum()) if "baseline" in self.df else 0
        of_them = f" ({baselines} baseline evaluation{'s' if baselines > 1 else ''})" if baselines else ""
        lines = [
            f"{len(self.df)} completed{of_them}, "
            f"{len(self.failed)} failed, {len(self.incomplete)} incomplete, {len(self.malformed)} malformed, "
            f"{len(self.interrupted)} interrupted, {len(self.nonfinite)} non-finite"
        ]
        for run in self.failed:
            first = run.exception.strip().splitlines()[0] if run.exception.strip() else "(no message)"
            lines.append(f"  failed:      {run.run_dir}  [{' '.join(run.overrides)}]  {first}")
        for run in self.interrupted:
            at = f" at step {run.step}" if run.step is not None else ""
            resume = f"; re-running it resumes from {run.checkpoint}" if run.checkpoint else ""
            lines.append(f"  interrupted: {run.run_dir}  [{' '.join(run.overrides)}]  {run.signal}{at}{resume}")
        for run in self.incomplete:
            lines.append(f"  incomplete:  {run.run_dir}  [{' '.join(run.overrides)}]")
        for run in self.malformed:
            lines.append(f"  malformed:   {run.path}: {run.error}")
        for run in self.nonfinite:
            lines.append(f"  non-finite:  {run.path}: {run.error}")
        for key, values in self.pooled.items():
            lines.append(f"  pooled:      cells average runs of {key} = {', '.join(values)} (--pool {key})")
        return "\n".join(lines)


def collect_runs(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> RunCollection:
    """Read every run directory below ``paths`` (searched recursively) into a :class:`RunCollection`.

    Args:
        paths: one or more sweep directories, run directories or ``metrics.json`` files.

    Raises:
        FileNotFoundError: a given path does not exist (a typo, not a partial sweep).
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    run_dirs: dict[Path, None] = {}  # ordered set: a run reached through two given paths counts once
    for path in map(Path, paths):
        if not path.exists():
            raise DataNotFoundError(f"sweep directory {path} does not exist")
        for run_dir in find_run_dirs(path.parent if path.is_file() else path):
            run_dirs[run_dir.resolve()] = None

    rows: list[dict[str, Any]] = []
    collection = RunCollection(df=pd.DataFrame())
    for run_dir in run_dirs:
        metrics, failed = run_dir / METRICS_FILE, run_dir / FAILED_FILE
        interrupted = run_dir / INTERRUPTED_FILE
        if metrics.is_file():
            try:
                rows.append(metrics_row(RunRecord.read(metrics), run_dir))
            except NonFiniteRecordError as err:
                collection.nonfinite.append(MalformedRun(metrics, str(err).removeprefix(f"{metrics}: ")))
            except (RecordError, OSError) as err:
                # the message names the file for callers of RunRecord.read/metrics_row; the record holds it apart
                collection.malformed.append(MalformedRun(metrics, str(err).removeprefix(f"{metrics}: ")))
        elif failed.is_file():
            collection.failed.append(_read_failed(failed, run_dir))
        elif interrupted.is_file():
            collection.interrupted.append(_read_interrupted(interrupted, run_dir))
        else:
            collection.incomplete.append(IncompleteRun(run_dir, _hydra_overrides(run_dir)))
    collection.df = tidy_frame(rows)
    return collection


def config_columns(df: pd.DataFrame) -> list[str]:
    """The ``config.<key>`` columns of ``df``: the result-changing config keys in which its runs differ."""
    return [c for c in df.columns if c.startswith(CONFIG_PREFIX)]


def check_pooling(collection: RunCollection, pool: Sequence[str] = ()) -> None:
    """Refuse a table cell that would average runs differing in more than their split and seed.

    A cell of a table is the runs that share every identifying column (:data:`ID_COLUMNS`) but ``split`` and
    ``seed``; runs that share those and differ in a config column (:func:`config_columns`: ``optim.lr``,
    ``trainer.max_steps``...) would be averaged as repetitions of one setting. ``pool`` names the keys whose runs
    may be averaged all the same; they are recorded in ``collection.pooled`` (and the report says so).

    Raises:
        ConfigError: such runs, naming the key, its values and a run of each, unless ``pool`` names the key;
            or ``pool`` names a key in which no cell's runs differ.
    """
    df = collection.df
    columns = [c for c in config_columns(df)
               if c[len(CONFIG_PREFIX):] not in REPETITION_KEYS]
    keys = [c for c in ID_COLUMNS if c not in ("split", "seed")]
    mixed: dict[str, set[str]] = {}
    examples: dict[str, list[str]] = {}
    if len(df) and columns:
        for _, rows in df.groupby(keys, dropna=False, sort=False):
            for column in columns:
                values = rows[column].astype(str)
                if values.nunique() > 1:
                    key = column[len(CONFIG_PREFIX):]
                    mixed.setdefault(key, set()).update(values)
                    examples.setdefault(key, [str(rows.loc[values.index[values == v][0], "run_dir"])
                                              for v in sorted(set(values))][:2])
    unknown = [k for k in pool if k not in mixed]
    if unknown:
        raise ConfigError(f"--pool {' '.join(unknown)}: no table cell has runs that differ in "
                          f"{'it' if len(unknown) == 1 else 'them'}"
                          + (f" (runs differ in {', '.join(sorted(mixed))})" if mixed else ""))
    refused = sorted(k for k in mixed if k not in pool)
    if refused:
        key = refused[0]
        raise ConfigError(
            f"runs that differ in {', '.join(refused)} (e.g. {key} = {', '.join(sorted(mixed[key]))}: "
            f"{' and '.join(examples[key])}) share every other column of a table's cell and would be averaged as "
            f"one setting: collect them apart, or give --pool {' --pool '.join(refused)} to average them (the "
            f"report then says so); runs.csv names them in its config.<key> columns")
    collection.pooled = {k: sorted(mixed[k]) for k in pool}


def find_run_dirs(root: Path) -> list[Path]:
    """Run directories at or below ``root``, in natural order (``2/`` before ``10/``).

    Hydra never nests one job inside another, so the search does not descend into a run directory:
    that skips its checkpoints and logger folders.
    """
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        here = Path(dirpath)
        if ({METRICS_FILE, FAILED_FILE, INTERRUPTED_FILE} & set(filenames)) or (here / HYDRA_CONFIG).is_file():
            found.append(here)
            dirnames[:] = []
        else:
            dirnames[:] = [d for d in dirnames if not d.startswith(".")]
    return sorted(found, key=_natural_key)


def metrics_row(record: RunRecord | Mapping[str, Any], run_dir: Path) -> dict[str, Any]:
    """Flatten one ``metrics.json`` record into a row of the tidy table.

    Args:
        record: the record, or its parsed JSON (schema in :mod:`geo_transfer.run.record`; unknown keys are ignored).
        run_dir: the directory the file was found in; it is stored instead of the recorded
            ``run_dir``, which may name another machine.

    Raises:
        RecordError: a key a row needs (:data:`_REQUIRED_KEYS`) is missing or a value has the wrong type.
    """
    where = run_dir / METRICS_FILE
    if not isinstance(record, RunRecord):
        record = RunRecord.from_dict(record, where)
    baseline = record.baseline if record.backbone is None else None  # an evaluate.py baseline=... record
    missing = [key for key in _REQUIRED_KEYS if key != "test" and getattr(record, key) is None]
    if record.backbone is None and baseline is None:
        missing.append("backbone (or baseline, for a baseline evaluation)")
    if missing:
        raise RecordError(f"{where}: missing required key(s) {', '.join(missing)}")
    params = record.params or {}
    encoder = record.encoder or {}
    source = record.source
    family = record.family
    row: dict[str, Any] = {
        "task": str(record.task),
        "data": str(record.data),
        "pairing": record.pairing,
        "backbone": str(record.backbone) if record.backbone is not None else None,
        "family": str(family).lower() if family is not None else None,
        "params": _integer(params.get("backbone")),
        "trainable": _integer(params.get("trainable")),
        "n_train": _integer(record.n_train),
        "split": _integer(record.split),
        "seed": _integer(record.seed),
        "freeze_blocks": _integer(record.freeze_blocks),
        "frozen": bool(record.frozen or False),
        "finetune": record.finetune,
        "inputs": encoder.get("inputs"),
        "features": encoder.get("features"),
        "source": source,
        "target": record.data if source is not None else None,
        "zero_shot": bool(record.zero_shot or False),
        # backbone.pretrained as configured (None in records written before it was recorded)
        "pretrained": (record.weights or {}).get("pretrained"),
        "baseline": baseline,
    }
    # a baseline evaluation's test values are that baseline's, as model runs record it beside their own
    for prefix, block in (("test" if baseline is None else baseline, record.test), ("val_best", record.val_best)):
        for name, value in (block or {}).items():
            row[f"{prefix}_{name}"] = _number(value)
    for baseline, block in (record.baselines or {}).items():
        for name, value in (block or {}).items():
            row[f"{baseline}_{name}"] = _number(value)
    overrides = record.overrides or []
    row.update(
        params_total=_integer(params.get("total")),
        wall_time_s=_number(record.wall_time_s),
        ratio=_number(record.ratio),
        not_learning=record.not_learning,
        retry_of=record.retry_of,
        overrides=" ".join(map(str, overrides)) if isinstance(overrides, list) else str(overrides),
        run_dir=str(run_dir),
    )
    # the result-changing config (tidy_frame keeps the keys in which runs differ); lists as their text
    for key, value in flat_config(record.config or {}).items():
        if key and in_result(key):
            row[CONFIG_PREFIX + key] = value if value is None or isinstance(value, int | float | str | bool) else str(value)
    return row


def tidy_frame(rows: Sequence[Mapping[str, Any]]) -> pd.DataFrame:
    """Rows from :func:`metrics_row` as a DataFrame with a fixed column order and nullable dtypes.

    Integer columns use pandas' nullable ``Int64`` so a missing ``split`` does not turn every
    ``n_train`` into a float; rows are sorted so that the CSV is stable across file-system orders.
    """
    df = pd.DataFrame(list(rows))
    for column in (*ID_COLUMNS, *TAIL_COLUMNS):
        if column not in df:
            df[column] = pd.Series([None] * len(df), dtype=object)
    fixed = set(ID_COLUMNS) | set(TAIL_COLUMNS)
    # a config key is a column when the runs that record a config differ in it
    recorded = df[[c for c in df.columns if c.startswith(CONFIG_PREFIX)]]
    recorded = recorded[recorded.notna().any(axis=1)]  # a baseline evaluation, an older record: no config
    differing = sorted(c for c in recorded.columns if recorded[c].astype(str).nunique() > 1)
    df = df.drop(columns=[c for c in recorded.columns if c not in differing])
    extra = [c for c in df.columns if c not in fixed and c not in differing]
    tests = sorted(c for c in extra if c.startswith("test_"))
    vals = sorted(c for c in extra if c.startswith("val_best_"))
    baselines = sorted(c for c in extra if c not in tests and c not in vals)
    df = df[[*ID_COLUMNS, *differing, *tests, *vals, *baselines, *TAIL_COLUMNS]].copy()
    for column in _INT_COLUMNS:
        df[column] = pd.array(df[column].tolist(), dtype="Int64")
    for column in _BOOL_COLUMNS:
        df[column] = df[column].fillna(False).astype(bool)
    for column in (*tests, *vals, *baselines, "wall_time_s", "ratio"):
        df[column] = pd.to_numeric(df[column], errors="coerce").astype(float)
    keys = ["task", "data", "pairing", "backbone", "n_train", "split", "seed", "run_dir"]
    return df.sort_values(keys, na_position="first", kind="stable").reset_index(drop=True)


def select_attempts(df: pd.DataFrame, mode: str = "replace") -> pd.DataFrame:
    """The rows of ``df`` that count under the retry rule (``metrics.json`` ``retry_of``, :mod:`geo_transfer.run.sweeps`).

    Args:
        mode: ``replace`` (the authors' means): a run that did not learn is replaced by its retry with the next seed,
            so each job counts once, with the attempt that ended its chain; ``first``: each job's first attempt,
            whether it learned or not (every retry left out: the tables as without the rule); ``all``: every row.

    Raises:
        ValueError: an unknown mode.
    """
    if mode not in RETRY_MODES:
        raise ValueError(f"--retries {mode!r}: expected one of {', '.join(RETRY_MODES)}")
    if mode == "all" or df.empty:
        return df
    retries = df["retry_of"].notna()
    if mode == "first":
        return df[~retries].reset_index(drop=True)
    replaced = set(df.loc[retries, "retry_of"].astype(str))
    names = df["run_dir"].map(lambda p: Path(str(p)).name)
    return df[~names.isin(replaced)].reset_index(drop=True)


def read_runs_csv(path: str | os.PathLike) -> pd.DataFrame:
    """Read a ``runs.csv`` written by the CLI back into the dtypes of :func:`tidy_frame`."""
    df = pd.read_csv(path)
    for column in _INT_COLUMNS:
        if column in df:
            df[column] = df[column].astype("Int64")
    for column in ("pairing", "source", "target", "finetune", "inputs", "features", "family", "retry_of"):
        if column in df:
            df[column] = df[column].astype(object).where(df[column].notna(), None)
    return df


# --- metric helpers ---------------------------------------------------------------------------


def metric_column(df: pd.DataFrame, metric: str) -> str:
    """Column of ``df`` holding ``metric``: the name itself if it is a column, else ``test_<metric>``.

    Raises:
        ValueError: neither exists; the message lists the test metrics that do.
    """
    for column in (metric, f"test_{metric}"):
        if column in df.columns:
            return column
    raise ValueError(
        f"metric {metric!r} not found; available test metrics: {', '.join(test_metrics(df)) or 'none'}"
    )


def test_metrics(df: pd.DataFrame) -> list[str]:
    """Short names of the test metrics with at least one value in ``df`` (``test_sed`` -> ``sed``)."""
    return [c[len("test_") :] for c in df.columns if c.startswith("test_") and df[c].notna().any()]


def baseline_names(df: pd.DataFrame, metric: str) -> list[str]:
    """Baselines that report ``metric`` in ``df`` (a column ``<baseline>_<metric>`` with values)."""
    fixed = set(ID_COLUMNS) | set(TAIL_COLUMNS)
    suffix = f"_{metric}"
    return [
        c[: -len(suffix)]
        for c in df.columns
        if c.endswith(suffix)
        and c not in fixed
        and not c.startswith(("test_", "val_best_", CONFIG_PREFIX))
        and df[c].notna().any()
    ]


def baseline_values(
    df: pd.DataFrame, baseline: str, metric: str, keys: Sequence[str] = ("n_train", "split")
) -> pd.Series:
    """One value of a baseline per test set, indexed by ``keys``.

    Every backbone trained on a split is scored against the same baseline on that split, so the
    rows repeat it; averaging over them per ``keys`` counts each test set once.
    """
    return df.groupby(list(keys), dropna=False)[f"{baseline}_{metric}"].mean().dropna()


def lower_is_better(metric: str) -> bool:
    """Whether a smaller value of ``metric`` is better, as the metric's class declares
    (:func:`geo_transfer.models.tasks.higher_is_better`): true for every error metric, false for the pose AUCs.
    Imported here, not at the top: reading records must not import torch (the metric classes do)."""
    from geo_transfer.models.tasks import higher_is_better

    return not higher_is_better(metric)


def resolve_metric(df: pd.DataFrame, requested: str | None = None) -> str | None:
    """The metric to report for the runs in ``df`` (normally one task).

    ``requested`` wins when ``df`` has values for it; otherwise the task's :data:`PRIMARY_METRIC`,
    otherwise the first test metric. ``None`` when ``df`` has no test metric at all.
    """
    available = test_metrics(df)
    tasks = df["task"].dropna().unique() if "task" in df else []
    candidates = [requested] + [PRIMARY_METRIC.get(task) for task in tasks] + available
    return next((m for m in candidates if m in available), None)


# --- parsing helpers --------------------------------------------------------------------------


def _number(value: Any) -> float:
    """A number of a checked record (:meth:`RunRecord.from_dict`) as a float; ``null`` is NaN."""
    return math.nan if value is None else float(value)


def _integer(value: Any) -> int | None:
    """An integer of a checked record as an ``int`` (JSON may write ``32.0``); ``null`` stays ``None``."""
    return None if value is None else int(value)


def _read_failed(path: Path, run_dir: Path) -> FailedRun:
    """A failure record; an unreadable one still counts as a failure, with the reason as its message."""
    try:
        record = FailureRecord.read(path)
    except (RecordError, OSError) as err:
        return FailedRun(run_dir, f"unreadable {FAILED_FILE}: {err}", _hydra_overrides(run_dir))
    overrides = tuple(record.overrides) if record.overrides is not None else _hydra_overrides(run_dir)
    return FailedRun(run_dir, record.exception, overrides)


def _read_interrupted(path: Path, run_dir: Path) -> InterruptedRun | FailedRun:
    """An interruption record; an unreadable one still counts as interrupted, without its details."""
    try:
        record = InterruptedRecord.read(path)
    except (RecordError, OSError) as err:
        return InterruptedRun(run_dir, f"(unreadable {INTERRUPTED_FILE}: {err})", overrides=_hydra_overrides(run_dir))
    return InterruptedRun(run_dir, record.signal, record.step, record.checkpoint, _hydra_overrides(run_dir))


def _hydra_overrides(run_dir: Path) -> tuple[str, ...]:
    """The overrides Hydra recorded for a run, or ``()`` when the file is absent or unreadable."""
    try:
        overrides = yaml.safe_load((run_dir / HYDRA_OVERRIDES).read_text())
    except (OSError, yaml.YAMLError):
        return ()
    return tuple(map(str, overrides)) if isinstance(overrides, list) else ()


def _natural_key(path: Path) -> list[Any]:
    return [
        (0, int(part), "") if part.isdigit() else (1, 0, part)
        for part in re.split(r"(\d+)", str(path))
        if part
    ]
