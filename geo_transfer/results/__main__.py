"""``python -m geo_transfer.results SWEEP_DIR... --out DIR [--metric sed] [--pdf]``.

Collects every run below the sweep directories, writes ``runs.csv``, ``summary.md``,
``summary.tex`` and the figures into ``--out``, and prints which runs completed, failed or were
interrupted. Exit status: 0 when at least one run completed, 1 when none did, 2 for bad arguments
(e.g. a sweep directory that does not exist: one ``error:`` line).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from geo_transfer.errors import run_command
from geo_transfer.results.collect import PRIMARY_METRIC, collect_runs
from geo_transfer.results.report import write_results


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m geo_transfer.results",
        description="Summarise sweep run directories into tables and figures.",
    )
    parser.add_argument(
        "sweeps", nargs="+", help="sweep (Hydra multirun) or run directories, searched recursively"
    )
    parser.add_argument(
        "--out", required=True, help="directory for runs.csv, summary.md, summary.tex and figures"
    )
    parser.add_argument(
        "--metric",
        default=None,
        help="test metric of the tables and figures where a task has it (default per task: "
        + ", ".join(f"{task}: {m}" for task, m in PRIMARY_METRIC.items())
        + "); learning curves are drawn for every metric",
    )
    parser.add_argument("--pdf", action="store_true", help="also save every figure as PDF")
    args = parser.parse_args(argv)
    return run_command(lambda: summarise(args.sweeps, args.out, args.metric, args.pdf))


def summarise(sweeps: Sequence[str], out: str, metric: str | None, pdf: bool) -> int:
    """Collect the runs below ``sweeps``, write the tables and figures into ``out``; the exit status (see above)."""
    collection = collect_runs(sweeps)
    print(collection.report())
    written = write_results(collection, out, metric, pdf)
    print(f"wrote {written['csv'][0]}, {written['markdown'][0]}, {written['latex'][0]}")
    print(f"wrote {len(written['figures'])} figure file(s) into {out}")
    return 0 if len(collection.df) else 1


if __name__ == "__main__":
    sys.exit(main())
