"""Figures of a sweep: learning curves (per backbone and per initialization), size bars, freeze grid, cross-domain transfer, ablation maps.

Every function takes the tidy run table, writes PNGs (and PDFs with ``pdf=True``) into ``out_dir``
and returns the paths written; when the table lacks the runs a figure needs it prints why and
returns ``[]``. Figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg canvas,
never through ``pyplot``, so they work headless and leave no global figure state behind.

Conventions (the paper's): error bars are std/3 over splits; ViTs are solid lines, CNNs dashed;
one colour per backbone, the same in every figure of a table.

The module is over 400 lines because the figures are one concern: each is a short function over the same
helpers (the canvas, the curve with its error bars, the size axis, the backbone styles, saving), which keep every
figure of a study drawn alike.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.ticker
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from geo_transfer.results.collect import (
    GROUP_COLUMNS,
    SETTING_COLUMNS,
    baseline_names,
    baseline_values,
    lower_is_better,
    test_metrics,
)
from geo_transfer.results.select import (
    ablation_runs,
    backbone_order,
    cross_domain_runs,
    describe_setting,
    freeze_runs,
    group_title,
    groups,
    in_domain,
    main_runs,
    metric_groups,
    select,
    slug,
    varying,
)
from geo_transfer.results.tables import baseline_label, baseline_order, format_mean_std

#: Line style per backbone family; backbones of unknown family get the last.
FAMILY_LINESTYLE = {"vit": "-", "cnn": "--", None: "-."}
#: Error bars are the standard deviation over splits divided by this (the paper's convention).
ERROR_BAR_DIVISOR = 3.0
_BASELINE_STYLES = (":", "-.", (0, (5, 2, 1, 2)), (0, (1, 1)))
_MAX_PANEL_COLUMNS = 4


def plot_learning_curves(
    df: pd.DataFrame, out_dir: str | os.PathLike, metric: str | Sequence[str] | None = None, pdf: bool = False
) -> list[Path]:
    """Metric vs training size (log x), one line per backbone, baselines as horizontal lines.

    One figure per (task, data, pairing, metric) of the main comparison
    (:func:`~geo_transfer.results.select.main_runs`); ``metric=None`` draws every test metric.
    A baseline's level is its mean over all test sets of the group.
    """
    runs = main_runs(df)
    if runs.empty:
        return _skip("learning curves", "no in-domain runs")
    styles = backbone_styles(df)

    def draw(ax, rows, column):
        for backbone, curve in rows.groupby("backbone"):
            _curve(ax, curve, "n_train", column, label=backbone, **styles[backbone])

    return _size_curves(runs, metric, draw, "curve", "solid: ViT, dashed: CNN", out_dir, pdf)


def _size_curves(runs: pd.DataFrame, metric, draw, kind: str, legend: str, out_dir, pdf: bool) -> list[Path]:
    """One figure of metric vs training size (log x) per (task, data, pairing, metric) group of ``runs``:
    ``draw(ax, rows, column)`` draws the lines, the group's baselines are added as horizontal lines (a
    baseline's level is its mean over all test sets of the group); files ``<kind>_<group>_<metric>``."""
    paths: list[Path] = []
    for keys, rows in groups(runs, GROUP_COLUMNS):
        names = [metric] if isinstance(metric, str) else list(metric or test_metrics(rows))
        for name in names:
            column = f"test_{name}"
            if column not in rows or rows[column].isna().all():
                _skip(f"{kind} {group_title(keys)}", f"no values of {name}")
                continue
            fig, (ax,) = _figure(1, width=5.6)
            draw(ax, rows, column)
            for i, baseline in enumerate(baseline_order(baseline_names(rows, name))):
                ax.axhline(baseline_values(rows, baseline, name).mean(), color="0.35", lw=1.2,
                           ls=_BASELINE_STYLES[i % len(_BASELINE_STYLES)], label=baseline_label(baseline, keys["task"]))
            _size_axis(ax, rows["n_train"])
            ax.set(ylabel=name, title=group_title(keys))
            _legend(ax, title=legend)
            paths += _save(fig, out_dir, slug(kind, *keys.values(), name), pdf)
    return paths


def plot_size_bars(
    df: pd.DataFrame, out_dir: str | os.PathLike, metric: str | None = None, pdf: bool = False
) -> list[Path]:
    """Bars of the metric per backbone at the smallest and the largest training size.

    Each bar is annotated with the backbone's parameter count; CNN bars are hatched. One figure per
    (task, data, pairing) of the main comparison.
    """
    runs = main_runs(df)
    if runs.empty:
        return _skip("size bars", "no in-domain runs")
    styles = backbone_styles(df)
    paths: list[Path] = []
    for keys, rows, name in metric_groups(runs, GROUP_COLUMNS, metric):
        column = f"test_{name}"
        sizes = sorted(rows["n_train"].dropna().unique())
        picks = sorted({sizes[0], sizes[-1]})
        order = backbone_order(rows)
        fig, axes = _figure(len(picks), width=max(3.2, 0.55 * len(order) + 1.2))
        for ax, size in zip(axes, picks, strict=True):
            at = rows[rows["n_train"] == size]
            summary = at.groupby("backbone")[column].agg(["mean", "std"]).reindex(order)
            params = at.groupby("backbone")["params"].first().reindex(order)
            errors = summary["std"].fillna(0.0) / ERROR_BAR_DIVISOR
            bars = ax.bar(
                range(len(order)),
                summary["mean"],
                yerr=errors,
                capsize=3,
                color=[styles[b]["color"] for b in order],
                edgecolor="black",
                linewidth=0.5,
            )
            for bar, backbone in zip(bars, order, strict=True):
                if styles[backbone]["ls"] == FAMILY_LINESTYLE["cnn"]:
                    bar.set_hatch("//")
            for x, (mean, err, count) in enumerate(zip(summary["mean"], errors, params, strict=True)):
                if np.isfinite(mean):
                    ax.annotate(
                        format_count(count),
                        (x, mean + err),
                        xytext=(0, 2),
                        textcoords="offset points",
                        ha="center",
                        va="bottom",
                        fontsize=6,
                    )
            ax.set_xticks(range(len(order)), order, rotation=35, ha="right", fontsize=7)
            ax.set_title(f"n_train = {size}", fontsize=9)
            ax.margins(y=0.15)
        axes[0].set_ylabel(name)
        fig.suptitle(group_title(keys), fontsize=10)
        paths += _save(fig, out_dir, slug("bars", *keys.values(), name), pdf)
    return paths


def plot_freeze_grid(
    df: pd.DataFrame, out_dir: str | os.PathLike, metric: str | None = None, pdf: bool = False
) -> list[Path]:
    """Metric vs number of frozen blocks, one line per training size, one panel per backbone.

    Uses the runs that differ only in ``freeze_blocks`` (:func:`~geo_transfer.results.select.freeze_runs`);
    one figure per (task, data, pairing).
    """
    runs = freeze_runs(df)
    if runs.empty:
        return _skip("freeze grid", "no runs that differ only in freeze_blocks")
    others = [c for c in SETTING_COLUMNS if c != "freeze_blocks"]
    paths: list[Path] = []
    for keys, rows, name in metric_groups(runs, GROUP_COLUMNS, metric):
        column = f"test_{name}"
        panels = list(groups(rows, ["backbone", *others]))
        sizes = sorted(rows["n_train"].dropna().unique())
        colours = matplotlib.colormaps["viridis"](np.linspace(0.0, 0.85, len(sizes)))
        fig, axes = _figure(len(panels))
        for ax, (panel, cells) in zip(axes, panels, strict=True):
            for size, curve in cells.groupby("n_train"):
                _curve(
                    ax,
                    curve,
                    "freeze_blocks",
                    column,
                    label=f"n={size}",
                    color=colours[sizes.index(size)],
                    ls="-",
                )
            setting = describe_setting(cells, others)
            ax.set_title(
                panel["backbone"] + (f"\n{setting}" if len(panels) > 1 and setting else ""), fontsize=8
            )
            ax.set_xlabel("frozen blocks")
            ax.legend(fontsize=7)
        axes[0].set_ylabel(name)
        fig.suptitle(group_title(keys), fontsize=10)
        paths += _save(fig, out_dir, slug("freeze", *keys.values(), name), pdf)
    return paths


def plot_cross_domain(
    df: pd.DataFrame, out_dir: str | os.PathLike, metric: str | None = None, pdf: bool = False
) -> list[Path]:
    """Cross-domain transfer: zero-shot and fine-tuned runs against the in-domain bests.

    One figure per (task, source, target, pairing). Fine-tuned runs (``source`` set) are lines over
    the target training size, one per (backbone, finetune); zero-shot runs are dashed horizontal
    levels in the backbone's colour. References from the main in-domain comparison: *target-best*
    is, per size, the best backbone's mean when trained on the target itself (the bar to reach);
    *source-best* is the best mean on the source dataset's own test set over all backbones and
    sizes (what the initialising models achieve at home).
    """
    cross = cross_domain_runs(df)
    if cross.empty:
        return _skip("cross-domain", "no runs with a source checkpoint")
    reference = main_runs(df)
    styles = backbone_styles(df)
    paths: list[Path] = []
    for keys, rows, name in metric_groups(cross, ["task", "source", "target", "pairing"], metric):
        column = f"test_{name}"
        best = np.nanmin if lower_is_better(name) else np.nanmax
        fig, (ax,) = _figure(1, width=6.2)
        tuned, zero = rows[~rows["zero_shot"]], rows[rows["zero_shot"]]
        for run, curve in groups(tuned, ["backbone", "finetune"]):
            style = {**styles[run["backbone"]], "ls": "-"}
            _curve(
                ax,
                curve,
                "n_train",
                column,
                label=f"{run['backbone']} ({run['finetune'] or 'fine-tuned'})",
                **style,
            )
        for run, level in groups(zero, ["backbone"]):
            ax.axhline(
                level[column].mean(),
                color=styles[run["backbone"]]["color"],
                ls="--",
                lw=1.2,
                label=f"{run['backbone']} zero-shot",
            )
        shared = {"task": keys["task"], "pairing": keys["pairing"]}
        target = select(reference, {**shared, "data": keys["target"]})
        sizes = pd.concat([tuned["n_train"], target["n_train"]]).dropna()
        if not target.empty:
            per_size = (
                target.groupby(["n_train", "backbone"])[column].mean().groupby(level="n_train").agg(best)
            )
            ax.plot(
                per_size.index.astype(float),
                per_size.to_numpy(),
                color="black",
                lw=2,
                marker="s",
                ms=4,
                label=f"target-best ({keys['target']})",
            )
        source = select(reference, {**shared, "data": keys["source"]})
        if not source.empty:
            level = best(source.groupby(["n_train", "backbone"])[column].mean().to_numpy())
            ax.axhline(level, color="black", ls=":", lw=1.5, label=f"source-best ({keys['source']} test)")
        if len(sizes):
            _size_axis(ax, sizes)
        else:
            ax.set_xticks([])
        ax.set(ylabel=name, title=group_title(keys))
        _legend(ax)
        paths += _save(
            fig,
            out_dir,
            slug("crossdomain", keys["task"], keys["source"], "to", keys["target"], keys["pairing"], name),
            pdf,
        )
    return paths


def plot_ablation(
    df: pd.DataFrame, out_dir: str | os.PathLike, metric: str | None = None, pdf: bool = False
) -> list[Path]:
    """Heat map of the metric over encoder features (rows) × inputs (columns), annotated with means.

    Uses the runs that differ only in ``encoder.features``/``encoder.inputs``
    (:func:`~geo_transfer.results.select.ablation_runs`): one panel per (backbone, size, other
    settings), one figure per (task, data, pairing). Combinations not run are grey.
    """
    runs = ablation_runs(df)
    if runs.empty:
        return _skip("ablation", "no runs that differ only in encoder features/inputs")
    others = [c for c in SETTING_COLUMNS if c not in ("features", "inputs")]
    paths: list[Path] = []
    for keys, rows, name in metric_groups(runs, GROUP_COLUMNS, metric):
        column = f"test_{name}"
        rows = rows.assign(
            features=rows["features"].fillna("—").astype(str), inputs=rows["inputs"].fillna("—").astype(str)
        )
        panels = list(groups(rows, ["backbone", "n_train", *others]))
        fig, axes = _figure(len(panels), height=3.0)
        cmap = matplotlib.colormaps["viridis_r" if lower_is_better(name) else "viridis"].with_extremes(
            bad="0.85"
        )
        for ax, (panel, cells) in zip(axes, panels, strict=True):
            grid = cells.groupby(["features", "inputs"])[column].mean().unstack("inputs")
            values = grid.to_numpy(float)
            image = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, aspect="auto")
            for (i, j), value in np.ndenumerate(values):
                if np.isfinite(value):
                    ax.text(
                        j,
                        i,
                        format_mean_std(value, math.nan)[0],
                        ha="center",
                        va="center",
                        fontsize=8,
                        color="white" if image.norm(value) > 0.5 else "black",
                    )
            ax.set_xticks(range(grid.shape[1]), grid.columns, fontsize=7)
            ax.set_yticks(range(grid.shape[0]), grid.index, fontsize=7)
            ax.set(xlabel="inputs", ylabel="features", title=f"{panel['backbone']}, n={panel['n_train']}")
            fig.colorbar(image, ax=ax, shrink=0.8, label=name)
        fig.suptitle(group_title(keys), fontsize=10)
        paths += _save(fig, out_dir, slug("ablation", *keys.values(), name), pdf)
    return paths


def plot_init_curves(
    df: pd.DataFrame, out_dir: str | os.PathLike, metric: str | Sequence[str] | None = None, pdf: bool = False
) -> list[Path]:
    """Metric vs training size (log x), one line per initialization: pretrained (solid) and random (dashed).

    The paper's question in one figure: how much pretrained features help at each training size. Drawn over the
    in-domain runs of backbones trained both ways with otherwise equal settings; one figure per (task, data,
    pairing, metric), ``metric=None`` draws every test metric; baselines as horizontal lines.
    """
    others = [c for c in SETTING_COLUMNS if c != "pretrained"]
    runs = varying(in_domain(df), ["pretrained"], [*GROUP_COLUMNS, "backbone", *others])
    if runs.empty:
        return _skip("init curves", "no backbone trained both pretrained and from a random initialization")
    styles = backbone_styles(df)

    def draw(ax, rows, column):
        for (backbone, pretrained), curve in rows.groupby(["backbone", "pretrained"]):
            label = f"{backbone}, {'pretrained' if pretrained else 'random init'}"
            _curve(ax, curve, "n_train", column, label=label, color=styles[backbone]["color"],
                   ls="-" if pretrained else "--")

    return _size_curves(runs, metric, draw, "init", "solid: pretrained, dashed: random init", out_dir, pdf)


def plot_all(
    df: pd.DataFrame, out_dir: str | os.PathLike, metric: str | None = None, pdf: bool = False
) -> dict[str, list[Path]]:
    """Every figure of this module; ``{figure kind: paths}`` (learning curves for every metric)."""
    return {
        "learning_curves": plot_learning_curves(df, out_dir, None, pdf),
        "init_curves": plot_init_curves(df, out_dir, None, pdf),
        "size_bars": plot_size_bars(df, out_dir, metric, pdf),
        "freeze_grid": plot_freeze_grid(df, out_dir, metric, pdf),
        "cross_domain": plot_cross_domain(df, out_dir, metric, pdf),
        "ablation": plot_ablation(df, out_dir, metric, pdf),
    }


def plot_step_curves(
    df: pd.DataFrame, path: str | os.PathLike, metrics: Sequence[str] = ("sed", "rot_err_deg", "t_err_deg"),
    reference_order: Sequence[str] = ("constant", "eight_point", "gt"),
) -> Path:
    """Test metrics against optimizer steps, one line per run, reference predictors as horizontal lines.

    Args:
        df: one row per run and evaluation: ``run`` (label), ``step``, and the ``metrics``; rows without a
            ``step`` are reference predictors (``run`` = their name, e.g. ``constant``), drawn as lines across
            (the first row of each name, where there is one per training size).
        path: the PNG to write.
        metrics: one panel each (SED on a log axis).
        reference_order: the references drawn, in this order, where present.

    Returns:
        ``path``.
    """
    runs = df[df["step"].notna()]
    refs = df[df["step"].isna()].drop_duplicates("run").set_index("run")  # one line per reference
    fig, axes = _figure(len(metrics), width=4.0, height=3.2)
    palette = matplotlib.colormaps["tab10"]
    labels = list(dict.fromkeys(runs["run"]))
    for ax, metric in zip(axes, metrics, strict=True):
        for i, label in enumerate(labels):
            rows = runs[runs["run"] == label].sort_values("step")
            ax.plot(rows["step"].clip(lower=1), rows[metric], marker="o", ms=3, lw=1.5, color=palette(i % 10),
                    label=label)
        for j, name in enumerate(n for n in reference_order if n in refs.index):
            value = refs.loc[name, metric]
            if np.isfinite(value) and (metric != "sed" or value > 0):
                ax.axhline(value, color="0.3", ls=_BASELINE_STYLES[j % len(_BASELINE_STYLES)], lw=1.2,
                           label=baseline_label(name, "fmatrix"))
        ax.set_xscale("log")
        if metric == "sed":
            ax.set_yscale("log")
        ax.set_xlabel("optimizer steps (step 0 drawn at 1)")
        ax.set_title({"sed": "test SED (px²)", "rot_err_deg": "test rotation error (°)",
                      "t_err_deg": "test translation error (°)",
                      "pose_auc@10": "test pose AUC@10"}.get(metric, metric), fontsize=9)
        ax.grid(alpha=0.3)
    _legend(axes[-1])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=150)
    return path


def backbone_styles(df: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """``{backbone: {"color", "ls"}}``: a fixed colour per backbone, line style by family."""
    backbones = sorted(df["backbone"].dropna().unique())
    palette = matplotlib.colormaps["tab10" if len(backbones) <= 10 else "tab20"]
    family = df.groupby("backbone")["family"].first()
    return {
        b: {
            "color": palette(i % palette.N),
            "ls": FAMILY_LINESTYLE.get(family.get(b), FAMILY_LINESTYLE[None]),
        }
        for i, b in enumerate(backbones)
    }


def format_count(n: Any) -> str:
    """A parameter count for an annotation: ``85_800_000`` -> ``"85.8M"``, missing -> ``""``."""
    if n is None or pd.isna(n):
        return ""
    n = float(n)
    for scale, suffix in ((1e9, "B"), (1e6, "M"), (1e3, "k")):
        if abs(n) >= scale:
            return f"{n / scale:.3g}{suffix}"
    return f"{n:.0f}"


# --- helpers ----------------------------------------------------------------------------------


def _curve(ax, rows: pd.DataFrame, x: str, column: str, label: str, color: Any, ls: Any) -> None:
    """Mean of ``column`` over repetitions vs ``x``, with error bars std / :data:`ERROR_BAR_DIVISOR`."""
    summary = rows.groupby(x)[column].agg(["mean", "std"]).dropna(subset=["mean"]).sort_index()
    ax.errorbar(
        summary.index.astype(float),
        summary["mean"],
        yerr=summary["std"].fillna(0.0) / ERROR_BAR_DIVISOR,
        label=label,
        color=color,
        ls=ls,
        marker="o",
        ms=4,
        capsize=3,
        lw=1.5,
    )


def _size_axis(ax, sizes: pd.Series) -> None:
    """Log x axis with a labelled tick at every training size that was run."""
    ticks = sorted(float(s) for s in pd.unique(sizes.dropna()) if s > 0)
    ax.set_xscale("log")
    ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
    ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
    ax.set_xlabel("training pairs")
    ax.grid(alpha=0.3)


def _legend(ax, title: str | None = None) -> None:
    """Legend beside the axes: with baselines and many backbones it would cover the curves inside."""
    ax.legend(
        fontsize=7,
        title=title,
        title_fontsize=7,
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        borderaxespad=0,
    )


def _figure(panels: int, width: float = 4.2, height: float = 3.3) -> tuple[Figure, list[Any]]:
    """A headless figure with ``panels`` axes, at most :data:`_MAX_PANEL_COLUMNS` per row."""
    ncols = min(panels, _MAX_PANEL_COLUMNS)
    nrows = math.ceil(panels / ncols)
    fig = Figure(figsize=(width * ncols, height * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel().tolist()
    for extra in axes[panels:]:
        extra.set_visible(False)
    return fig, axes[:panels]


def _save(fig: Figure, out_dir: str | os.PathLike, stem: str, pdf: bool) -> list[Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{stem}.png"] + ([out / f"{stem}.pdf"] if pdf else [])
    for path in paths:
        fig.savefig(path, dpi=150)
    return paths


def _skip(figure: str, reason: str) -> list[Path]:
    print(f"skipped {figure}: {reason}")
    return []
