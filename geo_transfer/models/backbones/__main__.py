"""Command line of the backbone registry and its weights::

    python -m geo_transfer.models.backbones list [--dir weights] [--tag TAG ...]
    python -m geo_transfer.models.backbones download [--dir weights] [--force] [--beyond] [--tag TAG ...] [NAME ...]

``list`` prints every registered backbone with its tags and parameter counts (counted on the meta device: nothing
is allocated or downloaded). ``download`` (the Makefile's ``weights`` target) fetches weight files on a machine
with network access; with no name and no tag, the paper's seven. Bad input (an unknown name or tag, an unreachable
hub, a failed download) is one ``error:`` line and exit status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

import torch

from geo_transfer.errors import run_command
from geo_transfer.models.backbones.factory import create_backbone
from geo_transfer.models.backbones.registry import BACKBONES, TAGS, tagged
from geo_transfer.models.backbones.weight_files import weights_path
from geo_transfer.models.backbones.weights import download_weights, weights_source


def _format_millions(n: int | None) -> str:
    return "-" if n is None else f"{n / 1e6:.2f}M"


def _selected(names: Sequence[str], tags: Sequence[str]) -> list[str]:
    """``names`` followed by every backbone carrying one of ``tags`` (each name once, registry order for tags)."""
    out = list(names)
    for tag in tags:
        out += [n for n in tagged(tag) if n not in out]
    return out


def list_backbones(weights_dir: str, tags: Sequence[str] = ()) -> None:
    """Print the registry: one row per backbone with its parameter counts, counted on the meta device (no memory,
    no weights): ``params`` the tower as released (heads included: our counting rule, the paper gives counts
    only; docs/results.md compares them), ``in_use`` what the encoder runs (heads and pools it does not use
    dropped), ``table1`` the paper's value."""
    header = ["name", "family", "library", "tags", "source", "params", "in_use", "table1", "weights"]
    rows = []
    for name in _selected([], tags) if tags else list(BACKBONES):
        spec = BACKBONES[name]
        path = weights_path(name, weights_dir)
        with torch.device("meta"):
            counts = create_backbone(name, pretrained=False).param_counts()
        rows.append([name, spec.family, spec.library, ",".join(sorted(spec.tags)) or "-", weights_source(name),
                     _format_millions(counts["backbone"]), _format_millions(counts["in_use"]),
                     _format_millions(spec.paper_params), str(path) if path.is_file() else "missing"])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    for r in [header, *rows]:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m geo_transfer.models.backbones",
                                     description="The backbone registry and its weight files.")
    sub = parser.add_subparsers(dest="command", required=True)
    dl = sub.add_parser("download", help="fetch pretrained weights into the weights folder")
    dl.add_argument("--dir", default="weights", help="weights folder (default: weights)")
    dl.add_argument("--force", action="store_true", help="fetch (or convert) again the files already present")
    dl.add_argument("--beyond", action="store_true",
                    help=f"also the backbones beyond the paper ({' '.join(tagged('beyond'))}); without names, "
                         f"the paper's seven and these")
    dl.add_argument("--tag", action="append", default=[], choices=TAGS, help="also every backbone with this tag")
    dl.add_argument("names", nargs="*", metavar="NAME",
                    help=f"backbones to fetch (default: {' '.join(tagged('paper'))}); choices: {', '.join(BACKBONES)}")
    ls = sub.add_parser("list", help="print the registered backbones with their tags and parameter counts")
    ls.add_argument("--dir", default="weights", help="weights folder to check for files (default: weights)")
    ls.add_argument("--tag", action="append", default=[], choices=TAGS, help="only the backbones with this tag")
    args = parser.parse_args(argv)
    # Progress of the backbone modules only; the libraries' own INFO chatter stays hidden.
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    logging.getLogger("geo_transfer.models.backbones").setLevel(logging.INFO)

    def command() -> int:
        if args.command == "download":
            # --beyond: the six beyond the paper, after the names given, or after the paper's seven without names
            tags = [*((["beyond"] if args.names else ["paper", "beyond"]) if args.beyond else []), *args.tag]
            for path in download_weights(_selected(args.names, tags), args.dir, force=args.force):
                print(path)
        else:
            list_backbones(args.dir, args.tag)
        return 0

    return run_command(command)


if __name__ == "__main__":
    sys.exit(main())
