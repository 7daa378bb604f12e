"""Size a sweep before submitting it: ``python -m geo_transfer.run.sweeps plan experiment=kitti_grid``.

For every job of the experiment's grid (``hydra.sweeper.params``, with sweep overrides given on the command line
replacing an axis, as ``-m`` does) it prints the training pairs, the global batch, the epochs and the optimizer
steps the training budget allows (``budget``, :func:`geo_transfer.run.budget.epochs_for`), and the grid's total. In
``budget.mode=epochs`` the steps are an upper bound: early stopping may end a job sooner.

A ``data.ratio`` job (the KITTI grids' axis) is sized from the benchmark's sequence lengths
(:data:`geo_transfer.data.kitti.kitti_datamodule.SEQUENCE_FRAMES`): ``max(8, int(frames * ratio))`` pairs per training
sequence, as the data module takes them. With the authors' stopping rule (``budget.stopping=authors``) a job may run
up to twice its epochs; the steps shown are the budget's ``N`` epochs, the cap is printed beside the total.

``--compare-protocols`` plans the sweep under ``protocol=authors`` and ``protocol=ours`` and prints both tables and
their totals side by side.

``--throughput FILE`` reads a JSON object ``{backbone name: training pairs per second on one GPU}``, or the JSON
that ``benchmarks/throughput.py --gpu-table`` writes (its ``pairs_per_s``), and adds GPU-hours per job and in
total; backbones missing from it show ``-``.
Nothing is trained and no data is read, so a job with ``data.n=null`` (the whole split) shows ``?`` steps.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from geo_transfer.errors import ConfigError, DataError, run_command
from geo_transfer.run.budget import epochs_for, size_of, study_budget
from geo_transfer.run.naming import NON_IDENTIFYING, run_name
from geo_transfer.run.prepare import check_numbers

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
USAGE = ("usage: python -m geo_transfer.run.sweeps plan experiment=<grid> [overrides ...] [--throughput pairs_per_s.json] "
         "[--compare-protocols]")
PROTOCOLS = ("authors", "ours")


@dataclass(frozen=True)
class JobPlan:
    """One job of a sweep: its overrides and the length of its training."""

    name: str
    backbone: str
    pairs: int | None
    batch: int
    epochs: int | None
    steps: int | None
    max_factor: int = 1  # the stopping rule may run this many times the epochs (the authors': 2)

    def gpu_hours(self, pairs_per_s: Mapping[str, float] | None) -> float | None:
        """Training GPU-hours at ``pairs_per_s[backbone]`` pairs per second per GPU (``None`` if unknown)."""
        rate = (pairs_per_s or {}).get(self.backbone)
        if rate is None or self.steps is None:
            return None
        return self.steps * self.batch / float(rate) / 3600.0


def _world_size(cfg: DictConfig) -> int:
    devices = cfg.trainer.get("devices", 1)
    nodes = cfg.trainer.get("num_nodes", 1) or 1
    return (int(devices) if isinstance(devices, int) and devices > 0 else 1) * int(nodes)


def steps_per_epoch(n: int, batch_size: int, world: int = 1) -> int:
    """Optimizer steps of one epoch of ``n`` pairs at ``batch_size`` per process on ``world`` processes.

    As the training loader does (:meth:`geo_transfer.data.pairs.base.PairDataModule.train_dataloader`): each rank gets
    ``ceil(n / world)`` items and drops its last incomplete batch unless the set fits in one batch.
    """
    per_rank = math.ceil(n / world)
    return max(1, per_rank // batch_size) if n > batch_size else 1


def ratio_pairs(cfg: DictConfig, ratio: float) -> int | None:
    """Training pairs of a ``data.ratio`` job from the benchmark's sequence lengths (``None``: not KITTI, a frame
    range, or a sequence of unknown length): the authors' window of each training sequence, summed."""
    from geo_transfer.data.kitti.kitti_datamodule import SEQUENCE_FRAMES
    from geo_transfer.data.kitti.kitti_io import sequence_name
    from geo_transfer.data.pairs.fmatrix_pairs import AUTHORS_MIN_WINDOW
    from geo_transfer.data.pairs.view_pairs import frame_gaps

    data = cfg.data
    if not str(data.get("_target_", "")).endswith("KittiDataModule") or data.get("frame_range") is not None:
        return None
    total = 0
    for seq in data.train_sequences:
        frames = SEQUENCE_FRAMES.get(sequence_name(seq))
        if frames is None:
            return None
        gaps = (0,) if data.get("pairing", "stereo") == "stereo" else frame_gaps(data.get("frame_gap", 1))
        length = sum(frames - g for g in gaps)
        total += max(AUTHORS_MIN_WINDOW, int(length * ratio))
    return total


def job_plan(cfg: DictConfig, name: str) -> JobPlan:
    """Pairs, epochs and optimizer steps of one composed job config (``data.n`` checked as a run checks it)."""
    check_numbers(cfg)
    n = cfg.data.get("n")
    n = None if n in (None, -1) else int(n)
    ratio = cfg.data.get("ratio")
    if ratio is not None:
        n = ratio_pairs(cfg, float(ratio))
    batch, world = int(cfg.data.batch_size), _world_size(cfg)
    spec = study_budget(cfg) if cfg.get("budget") else {}
    mode = spec.get("mode", "steps")
    backbone = str(cfg.backbone.name)
    if mode == "epochs":
        if n is None:
            return JobPlan(name, backbone, None, batch * world, None, None)
        key, exact = size_of(cfg, spec, n)
        epochs = epochs_for(key, spec["epochs"], exact)
        factor = int(spec.get("max_factor", 2)) if spec.get("stopping") == "authors" else 1
        return JobPlan(name, backbone, n, batch * world, epochs, epochs * steps_per_epoch(n, batch, world), factor)
    if mode != "steps":
        raise ConfigError(f"budget.mode={mode!r} is unknown; choose steps or epochs")
    steps = int(cfg.trainer.max_steps)
    epochs = None if n is None else math.ceil(steps / steps_per_epoch(n, batch, world))
    return JobPlan(name, backbone, n, batch * world, epochs, steps)


def _is_sweep(value: str) -> bool:
    return "," in value and not value.strip().startswith(("[", "{"))


def grid_jobs(overrides: Sequence[str], sweeper_params: Mapping[str, str]) -> list[list[str]]:
    """The job overrides of a sweep: the cartesian product of its axes, in the order Hydra's basic sweeper uses.

    ``overrides`` given as ``key=a,b`` replace the experiment's axis ``key`` (or add one); the others apply to
    every job.
    """
    axes: dict[str, list[str]] = {k: str(v).split(",") for k, v in sweeper_params.items()}
    fixed = []
    for o in overrides:
        key, sep, value = o.partition("=")
        if not sep:
            raise ConfigError(f"override {o!r}: expected key=value")
        if _is_sweep(value):
            axes[key] = value.split(",")
        else:
            axes.pop(key, None)
            fixed.append(o)
    keys = list(axes)
    return [fixed + [f"{k}={v}" for k, v in zip(keys, combo, strict=True)] for combo in itertools.product(*axes.values())]


def compose_jobs(overrides: Sequence[str], config_dir: str | os.PathLike = CONF_DIR) -> list[tuple[str, DictConfig]]:
    """``(directory name, composed config)`` of every job that ``python train.py -m <overrides>`` would start (its
    ``hydra`` node left out), in the sweep's order; also what ``python -m geo_transfer.data prepare`` builds for."""
    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from geo_transfer.run.cli import composition_error, composition_errors

    os.environ.setdefault("GEO_TRANSFER_ROOT", str(Path(config_dir).resolve().parent))
    base = [o for o in overrides if not _is_sweep(o.partition("=")[2])]
    parser = OverridesParser.create()
    composed: dict[tuple[str, ...], DictConfig] = {}
    try:
        with initialize_config_dir(config_dir=str(Path(config_dir).resolve()), version_base="1.3"):
            first = compose(config_name="train", overrides=base, return_hydra_config=True)
            params = first.hydra.sweeper.params  # a grid's axes, e.g. ${backbones:<tag>}; null without an experiment
            params = OmegaConf.to_container(params, resolve=True) if params is not None else {}
            jobs = []
            for job in grid_jobs(overrides, params):
                # Composing is slow: compose once per choice of config groups (and +/~ edits), then set plain values.
                groups = tuple(o for o in job if o.startswith(("+", "~")) or "." not in o.partition("=")[0])
                if groups not in composed:
                    composed[groups] = compose(config_name="train", overrides=list(groups))
                cfg = composed[groups].copy()
                for ov in parser.parse_overrides([o for o in job if o not in groups]):
                    OmegaConf.update(cfg, ov.key_or_group, ov.value(), merge=True)
                jobs.append((run_name(job, NON_IDENTIFYING), cfg))  # the job's directory name in the sweep
    except composition_errors() as e:  # a misspelt config group, option or key
        raise composition_error(e) from None
    return jobs


def plan(overrides: Sequence[str], config_dir: str | os.PathLike = CONF_DIR) -> list[JobPlan]:
    """Compose every job of the sweep that ``python train.py -m <overrides>`` would start and plan each."""
    return [job_plan(cfg, name) for name, cfg in compose_jobs(overrides, config_dir)]


def format_plan(jobs: Sequence[JobPlan], pairs_per_s: Mapping[str, float] | None = None) -> str:
    """A plain-text table of the jobs and the grid's total optimizer steps (and GPU-hours with a throughput)."""
    show = lambda v, fmt="{}": "?" if v is None else fmt.format(v)  # noqa: E731
    width = max([len(j.name) for j in jobs] + [3])
    head = f"{'job':<{width}}  {'pairs':>6}  {'batch':>5}  {'epochs':>6}  {'steps':>8}"
    if pairs_per_s is not None:
        head += f"  {'GPU-h':>7}"
    lines = [head, "-" * len(head)]
    for j in jobs:
        row = f"{j.name:<{width}}  {show(j.pairs):>6}  {j.batch:>5}  {show(j.epochs):>6}  {show(j.steps):>8}"
        if pairs_per_s is not None:
            h = j.gpu_hours(pairs_per_s)
            row += f"  {'-' if h is None else f'{h:.2f}':>7}"
        lines.append(row)
    known = [j.steps for j in jobs if j.steps is not None]
    total = f"{len(jobs)} jobs, {sum(known)} optimizer steps in total ({sum(known):.2e})"
    if len(known) < len(jobs):
        total += f" ({len(jobs) - len(known)} jobs with data.n=null not counted)"
    if pairs_per_s is not None:
        hours = [j.gpu_hours(pairs_per_s) for j in jobs]
        total += f", {sum(h for h in hours if h is not None):.1f} GPU-hours of training"
        missing = sorted({j.backbone for j, h in zip(jobs, hours, strict=True) if h is None and j.steps is not None})
        if missing:
            total += f" (no throughput for {', '.join(missing)})"
    capped = max((j.max_factor for j in jobs), default=1)
    note = (f"the budget's epochs; the authors' stopping rule stops a job between 3/4 of them and {capped}x them"
            if capped > 1 else "epochs mode: at most; early stopping may end jobs sooner")
    lines += ["", f"{total} ({note})"]
    return "\n".join(lines)


def total_steps(jobs: Sequence[JobPlan]) -> int:
    """Optimizer steps of the jobs whose size is known."""
    return sum(j.steps for j in jobs if j.steps is not None)


def format_comparison(plans: Mapping[str, Sequence[JobPlan]], pairs_per_s: Mapping[str, float] | None = None) -> str:
    """Per job, the epochs and steps under each protocol side by side, and each protocol's total."""
    names = list(plans)
    first = plans[names[0]]
    width = max([len(j.name) for j in first] + [3])
    head = f"{'job':<{width}}  {'pairs':>6}" + "".join(f"  {p + ' epochs':>14}  {p + ' steps':>13}" for p in names)
    lines = [head, "-" * len(head)]
    show = lambda v: "?" if v is None else str(v)  # noqa: E731
    for i, j in enumerate(first):
        name = ",".join(part for part in j.name.split(",") if not part.startswith("protocol="))
        row = f"{name:<{width}}  {show(j.pairs):>6}"
        for p in names:
            other = plans[p][i]
            row += f"  {show(other.epochs):>14}  {show(other.steps):>13}"
        lines.append(row)
    lines.append("")
    for p in names:
        jobs = plans[p]
        line = f"protocol={p}: {len(jobs)} jobs, {total_steps(jobs)} optimizer steps ({total_steps(jobs):.2e})"
        if pairs_per_s is not None:
            hours = [h for h in (j.gpu_hours(pairs_per_s) for j in jobs) if h is not None]
            line += f", {sum(hours):.1f} GPU-hours of training"
        lines.append(line)
    a, b = (total_steps(plans[p]) for p in names[:2])
    if len(names) == 2 and b:
        lines.append(f"protocol={names[0]} / protocol={names[1]}: {a / b:.1f}x the optimizer steps")
    return "\n".join(lines)


def read_throughput(path: str | os.PathLike) -> dict[str, float]:
    """``{backbone: pairs per second}`` from a JSON file (flat, or the benchmark's table with its ``pairs_per_s``);
    raises ``DataError`` naming the file if it is missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"--throughput {path}: file not found")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DataError(f"--throughput {path}: not valid JSON ({e})") from None
    if isinstance(data, dict) and isinstance(data.get("pairs_per_s"), dict):  # benchmarks/throughput.py --gpu-table
        data = data["pairs_per_s"]
    if not isinstance(data, dict) or not all(isinstance(v, (int, float)) and v > 0 for v in data.values()):
        raise DataError(f"--throughput {path}: expected a JSON object {{backbone: positive pairs per second}}")
    return {str(k): float(v) for k, v in data.items()}


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] != "plan":
        print(USAGE, file=sys.stderr)
        return 2
    args = args[1:]
    throughput = None
    if "--throughput" in args:
        i = args.index("--throughput")
        if i + 1 >= len(args):
            print(USAGE, file=sys.stderr)
            return 2
        throughput = args[i + 1]
        del args[i : i + 2]
    compare = "--compare-protocols" in args
    args = [a for a in args if a != "--compare-protocols"]
    return run_command(lambda: _print_plan(args, throughput, compare))


def _print_plan(overrides: Sequence[str], throughput: str | None, compare: bool = False) -> int:
    rates = read_throughput(throughput) if throughput else None
    if not compare:
        print(format_plan(plan(overrides), rates))
        return 0
    rest = [o for o in overrides if not o.startswith("protocol=")]
    plans = {p: plan([*rest, f"protocol={p}"]) for p in PROTOCOLS}
    for p in PROTOCOLS:
        print(f"== protocol={p}")
        print(format_plan(plans[p], rates))
        print()
    print(format_comparison(plans, rates))
    return 0
