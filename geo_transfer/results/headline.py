"""The headline tables of an F sweep: every metric side by side, and the paper's SED / AD layout.

- The *headline table* has one row per backbone and training size, one column per metric
  (:data:`HEADLINE_METRICS`: the epipolar distances, then the relative-pose errors and AUCs), and the
  baselines as rows beside the backbones (one per size, since ``constant`` depends on the training split).
- The *paper's layout* has one row per backbone (and baseline) and, per training size, an SED and an AD column:
  the values the paper's figures plot, laid out as a table.

Both are built from :func:`~geo_transfer.results.tables.summary_table` (mean ± std over splits, baselines
counted once per test set), so their numbers are those of the per-metric tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from geo_transfer.results.collect import GROUP_COLUMNS, test_metrics
from geo_transfer.results.select import group_title, groups, main_runs
from geo_transfer.results.tables import format_mean_std, summary_table

#: Metrics of the headline table, in column order (those a sweep has).
HEADLINE_METRICS = ("sed", "ad", "rot_err_deg", "t_err_deg", "pose_auc@5", "pose_auc@10", "pose_auc@20")
#: Metrics of the paper's layout, per training size.
PAPER_METRICS = ("sed", "ad")
#: Column titles.
METRIC_TITLES = {"sed": "SED", "ad": "AD", "rot_err_deg": "rot. err. (°)", "t_err_deg": "transl. err. (°)",
                 "pose_auc@5": "AUC@5°", "pose_auc@10": "AUC@10°", "pose_auc@20": "AUC@20°"}


@dataclass
class Grid:
    """A table of preformatted cells (rendered by ``grid_markdown`` / ``grid_latex``)."""

    title: str
    header: list[str]
    rows: list[list[str]]
    caption: str


def metric_tables(rows: pd.DataFrame, metrics: Sequence[str]) -> dict[str, pd.DataFrame]:
    """``{metric: summary_table(rows, metric, by=("backbone",), baselines=True)}`` for the metrics ``rows`` has."""
    present = set(test_metrics(rows))
    return {m: summary_table(rows, m, by=("backbone",), baselines=True) for m in metrics if m in present}


def _labels(tables: dict[str, pd.DataFrame]) -> list[str]:
    """Row labels (backbones, then baselines) in the order of the first table, others' extra labels after."""
    seen: dict[str, None] = {}
    for table in tables.values():
        seen.update(dict.fromkeys(table.index.get_level_values("backbone")))
    return list(seen)


def _sizes(tables: dict[str, pd.DataFrame]) -> list:
    return sorted({s for t in tables.values() for s in t.columns.get_level_values(0)})


def _cell(table: pd.DataFrame, label: str, size, empty: str = "—") -> str:
    """``mean ± std`` of one row and size of a summary table (``empty`` where it has none)."""
    if label not in table.index.get_level_values("backbone") or size not in table.columns.get_level_values(0):
        return empty
    row = table.xs(label, level="backbone").iloc[0]
    mean, std = format_mean_std(row[(size, "mean")], row[(size, "std")])
    return (mean + (f" ± {std}" if std else "")) if mean else empty


def headline_grid(rows: pd.DataFrame, title: str) -> Grid | None:
    """One row per (backbone or baseline, training size), one column per :data:`HEADLINE_METRICS` metric."""
    tables = metric_tables(rows, HEADLINE_METRICS)
    if not tables:
        return None
    header = ["backbone", "n_train", *(METRIC_TITLES.get(m, m) for m in tables)]
    body = [[label, str(size), *(_cell(t, label, size) for t in tables.values())]
            for label in _labels(tables) for size in _sizes(tables)]
    caption = (f"{title}: mean ± std over splits; SED, AD and the pose errors lower is better, the pose AUCs "
               "higher; baselines scored on the same test pairs")
    return Grid(f"{title}, all metrics", header, body, caption)


def paper_grid(rows: pd.DataFrame, title: str) -> Grid | None:
    """The paper's layout: one row per backbone or baseline, an SED and an AD column per training size."""
    tables = metric_tables(rows, PAPER_METRICS)
    if not tables:
        return None
    sizes = _sizes(tables)
    header = ["backbone", *(f"{METRIC_TITLES[m]} n={s}" for s in sizes for m in tables)]
    body = [[label, *(_cell(tables[m], label, s) for s in sizes for m in tables)] for label in _labels(tables)]
    return Grid(f"{title}, SED / AD per size (paper layout)", header, body, f"{title}: mean ± std over splits")


def headline_grids(df: pd.DataFrame) -> list[Grid]:
    """Both tables for every F comparison (task, data, pairing) of ``df`` whose runs report a pose metric.

    Stereo sweeps without pose metrics (written before they existed) have the per-metric tables only.
    """
    out = []
    for keys, rows in groups(main_runs(df), GROUP_COLUMNS):
        if keys["task"] != "fmatrix" or not set(test_metrics(rows)) & set(HEADLINE_METRICS[2:]):
            continue
        title = group_title(keys)
        out += [g for g in (headline_grid(rows, title), paper_grid(rows, title)) if g is not None]
    return out
