"""The demo's comparison: the same network trained pretrained and from a random initialization.

``make demo`` runs ``python train.py experiment=demo``, a two-job Hydra multirun (``backbone.pretrained=true,false``);
when both jobs are done, :class:`DemoTable` prints one table (zero-transform baseline, random init, pretrained, and
their ratios) and writes it beside the runs as ``table.md``. It can also be printed again later::

    python -m geo_transfer.demo outputs/demo/<time>
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pandas as pd

from geo_transfer.errors import GeoTransferError, report_user_error, run_command
from geo_transfer.results.collect import collect_runs

#: Columns two runs of the comparison must share; otherwise the table would compare different experiments.
SHARED_COLUMNS = ("task", "data", "backbone", "n_train", "split", "seed", "freeze_blocks", "frozen", "finetune",
                  "inputs", "features", "params_total")
METRICS = {"shift_l2_px": "shift error (px)", "angle_mae_deg": "angle error (deg)"}


class DemoError(GeoTransferError):
    """The demo's runs cannot be compared: one failed or is missing, or they differ in more than the init."""


def comparison_rows(sweep_dir: str | Path) -> tuple[pd.Series, pd.Series]:
    """The (pretrained, random init) rows of the demo sweep, checked to differ only in the initialization.

    Raises:
        DemoError: a run failed or is missing, or the two runs differ in a :data:`SHARED_COLUMNS` column or in
            their test pairs (the zero-baseline errors).
    """
    runs = collect_runs(sweep_dir)
    if runs.failed or runs.incomplete or runs.malformed:
        raise DemoError(f"not every demo run completed under {sweep_dir}:\n{runs.report()}")
    df = runs.df
    by_init = {v: df[df["pretrained"] == v] for v in (True, False)}
    if any(len(rows) != 1 for rows in by_init.values()):
        raise DemoError(f"{sweep_dir}: expected one pretrained and one random-init run, found "
                        f"{len(by_init[True])} and {len(by_init[False])} (of {len(df)} runs)")
    pre, rnd = by_init[True].iloc[0], by_init[False].iloc[0]
    differ = [c for c in SHARED_COLUMNS if str(pre[c]) != str(rnd[c])]
    differ += [f"zero_{m}" for m in METRICS if abs(pre[f"zero_{m}"] - rnd[f"zero_{m}"]) > 1e-6 * abs(pre[f"zero_{m}"])]
    if differ:
        raise DemoError(f"{sweep_dir}: the pretrained and random-init runs differ in more than the initialization: "
                        + ", ".join(f"{c} ({pre[c]} vs {rnd[c]})" for c in differ))
    return pre, rnd


def demo_table(sweep_dir: str | Path) -> str:
    """The demo's result as a Markdown table, with a line that says what was compared."""
    pre, rnd = comparison_rows(sweep_dir)
    head = "| test error (lower is better) | " + " | ".join(
        f"{label} | ratio to zero" for label in METRICS.values()) + " |"
    lines = [
        f"{pre['task']} task on {pre['data']}: {pre['backbone']}, stem + {pre['freeze_blocks']} stages frozen, "
        f"{pre['n_train']} training pairs, seed {pre['seed']}; tested on photos neither run saw",
        "",
        head,
        "|" + "---|" * (1 + 2 * len(METRICS)),
    ]

    def row(label: str, values: dict[str, float]) -> str:
        cells = [f"{values[m]:.2f} | {values[m] / pre[f'zero_{m}']:.2f}" for m in METRICS]
        return f"| {label} | " + " | ".join(cells) + " |"

    lines.append(row("zero transform (baseline)", {m: pre[f"zero_{m}"] for m in METRICS}))
    lines.append(row("random init", {m: rnd[f"test_{m}"] for m in METRICS}))
    lines.append(row("pretrained (ImageNet)", {m: pre[f"test_{m}"] for m in METRICS}))
    ratios = ", ".join(f"{METRICS[m].split(' (')[0]} {pre[f'test_{m}'] / rnd[f'test_{m}']:.2f}" for m in METRICS)
    lines += ["", f"pretrained / random init: {ratios}  (below 1: pretrained is better)",
              f"runs: {Path(pre['run_dir']).parent}"]
    return "\n".join(lines)


def _hydra_callback_base() -> type:
    from hydra.experimental.callback import Callback

    return Callback


class DemoTable(_hydra_callback_base()):
    """Hydra callback: at the end of the demo multirun, print :func:`demo_table` and save it as ``table.md``.

    A run that failed, or runs that cannot be compared, end the command with the reason as one ``error:`` line and
    status 2, as every command line of the project (:mod:`geo_transfer.errors`).
    """

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            table = demo_table(sweep_dir)
        except GeoTransferError as e:  # DemoError, and what collecting the runs raises (the sweep directory gone)
            sys.exit(report_user_error(e))
        (sweep_dir / "table.md").write_text(table + "\n")
        print("\n" + table)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m geo_transfer.demo SWEEP_DIR", file=sys.stderr)
        return 2

    def show() -> int:
        print(demo_table(args[0]))
        return 0

    return run_command(show)


if __name__ == "__main__":
    sys.exit(main())
