"""``python -m geo_transfer.data fetch|check|prepare``: from an empty account to the caches every job of a grid reads.

::

    python -m geo_transfer.data fetch kitti --root /shared/data/kitti_odometry --accept-terms
    python -m geo_transfer.data check kitti --root /shared/data/kitti_odometry
    python -m geo_transfer.data prepare experiment=kitti_grid data.root=/shared/data/kitti_odometry

``fetch`` (:mod:`geo_transfer.data.commands.fetch`) downloads, checks and extracts a data set; ``check``
(:mod:`geo_transfer.data.commands.check`) prints one table of what a tree lacks and exits 2 when a grid could not run on it;
``prepare`` (:mod:`geo_transfer.data.commands.prepare`) builds the caches of every job of a grid once. Bad input exits 2 with
one ``error:`` line (:func:`geo_transfer.errors.run_command`).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from geo_transfer.data.commands.check import HEADER_MODES, Report
from geo_transfer.data.commands.fetch import BASE_URL_ENV, fetch
from geo_transfer.data.commands.release import Release
from geo_transfer.data.flyingthings import flyingthings_official
from geo_transfer.data.imagenette import imagenette_official
from geo_transfer.data.kitti import kitti_official
from geo_transfer.errors import DataError, run_command

#: The data sets the commands know, by the name the command line takes (the ``data=`` config of each).
RELEASES: dict[str, Release] = {r.name: r for r in (kitti_official.RELEASE, flyingthings_official.RELEASE,
                                                     imagenette_official.RELEASE)}
PROJECT = Path(__file__).resolve().parents[3]


def default_root(release: Release) -> Path:
    """``$GEO_TRANSFER_DATA/<folder>`` or ``<project>/data/<folder>``, where ``conf/data/<name>.yaml`` looks."""
    return Path(os.environ.get("GEO_TRANSFER_DATA", PROJECT / "data")) / release.folder


def _options(args: argparse.Namespace) -> dict:
    out = {"headers": getattr(args, "headers", "sample")}
    if getattr(args, "sequences", None):
        out["sequences"] = kitti_official.parse_sequences(args.sequences)
    if getattr(args, "letters", None):
        out["letters"] = flyingthings_official.parse_letters(args.letters)
    return out


def run_check(name: str, root: Path, args: argparse.Namespace) -> Report:
    """The full check of one data set's tree, as ``check`` prints it."""
    if name == "kitti":
        seqs = kitti_official.parse_sequences(args.sequences)
        return kitti_official.check_kitti(root, seqs, needed=seqs, pairing=args.pairing,
                                          frame_range=args.frame_range, headers=args.headers)
    if name == "flyingthings":
        return flyingthings_official.check_flyingthings(root, args.letters, pairing=args.pairing,
                                                        headers=args.headers)
    return imagenette_official.check_imagenette(root, headers=args.headers)


def _check(args: argparse.Namespace) -> int:
    release = RELEASES[args.name]
    root = Path(args.root).expanduser() if args.root else default_root(release)
    report = run_check(args.name, root, args)
    print(report.table())
    if report.blocking:
        raise DataError(f"{root}: a grid cannot run on this {args.name} tree: {len(report.blocking)} items it needs are "
                        "missing or wrong (the table above)")
    return 0


def _fetch(args: argparse.Namespace) -> int:
    release = RELEASES[args.name]
    root = Path(args.root).expanduser() if args.root else default_root(release)
    report = fetch(release, root, _options(args), from_archives=args.from_archives, accept_terms=args.accept_terms,
                   base_url=args.base_url, downloads=args.downloads, keep_archives=args.keep_archives,
                   retries=args.retries)
    if report.problems:
        print(report.table())
    return 0


def _prepare(args: argparse.Namespace) -> int:
    from geo_transfer.data.commands.prepare import prepare

    prepare(args.overrides, workers=args.workers)
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m geo_transfer.data", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    names = sorted(RELEASES)

    f = sub.add_parser("fetch", help="download (or take the downloaded archives of) a data set and extract it")
    f.add_argument("name", choices=names)
    f.add_argument("--root", help="the tree to create (default: $GEO_TRANSFER_DATA/<name's folder>)")
    f.add_argument("--from-archives", nargs="+", metavar="PATH",
                   help="folders or files holding the archives, downloaded by hand from the publisher")
    f.add_argument("--accept-terms", action="store_true",
                   help="you have read and accept the data set's terms (needed to download KITTI or FlyingThings3D)")
    f.add_argument("--base-url", help=f"a mirror serving the archives under their file names (or ${BASE_URL_ENV})")
    f.add_argument("--downloads", help="where archives are downloaded (default: .<root>.downloads beside the root)")
    f.add_argument("--keep-archives", action="store_true", help="keep downloaded archives after extracting them")
    f.add_argument("--retries", type=int, default=5, help="resumptions of a transfer that breaks off (default 5)")
    f.add_argument("--sequences", help="kitti: sequences to extract, e.g. 00,02 (default: 00-10, those with poses)")
    f.add_argument("--letters", help="flyingthings: subsets to extract, e.g. A,B (default: A,B,C)")
    f.set_defaults(run=_fetch, headers="sample")

    c = sub.add_parser("check", help="print one table of what a tree lacks; exit 2 if a grid could not run on it")
    c.add_argument("name", choices=names)
    c.add_argument("--root", help="the tree (default: $GEO_TRANSFER_DATA/<name's folder>)")
    c.add_argument("--sequences", help="kitti: only these sequences, all needed (default: 00-10; the grids need "
                                       "those of conf/data/kitti.yaml)")
    c.add_argument("--frame-range", nargs=2, type=int, metavar=("START", "STOP"),
                   help="kitti: only frames [START, STOP) of each sequence (as data.frame_range)")
    c.add_argument("--letters", help="flyingthings: only these subsets (default: A,B,C)")
    c.add_argument("--pairing", choices=("both", "stereo", "sequential"), default="both",
                   help="what is needed: stereo pairs (both cameras, calibration), sequential (poses), or both")
    c.add_argument("--headers", choices=HEADER_MODES, default="all",
                   help="image headers read: all (default), sample (first, middle, last per folder) or none")
    c.set_defaults(run=_check)

    r = sub.add_parser("prepare", help="build every cache every job of a grid needs, once",
                       description="python -m geo_transfer.data prepare experiment=<grid> [overrides ...]")
    r.add_argument("overrides", nargs="+", help="experiment=<grid> and any Hydra overrides, as for train.py -m")
    r.add_argument("--workers", type=int, default=None, help="threads (default: the CPUs this job may use)")
    r.set_defaults(run=_prepare)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    return run_command(lambda: args.run(args))
