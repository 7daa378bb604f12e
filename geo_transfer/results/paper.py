"""The paper's own numbers beside a sweep's: ``python -m geo_transfer.results SWEEP... --paper``.

``paper_tables.yaml``, next to this module and shipped with the package, holds the values that the reference
paper (arXiv 2510.04794) prints: per table its LaTeX label, what it measures, the setting its cells share, the
metric of ``metrics.json`` each value is compared with (and why that one), the unit, and every cell with its value
as printed. :func:`load_paper_tables` reads and checks the file; :func:`compare_with_paper` finds the runs of each
cell in a tidy run table (:func:`~geo_transfer.results.collect.collect_runs`); :func:`paper_markdown` and
:func:`paper_latex` render the comparison, a ``grid`` table (the encoder ablation) in the paper's own layout.

*Ours* is the mean ± sample standard deviation over splits; runs that share a split (reruns, other seeds) are
averaged first, so every split counts once. The paper's value lies *within* our spread when
``|paper − mean| ≤ std + r``, ``r`` being half a unit of the paper's last printed digit (``0.19`` stands for any
value in [0.185, 0.195]); with a single split the spread is that rounding alone. A cell the sweep has no runs for is
listed as missing, with the reason.

The module is over 400 lines because reading the reference file, matching its cells to runs and rendering the
comparison are one concern: the comparison's rules (what counts as a match, as within, as missing) live in one
place, beside both renderings.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import pandas as pd
import yaml

from geo_transfer.errors import DataError
from geo_transfer.results.collect import ID_COLUMNS, SETTING_COLUMNS
from geo_transfer.results.select import describe_spec, is_missing, select
from geo_transfer.results.tables import format_mean_std, grid_latex, grid_markdown

#: The reference data shipped with the package.
PAPER_FILE = Path(__file__).with_name("paper_tables.yaml")
#: The paper the reference data is taken from.
PAPER = "arXiv 2510.04794 (Kaya, Bilik, Stainvas)"
#: How ours and the "within" flag are defined, printed with every comparison.
SPREAD_NOTE = (
    "ours: mean ± sample std over splits (runs sharing a split averaged first); within: the paper's value differs "
    "from our mean by at most std + r, r being half a unit of the paper's last printed digit (0.19 stands for "
    "[0.185, 0.195]; with one split, r alone)"
)

_TABLE_KEYS = {"measures", "header", "checked", "provenance", "where", "paper_n_train", "per_size",
               "metrics", "layout", "rows", "columns", "cells"}
_METRIC_KEYS = {"paper", "column", "unit", "scale", "why"}
_CELL_KEYS = {"row", "baseline", "counterpart", "note"}  # besides the match columns and the metric keys
#: Run-table columns a table's setting or a cell may select on: the identifying ones and the data ratio.
_MATCH_COLUMNS = (*ID_COLUMNS, "ratio")
#: The columns that set a training size; a cell's runs are looked for at other sizes last.
_SIZE_COLUMNS = ("n_train", "ratio")
_OURS_COLUMNS = ("params",)  # columns of ours besides test_<metric>


@dataclass(frozen=True)
class PaperMetric:
    """A quantity the paper prints and the column of the tidy run table it is compared with.

    Attributes:
        key: its key in the cells of ``paper_tables.yaml`` (``"sed"``).
        paper: the paper's name for it (``"SED"``).
        column: the tidy-table column of ours (``"test_sed_pooled"``, ``"params"``).
        unit: the unit of the paper's values (ours times ``scale`` is in it).
        why: why ``column`` is the paper's quantity.
        scale: factor from ours to the paper's unit (``1e-6`` for parameters in millions).
    """

    key: str
    paper: str
    column: str
    unit: str
    why: str
    scale: float = 1.0

    @property
    def short(self) -> str:
        """The metric's name in ``metrics.json`` (``"sed_pooled"``), as baseline columns append it."""
        return self.column.removeprefix("test_")


@dataclass(frozen=True)
class PaperValue:
    """One number the paper prints: which table, where in it, and which runs of ours stand beside it.

    Attributes:
        table: the table's label (``"tab:prev"``).
        row, column: the labels of its row and (grid tables) column as the comparison prints them.
        metric: what it measures.
        printed: the value exactly as printed (``"0.19"``); ``None`` where it has not been entered.
        match: tidy-table columns that select the cell's runs, besides the table's ``where``.
        baseline: the baseline of ``metrics.json`` the cell is compared with (``"sift_ransac"``), if any.
        counterpart: False when no method of geo_transfer computes the cell (DeepF, RoMa).
        note: why ``baseline`` (or nothing) stands beside it, where that needs saying.
    """

    table: str
    row: str
    column: str | None
    metric: PaperMetric
    printed: str | None
    match: Mapping[str, Any] = field(default_factory=dict)
    baseline: str | None = None
    counterpart: bool = True
    note: str | None = None

    @property
    def value(self) -> float | None:
        return None if self.printed is None else float(self.printed)

    @property
    def rounding(self) -> float:
        """Half a unit of the last printed digit: ``0.005`` for ``"0.19"``, ``0.5`` for ``"60"``."""
        exponent = Decimal(self.printed).as_tuple().exponent if self.printed is not None else 0
        return 0.5 * 10.0 ** min(int(exponent), 0)

    @property
    def where(self) -> str:
        """Its place in the table: ``tab:prev, row CLIP-ViT-B/32, SED``."""
        at = f"row {self.row}" + (f", column {self.column}" if self.column is not None else "")
        return f"{self.table}, {at}, {self.metric.paper}"

    @property
    def ours_column(self) -> str:
        """The tidy-table column holding ours: the metric's, or ``<baseline>_<metric>`` for a baseline row."""
        return f"{self.baseline}_{self.metric.short}" if self.baseline else self.metric.column


@dataclass(frozen=True)
class PaperTable:
    """One table of the paper (see the header of ``paper_tables.yaml`` for every field)."""

    label: str
    measures: str
    header: tuple[str, ...]
    checked: bool
    provenance: str
    where: Mapping[str, Any]
    metrics: Mapping[str, PaperMetric]
    values: tuple[PaperValue, ...]
    per_size: bool = False
    paper_n_train: int | None = None
    rows: tuple[str, Sequence[str]] | None = None     # grid layout: (key, order)
    columns: tuple[str, Sequence[str]] | None = None
    row_labels: tuple[str, ...] | None = None        # grid layout: the rows' labels as printed

    @property
    def grid(self) -> bool:
        return self.columns is not None

    @property
    def column_labels(self) -> tuple[str, ...] | None:
        """A grid's column labels as printed: its header after the first cell."""
        return self.header[1:] if self.grid else None


def load_paper_tables(path: str | os.PathLike = PAPER_FILE) -> dict[str, PaperTable]:
    """Read and check the paper's reference data.

    Raises:
        DataError: the file is missing or is not valid YAML, or an entry lacks a field, names a column the tidy
            run table does not have, or holds a value that is not a number as printed; the message names the
            file, the table and the cell.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as err:
        raise DataError(f"cannot read the paper's reference data {path}: {err}") from err
    except yaml.YAMLError as err:
        raise DataError(f"{path}: invalid YAML: {err}") from err
    if not isinstance(data, Mapping) or not isinstance(data.get("tables"), Mapping):
        raise DataError(f"{path}: expected a mapping with a 'tables' mapping, label -> table")
    return {str(label): _table(str(label), entry, path) for label, entry in data["tables"].items()}


@dataclass(frozen=True)
class CellComparison:
    """A paper value beside ours.

    Attributes:
        value: the paper's value and its place.
        n_train: the training size compared (the table's, or each size of a ``per_size`` table).
        ours: one value per split, in the paper's unit; empty when the sweep has no runs of the cell.
        reason: why ``ours`` is empty.
        sizes: the training pairs of the runs compared (several where the splits differ).
    """

    value: PaperValue
    n_train: int | None
    ours: tuple[float, ...] = ()
    reason: str = ""
    sizes: tuple[int, ...] = ()

    @property
    def n(self) -> int:
        return len(self.ours)

    @property
    def mean(self) -> float:
        return math.fsum(self.ours) / self.n if self.n else math.nan

    @property
    def std(self) -> float:
        """Sample standard deviation over splits (NaN for one split)."""
        if self.n < 2:
            return math.nan
        mean = self.mean
        return math.sqrt(math.fsum((v - mean) ** 2 for v in self.ours) / (self.n - 1))

    @property
    def ratio(self) -> float:
        """Ours / paper (NaN without either, or for a paper value of 0)."""
        paper = self.value.value
        return self.mean / paper if self.n and paper else math.nan

    @property
    def within(self) -> bool | None:
        """Whether the paper's value lies in our spread (module docstring); None without either."""
        paper = self.value.value
        if not self.n or paper is None:
            return None
        spread = 0.0 if math.isnan(self.std) else self.std
        return abs(paper - self.mean) <= spread + self.value.rounding * (1 + 1e-9)


@dataclass
class TableComparison:
    """Every cell of one paper table beside the sweep's runs."""

    table: PaperTable
    cells: list[CellComparison]

    @property
    def compared(self) -> list[CellComparison]:
        return [c for c in self.cells if c.n]

    @property
    def missing(self) -> list[CellComparison]:
        return [c for c in self.cells if not c.n]


def compare_with_paper(
    df: pd.DataFrame, tables: Mapping[str, PaperTable] | None = None
) -> list[TableComparison]:
    """Each paper table's cells beside the runs of ``df`` (a tidy run table, e.g. ``collect_runs(...).df``)."""
    tables = load_paper_tables() if tables is None else tables
    return [compare_table(df, table) for table in tables.values()]


def compare_table(df: pd.DataFrame, table: PaperTable) -> TableComparison:
    """One table's cells beside the runs of ``df`` that have the table's setting and the cell's keys."""
    rows = select(df, table.where) if table.where else df
    sizes: list[int | None] = [table.where.get("n_train")]
    if table.per_size:
        sizes = sorted(int(n) for n in rows["n_train"].dropna().unique()) or [None]
    cells = []
    for value in table.values:
        for size in sizes:
            cells.append(_compare_cell(df, rows, table, value, size))
    return TableComparison(table, cells)


def per_split(rows: pd.DataFrame, column: str, scale: float = 1.0) -> tuple[float, ...]:
    """``column`` of ``rows`` averaged per split, then times ``scale``: one value per split, NaNs left out."""
    if column not in rows.columns or rows.empty:
        return ()
    values = pd.to_numeric(rows[column].astype(object), errors="coerce").astype(float)
    means = values.groupby(rows["split"].astype(object).fillna(-1), sort=True).mean().dropna()
    return tuple(float(v) * scale for v in means)


# --- rendering ----------------------------------------------------------------------------------------------------


@dataclass
class PaperSection:
    """One rendered table of the comparison: a heading, notes, and preformatted grids (one per metric or size)."""

    label: str
    title: str
    notes: list[str]
    grids: list[tuple[str, list[str], list[list[str]]]]  # (subtitle, header, rows)
    missing: list[str]


def paper_sections(comparisons: Iterable[TableComparison]) -> list[PaperSection]:
    """The comparison as sections: a ``list`` table in one grid, a ``grid`` table as one grid per metric and size."""
    sections = []
    for comparison in comparisons:
        table = comparison.table
        notes = [
            *(f"{m.paper} is compared with {_ours_name(m)}, in {m.unit}: {m.why}" for m in table.metrics.values()),
            "setting: " + (describe_spec(dict(table.where)) or "any run"),
            *([f"training size: the paper's runs had {table.paper_n_train} pairs; n_train (ours) is the pairs our "
               "runs of the setting had"] if table.paper_n_train else []),
            *(f"{key} ({axis}): " + "; ".join(f"{k} = {label}" for k, label in zip(order, labels, strict=True))
              for key, axis, order, labels in _grid_axes(table)),
            *dict.fromkeys(f"{v.row}: {v.note}" for v in table.values if v.note),
            ("values: checked against the paper's text. " if table.checked else "values: NOT yet checked against "
             "the paper's text. ") + table.provenance,
        ]
        # a list table none of whose cells the sweep has is its missing lines alone; a grid keeps its layout
        grids = _grid_tables(comparison) if table.grid else [_list_table(comparison)] * bool(comparison.compared)
        sections.append(PaperSection(table.label, f"{table.label}: {table.measures}", notes, grids,
                                     _missing_lines(comparison)))
    return sections


def paper_markdown(comparisons: Iterable[TableComparison]) -> str:
    """The comparison as Markdown: a heading and the spread's definition, then one section per paper table."""
    lines = [f"# The paper's numbers beside this sweep: {PAPER}", "", SPREAD_NOTE + ".", ""]
    for section in paper_sections(comparisons):
        lines += [f"## {section.title}", "", *(f"- {note}" for note in section.notes), ""]
        for subtitle, header, rows in section.grids:
            lines += ([f"{subtitle}:", ""] if subtitle else []) + [grid_markdown(header, rows)]
        lines += [] if section.grids else ["None of its cells is in this sweep.", ""]
        lines += [*(f"- {line}" for line in section.missing), ""] if section.missing else []
    return "\n".join(lines)


def paper_latex(comparisons: Iterable[TableComparison]) -> str:
    """Every grid of the comparison as a booktabs ``table`` float, ready for ``\\input`` (needs booktabs).

    The caption names the table, the metric and the spread; the notes and the missing cells precede each float
    as comments.
    """
    parts = [f"% The paper's numbers ({PAPER}) beside a geo_transfer sweep; needs \\usepackage{{booktabs}}.", ""]
    for section in paper_sections(comparisons):
        if not section.grids:
            parts += [f"% {section.title}: none of its cells is in this sweep.",
                      *(f"% {line}" for line in section.missing), ""]
        for i, (subtitle, header, rows) in enumerate(section.grids):
            caption = ". ".join(filter(None, [section.title, subtitle, SPREAD_NOTE]))
            label = "tab:paper-" + section.label.removeprefix("tab:") + (f"-{i + 1}" if len(section.grids) > 1 else "")
            comments = [f"% {line}" for line in (*section.notes, *section.missing)]
            parts.append("\n".join([*comments, grid_latex(header, rows, caption, label=label)]))
    return "\n".join(parts)


def write_paper_comparison(comparisons: Sequence[TableComparison], out_dir: str | os.PathLike) -> list[Path]:
    """Write ``paper.md`` and ``paper.tex`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    markdown, latex = out / "paper.md", out / "paper.tex"
    markdown.write_text(paper_markdown(comparisons))
    latex.write_text(paper_latex(comparisons))
    return [markdown, latex]


# --- helpers ------------------------------------------------------------------------------------------------------


def _compare_cell(df: pd.DataFrame, rows: pd.DataFrame, table: PaperTable, value: PaperValue,
                  size: int | None) -> CellComparison:
    """``value`` beside ours: ``rows`` are the runs of ``df`` with the table's setting."""
    if not value.counterpart:
        return CellComparison(value, size, reason="no counterpart in geo_transfer")
    if value.baseline:  # a baseline does not train: the models' settings do not select it, the data setting does
        rows = select(df, _data_setting(table))
    cell = select(rows, dict(value.match)) if value.match else rows
    if size is not None and table.per_size:
        cell = cell[(cell["n_train"] == size).fillna(False).astype(bool)]
    ours = per_split(cell, value.ours_column, value.metric.scale)
    if not ours:
        return CellComparison(value, size, reason=_why_missing(df, table, value, cell, size))
    counted = cell[pd.to_numeric(cell[value.ours_column].astype(object), errors="coerce").notna()]
    sizes = tuple(sorted(int(n) for n in counted["n_train"].dropna().unique()))
    return CellComparison(value, size, ours, sizes=sizes)


def _data_setting(table: PaperTable) -> dict[str, Any]:
    """The table's setting without how a backbone was trained (freezing, fine-tuning, encoder, weights): what a
    baseline's cells share with the models' (task, data, pairing, size, domain)."""
    return {k: v for k, v in table.where.items() if k not in SETTING_COLUMNS}


def _why_missing(df: pd.DataFrame, table: PaperTable, value: PaperValue, cell: pd.DataFrame,
                 size: int | None) -> str:
    """The first of the cell's conditions that the sweep's runs fail, in words."""
    if df.empty:
        return "no completed runs"
    runs = df
    data = _data_setting(table)  # then the cell's own columns (its backbone), then how the models were trained
    training = {} if value.baseline else {k: v for k, v in table.where.items() if k not in data}
    conditions = [(k, v, f"{k}={v}") for k, v in data.items() if k not in _SIZE_COLUMNS]
    conditions += [(k, v, f"its {k}") for k, v in value.match.items()]
    conditions += [(k, v, f"{k}={v}") for k, v in training.items()]
    for key, wanted, name in conditions:
        have = runs[key].map(lambda x: None if is_missing(x) else str(x)).dropna().unique()
        runs = select(runs, {key: wanted})
        if runs.empty:
            return f"no run with {name} (the runs have {key} {', '.join(sorted(have)) or 'unset'})"
    wanted = {k: table.where[k] for k in _SIZE_COLUMNS if k in table.where}
    if table.per_size and size is not None:
        wanted["n_train"] = size
    for key, wanted_size in wanted.items():  # the size last: the runs of the setting are there, at other sizes
        if not (runs[key] == wanted_size).fillna(False).any():
            have = sorted({float(x) if key == "ratio" else int(x) for x in runs[key].dropna()})
            return f"no run at {key}={wanted_size} (runs at {key} {', '.join(f'{x:g}' for x in have) or 'unset'})"
    if value.ours_column not in cell.columns or cell[value.ours_column].isna().all():
        what = f"baseline {value.baseline}'s {value.metric.short}" if value.baseline else value.metric.column
        return f"the runs report no {what}"
    return "no run with a value"


def _ours_text(c: CellComparison) -> str:
    mean, std = format_mean_std(c.mean, c.std)
    return (mean + (f" ± {std}" if std else "")) if c.n else "—"


def _flag(c: CellComparison) -> str:
    return {True: "yes", False: "no", None: "—"}[c.within]


def _ratio_text(c: CellComparison) -> str:
    return f"{c.ratio:#.4g}" if math.isfinite(c.ratio) else "—"


def _list_table(comparison: TableComparison) -> tuple[str, list[str], list[list[str]]]:
    table = comparison.table
    several = len(table.metrics) > 1
    paper_size = table.paper_n_train is not None  # the size is selected otherwise: ours beside the paper's
    sizes = ["n_train (ours)", "n_train (paper)"] if paper_size else ["n_train"]
    header = ["row", *(["metric"] if several else []), *sizes, "paper", "ours (mean ± std)", "splits",
              "ours/paper", "within"]
    rows = [[c.value.row, *([c.value.metric.paper] if several else []),
             *([", ".join(map(str, c.sizes)), str(table.paper_n_train)] if paper_size else [_size(c.n_train)]),
             c.value.printed or "not entered", _ours_text(c), str(c.n), _ratio_text(c), _flag(c)]
            for c in comparison.compared]
    return "", header, rows


def _grid_axes(table: PaperTable) -> list[tuple[str, str, Sequence[str], Sequence[str]]]:
    """``(key, "rows" | "columns", order, labels as printed)`` of a grid table's two axes."""
    if not table.grid:
        return []
    return [(table.rows[0], "rows", table.rows[1], table.row_labels),
            (table.columns[0], "columns", table.columns[1], table.column_labels)]


def _grid_tables(comparison: TableComparison) -> list[tuple[str, list[str], list[list[str]]]]:
    """One rows × columns grid per metric and training size; a cell reads ``ours (paper P, ×ratio, within)``."""
    table = comparison.table
    (row_key, row_order), (column_key, column_order) = table.rows, table.columns
    grids = []
    sizes = list(dict.fromkeys(c.n_train for c in comparison.cells))
    for metric in table.metrics.values():
        for size in sizes:
            at = {(c.value.match[row_key], c.value.match[column_key]): c for c in comparison.cells
                  if c.value.metric is metric and c.n_train == size}
            body = [[str(r), *(_grid_cell(at.get((r, col))) for col in column_order)] for r in row_order]
            subtitle = f"{metric.paper}, n_train={_size(size)}"
            grids.append((subtitle, [f"{row_key} \\ {column_key}", *map(str, column_order)], body))
    return grids


def _grid_cell(c: CellComparison | None) -> str:
    """``ours (paper P, ×ratio, within: yes)``; ``—`` for a side that has no value."""
    if c is None or (not c.n and c.value.printed is None):
        return "—"
    if c.value.printed is None:
        return f"{_ours_text(c)} (paper: not entered)"
    extra = f", ×{_ratio_text(c)}, within: {_flag(c)}" if c.n else ""
    return f"{_ours_text(c)} (paper {c.value.printed}{extra})"


def _missing_lines(comparison: TableComparison) -> list[str]:
    """``missing (k of n cells): label, label: reason``, one line per reason; a cell is one place of the table
    (and one training size of a ``per_size`` table), named once whatever the number of metrics it holds."""
    table = comparison.table
    several_sizes = len({c.n_train for c in comparison.cells}) > 1
    places: dict[tuple, dict[str, list[str]]] = {}  # place -> reason -> metrics
    for c in comparison.cells:
        place = (c.value.row, c.value.column, c.n_train)
        reasons = places.setdefault(place, {})
        if not c.n:
            reasons.setdefault(c.reason, []).append(c.value.metric.paper)
    by_reason: dict[str, list[str]] = {}
    for (row, column, size), reasons in places.items():
        for reason, metrics in reasons.items():
            label = row + (f" / {column}" if column is not None else "")
            label += f" at n_train={_size(size)}" if several_sizes else ""
            if len(metrics) < len(table.metrics):
                label += f" ({', '.join(metrics)})"
            printed = [v.printed for v in table.values if (v.row, v.column) == (row, column) and v.printed]
            label += f" [paper {' / '.join(printed)}]" if printed else ""
            by_reason.setdefault(reason, []).append(label)
    return [f"missing ({len(labels)} of {len(places)} cells): {', '.join(labels)}: {reason}"
            for reason, labels in by_reason.items()]


def _ours_name(metric: PaperMetric) -> str:
    return "`params.backbone` of metrics.json" if metric.column == "params" else f"test `{metric.short}`"


def _size(n: int | None) -> str:
    return "—" if n is None or is_missing(n) else str(int(n))


def _table(label: str, entry: Any, path: Path) -> PaperTable:
    where = f"{path}: table {label}"
    if not isinstance(entry, Mapping):
        raise DataError(f"{where}: expected a mapping, got {entry!r}")
    unknown = set(entry) - _TABLE_KEYS
    missing = {"measures", "header", "checked", "provenance", "where", "metrics", "layout",
               "cells"} - set(entry)
    if unknown or missing:
        raise DataError(f"{where}: " + "; ".join(filter(None, [
            missing and f"missing field(s) {', '.join(sorted(missing))}",
            unknown and f"unknown field(s) {', '.join(sorted(unknown))}"])))
    setting = dict(entry["where"] or {})
    _check_columns(setting, f"{where}, where")
    metrics = {}
    for key, spec in (entry["metrics"] or {}).items():
        if not isinstance(spec, Mapping) or set(spec) - _METRIC_KEYS or {"paper", "column", "unit", "why"} - set(spec):
            raise DataError(f"{where}: metric {key!r} needs exactly the fields paper, column, unit, why (and scale)")
        column = str(spec["column"])
        if not column.startswith("test_") and column not in _OURS_COLUMNS:
            raise DataError(f"{where}: metric {key!r} column {column!r} should be test_<metric> or params")
        metrics[str(key)] = PaperMetric(str(key), str(spec["paper"]), column, str(spec["unit"]),
                                        " ".join(str(spec["why"]).split()), float(spec.get("scale", 1.0)))
    if not metrics:
        raise DataError(f"{where}: no metrics")
    layout = entry["layout"]
    if layout not in ("list", "grid"):
        raise DataError(f"{where}: layout {layout!r} should be list or grid")
    header = entry["header"]
    if not isinstance(header, list) or not header or not all(isinstance(h, str) for h in header):
        raise DataError(f"{where}: header should be the paper's heading row, a list of strings, got {header!r}")
    axes, row_labels = {}, None
    for axis, fields in (("rows", {"key", "order", "labels"}), ("columns", {"key", "order"})):
        spec = entry.get(axis)
        if layout == "grid":
            if not isinstance(spec, Mapping) or set(spec) != fields:
                raise DataError(f"{where}: a grid table needs {axis}: {{{', '.join(sorted(fields))}}}")
            _check_columns({spec["key"]: None}, f"{where}, {axis}")
            axes[axis] = (str(spec["key"]), tuple(spec["order"]))
    if layout == "grid":
        row_labels = tuple(map(str, entry["rows"]["labels"]))
        if len(row_labels) != len(axes["rows"][1]):
            raise DataError(f"{where}: rows: {len(row_labels)} labels for {len(axes['rows'][1])} rows")
        if len(header) != 1 + len(axes["columns"][1]):
            raise DataError(f"{where}: header has {len(header)} cells; a grid's is its corner and one label per "
                            f"column ({len(axes['columns'][1])})")
    values = []
    seen = set()
    for i, cell in enumerate(entry["cells"] or []):
        at = f"{where}, cell {i + 1}"
        if not isinstance(cell, Mapping):
            raise DataError(f"{at}: expected a mapping, got {cell!r}")
        match = {k: v for k, v in cell.items() if k not in _CELL_KEYS and k not in metrics}
        _check_columns(match, at)
        if layout == "grid":
            missing_axes = [axes[a][0] for a in axes if axes[a][0] not in match]
            if missing_axes:
                raise DataError(f"{at}: a grid cell needs {', '.join(missing_axes)}")
            row, column = str(match[axes["rows"][0]]), str(match[axes["columns"][0]])
            outside = [f"{k}={v}" for (k, order), v in ((axes["rows"], row), (axes["columns"], column))
                       if v not in map(str, order)]
            if outside:
                raise DataError(f"{at}: {', '.join(outside)} is not in the table's order")
        elif "row" not in cell:
            raise DataError(f"{at}: missing field row")
        else:
            row, column = str(cell["row"]), None
        counterpart = bool(cell.get("counterpart", True))
        if counterpart and not match and "baseline" not in cell:
            raise DataError(f"{at}: no column selects its runs (give e.g. backbone, baseline, or counterpart: false)")
        if (row, column) in seen:
            raise DataError(f"{at}: a second cell at row {row!r}" + (f", column {column!r}" if column else ""))
        seen.add((row, column))
        absent = [k for k in metrics if k not in cell]
        if absent:
            raise DataError(f"{at}: no value for {', '.join(absent)} (null where not entered)")
        note = " ".join(str(cell["note"]).split()) if cell.get("note") else None
        for key, metric in metrics.items():
            printed = _printed(cell[key], f"{at}, {key}")
            if printed is None and entry["checked"]:
                raise DataError(f"{at}, {key}: no value, but the table is checked: true (enter it from the paper)")
            values.append(PaperValue(label, row, column, metric, printed, match, cell.get("baseline"),
                                     counterpart, note))
    if not values:
        raise DataError(f"{where}: no cells")
    paper_n_train = entry.get("paper_n_train")
    if paper_n_train is not None and (not isinstance(paper_n_train, int) or "n_train" in setting):
        raise DataError(f"{where}: paper_n_train should be a number of pairs, given where the setting selects the "
                        f"size otherwise (not by n_train); got {paper_n_train!r}")
    return PaperTable(
        label=label, measures=" ".join(str(entry["measures"]).split()),
        header=tuple(header),
        checked=bool(entry["checked"]), provenance=" ".join(str(entry["provenance"]).split()), where=setting,
        metrics=metrics, values=tuple(values), per_size=bool(entry.get("per_size", False)),
        paper_n_train=paper_n_train, rows=axes.get("rows"), columns=axes.get("columns"), row_labels=row_labels,
    )


def _printed(value: Any, at: str) -> str | None:
    """A value as printed: a string holding a decimal number (``"0.19"``), or None (not entered)."""
    if value is None:
        return None
    if not isinstance(value, str):
        raise DataError(f"{at}: write the value as printed, in quotes (e.g. \"0.19\"), got {value!r}")
    try:
        number = Decimal(value)
    except InvalidOperation:
        number = None
    if number is None or not number.is_finite():
        raise DataError(f"{at}: {value!r} is not a number as printed")
    return value


def _check_columns(spec: Mapping[str, Any], at: str) -> None:
    unknown = [k for k in spec if k not in _MATCH_COLUMNS]
    if unknown:
        raise DataError(f"{at}: {', '.join(map(repr, unknown))} is not a column of the run table "
                        f"(columns: {', '.join(_MATCH_COLUMNS)})")
