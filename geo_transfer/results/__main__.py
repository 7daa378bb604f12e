"""``python -m geo_transfer.results SWEEP_DIR... --out DIR [--metric sed] [--pdf] [--paper]``.

Collects every run below the sweep directories, writes ``runs.csv``, ``summary.md``,
``summary.tex`` and the figures into ``--out``, and prints which runs completed, failed or were
interrupted. ``--paper`` also prints the reference paper's values beside the sweep's, cell by cell
(:mod:`geo_transfer.results.paper`), and writes them as ``paper.md`` and ``paper.tex`` into ``--out``; with
``--paper``, ``--out`` may be left out to print the comparison only. Exit status: 0 when at least one run
completed, 1 when none did, 2 for bad arguments (e.g. a sweep directory that does not exist: one ``error:`` line).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from geo_transfer.errors import run_command
from geo_transfer.results.collect import (
    PRIMARY_METRIC,
    RETRY_MODES,
    check_pooling,
    collect_runs,
    select_attempts,
)
from geo_transfer.results.paper import compare_with_paper, paper_markdown, write_paper_comparison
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
        "--out",
        default=None,
        help="directory for runs.csv, summary.md, summary.tex and figures (and paper.md, paper.tex with --paper); "
        "required unless --paper is given",
    )
    parser.add_argument(
        "--metric",
        default=None,
        help="test metric of the tables and figures where a task has it (default per task: "
        + ", ".join(f"{task}: {m}" for task, m in PRIMARY_METRIC.items())
        + "); learning curves are drawn for every metric",
    )
    parser.add_argument("--pdf", action="store_true", help="also save every figure as PDF")
    parser.add_argument(
        "--retries", choices=RETRY_MODES, default="replace",
        help="runs that did not learn and their retries with the next seed (protocol=authors): replace (default, "
        "the authors' means: each job counted once, with the attempt that ended its chain), first (each job's "
        "first attempt, learned or not), all (every run)",
    )
    parser.add_argument(
        "--pool", action="append", default=[], metavar="KEY",
        help="average runs that differ in config KEY (e.g. optim.lr) in one cell all the same, and say so; without "
        "it, runs that differ in anything but split and seed are never averaged (repeat for several keys)",
    )
    parser.add_argument(
        "--paper",
        action="store_true",
        help="print the paper's values (arXiv 2510.04794) beside the sweep's for every cell the paper has: "
        "ours as mean ± std over splits, the ratio, whether the paper's value lies within our spread",
    )
    args = parser.parse_args(argv)
    if args.out is None and not args.paper:
        parser.error("--out is required (or give --paper to print the comparison with the paper only)")
    return run_command(lambda: summarise(args.sweeps, args.out, args.metric, args.pdf, args.retries, paper=args.paper,
                                         pool=args.pool))


def summarise(
    sweeps: Sequence[str], out: str | None, metric: str | None, pdf: bool, retries: str = "replace",
    paper: bool = False, pool: Sequence[str] = (),
) -> int:
    """Collect the runs below ``sweeps``, keep the attempts ``retries`` selects, write the tables and figures into
    ``out`` (unless None), and with ``paper`` print (and write) the comparison with the paper's values; the exit
    status (see above). Runs that differ in a config key besides split and seed are never averaged into one
    cell unless ``pool`` names the key (:func:`~geo_transfer.results.collect.check_pooling`)."""
    collection = collect_runs(sweeps)
    check_pooling(collection, pool)
    print(collection.report())
    n_failed = int(collection.df["not_learning"].sum()) if len(collection.df) else 0
    if n_failed:
        print(f"{n_failed} run(s) met the authors' not-learning criterion; tables with --retries {retries}")
    collection.df = select_attempts(collection.df, retries)
    if out is not None:
        written = write_results(collection, out, metric, pdf)
        print(f"wrote {written['csv'][0]}, {written['markdown'][0]}, {written['latex'][0]}")
        print(f"wrote {len(written['figures'])} figure file(s) into {out}")
    if paper:
        comparison = compare_with_paper(collection.df)
        print()
        print(paper_markdown(comparison))
        if out is not None:
            print("wrote " + ", ".join(map(str, write_paper_comparison(comparison, out))))
    return 0 if len(collection.df) else 1


if __name__ == "__main__":
    sys.exit(main())
