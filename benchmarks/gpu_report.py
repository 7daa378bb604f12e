"""The GPU check's files as Markdown, with the cost plan of the paper's grids, and the GPU table of docs/performance.md.

    python benchmarks/gpu_report.py DIR [--update docs/performance.md] [--grids rigid_grid ...] [--variant "k=v ..."]

``DIR`` holds the files ``scripts/gpu_check.sh`` writes: ``throughput.json`` (``benchmarks/throughput.py
--gpu-table``), ``compile.json`` (the same with ``--compile both``), ``loaders.json`` (``--loader-paths``) and
``gpu_check.json``, each used when present. It prints the Markdown: the parts' times, the GPU table, compile,
loaders, the smoke runs, and the training GPU-hours of each grid (:func:`geo_transfer.run.plan.plan` with the table's
``pairs_per_s``, the device named). ``--update FILE`` replaces the block between ``<!-- gpu-table -->`` and
``<!-- /gpu-table -->`` of ``FILE`` with the GPU table and the cost plan. ``--variant`` plans every grid once
per set of overrides (e.g. ``--variant protocol=authors --variant protocol=ours``).

On the GPU machine, ``scripts/gpu_check.sh`` runs it with ``--work WORK --write``: it then also reads the part
times (``WORK/parts.tsv``), the environment (``WORK/env.json``) and the smoke runs' ``metrics.json`` (under
``WORK/runs``), writes ``gpu_check.json`` (all of it) and ``gpu_check.md`` into ``DIR``, and exits 1 when a part
that reports success left no valid output.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("HF_HUB_OFFLINE", "1")

from geo_transfer.errors import DataError, run_command  # noqa: E402

#: The paper's grids (conf/experiment/), planned by default.
PAPER_GRIDS = ("rigid_grid", "kitti_grid", "flyingthings_grid", "freeze_grid", "ablation")
BEGIN, END = "<!-- gpu-table -->", "<!-- /gpu-table -->"
FILES = {"table": "throughput.json", "compile": "compile.json", "loaders": "loaders.json"}


def read_json(path: Path) -> dict | None:
    """The JSON object in ``path``, ``None`` if there is no such file; ``DataError`` naming it if malformed."""
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object")
    return data


def read_parts(path: Path) -> list[dict]:
    """``parts.tsv`` of gpu_check.sh: one line ``name status elapsed_s cpu_s budget_s exit`` per part."""
    parts = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        cols = line.split("\t")
        if len(cols) != 6:
            raise DataError(f"{path}:{i}: expected 6 tab-separated columns, got {len(cols)}")
        name, status, elapsed, cpu, budget, rc = cols
        parts.append(dict(name=name, status=status, elapsed_s=float(elapsed), cpu_s=float(cpu), budget_s=int(budget),
                          exit=int(rc)))
    return parts


def smoke_runs(runs: Path) -> list[dict]:
    """What each smoke run's ``metrics.json`` says: task, backbone, validation and test metrics, wall time."""
    out = []
    for path in sorted(runs.rglob("metrics.json")):
        m = json.loads(path.read_text())
        out.append(dict(task=m.get("task"), backbone=m.get("backbone"), data=m.get("data"), test=m.get("test"),
                        val_best=m.get("val_best"), baselines=sorted(m.get("baselines") or {}),
                        wall_time_s=m.get("wall_time_s")))
    return out


def finite(d: dict | None) -> bool:
    return bool(d) and all(isinstance(v, (int, float)) and math.isfinite(v) for v in d.values())


# --- checks of each part's output ----------------------------------------------------------------


def check_table(t: dict | None, what: str) -> list[str]:
    if t is None:
        return [f"{what}: no file"]
    problems = [] if t.get("complete") else [f"{what}: incomplete (the part stopped before its last row)"]
    rows = t.get("rows") or []
    if not rows:
        problems.append(f"{what}: no rows")
    for r in rows:
        vals = [r.get(k) for k in ("step_pairs_per_s", "loader_pairs_per_s", "train_flops_per_pair", "first_step_s")]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in vals):
            problems.append(f"{what}: row {r.get('backbone')} batch {r.get('batch')} has a missing or non-positive "
                            "rate, FLOP count or time")
    return problems


def check_loaders(loaders: dict | None) -> list[str]:
    if loaders is None:
        return ["loaders: no file"]
    cases = {c.get("case", "") for c in loaders.get("cases", [])}
    problems = [f"loaders: no {task} case" for task in ("rigid", "fmatrix") if not any(c.startswith(task) for c in cases)]
    for c in loaders.get("cases", []):
        keys = ("worker_pairs_per_s", "device_pairs_per_s", "render_pairs_per_s", "one_batch_epoch_worker_s",
                "one_batch_epoch_device_s")
        if not finite({k: c.get(k) for k in keys}) or min(c[k] for k in keys) <= 0:
            problems.append(f"loaders: {c.get('case')}: a missing or non-positive rate")
    return problems


def check_smoke(runs: list[dict]) -> list[str]:
    problems = [f"smoke: no metrics.json of task {t}" for t in ("rigid", "fmatrix") if t not in {r["task"] for r in runs}]
    for r in runs:
        if not finite(r["test"]):
            problems.append(f"smoke: {r['task']}: test metrics missing or not finite: {r['test']}")
        if not finite(r["val_best"]):
            problems.append(f"smoke: {r['task']}: no validation at the last step (val_best {r['val_best']})")
    return problems


def collect(out_dir: Path, work: Path | None = None) -> tuple[dict, list[str]]:
    """Everything the GPU check wrote, as one dict, and the problems of the parts that report success."""
    summary = read_json(out_dir / "gpu_check.json") or {}
    for key, name in FILES.items():  # each part's own file, where present, over gpu_check.json's copy
        summary[key] = read_json(out_dir / name) or summary.get(key)
    if work is not None:
        summary["parts"] = read_parts(work / "parts.tsv") if (work / "parts.tsv").is_file() else []
        summary["env"] = read_json(work / "env.json")
        summary["smoke"] = smoke_runs(work / "runs") if (work / "runs").is_dir() else []
    summary["device"] = next((summary[k]["device"] for k in ("table", "compile") if summary.get(k)), None)
    problems = []
    for part in summary.get("parts", []):
        if part["status"] != "ok":
            continue
        if part["name"] in ("table", "compile"):
            problems += check_table(summary[part["name"]], part["name"])
        elif part["name"] == "loaders":
            problems += check_loaders(summary["loaders"])
        elif part["name"] == "smoke":
            problems += check_smoke(summary.get("smoke", []))
        elif part["name"] == "env" and summary.get("env") is None:
            problems.append("env: no env.json")
    return summary, problems


# --- Markdown ------------------------------------------------------------------------------------


def md_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def gpu_table_md(t: dict) -> str:
    """The per-backbone table of ``benchmarks/throughput.py --gpu-table``, one row per backbone, batch and mode."""
    head = f"{t['device']}, torch {t['torch']}: measured {t['matmul_dtype']} matmul {t['matmul_flops_per_s'] / 1e12:.1f} " \
           f"TFLOP/s; {'bf16 autocast, fused Adam' if t.get('bf16_autocast') else 'fp32'}, CNNs channels-last; " \
           f"loader: {t['rows'][0]['loader_workers']} workers, rigid pairs, augment_on=device; {t['steps']} steps timed" \
        if t.get("rows") else f"{t['device']}: no rows"
    rows = [[r["backbone"], str(r["batch"]), "compiled" if r.get("compiled") else "eager", f"{r['step_pairs_per_s']:,.1f}",
             f"{r['first_step_s']:.2f}", f"{r['loader_pairs_per_s']:,.0f}",
             f"{r['backbone_fwd_flops_per_pair'] / 1e9:.1f}", f"{r['train_flops_per_pair'] / 1e9:.1f}",
             f"{r['flop_bound_pairs_per_s']:,.0f}", f"{100 * r['achieved_over_bound']:.1f} %"] for r in t["rows"]]
    cols = ["backbone", "batch", "mode", "step pairs/s", "first step s", "loader pairs/s", "backbone GFLOP/pair",
            "step GFLOP/pair", "FLOP-bound pairs/s", "achieved"]
    note = "" if t.get("complete", True) else "\n\n(incomplete: the run stopped before its last row)"
    return f"{head}.\n\n{md_table(cols, rows)}{note}"


def compile_md(t: dict) -> str:
    rows = {(r["backbone"], r["batch"], bool(r.get("compiled"))): r for r in t.get("rows", [])}
    out = []
    for (bb, bs, compiled), r in rows.items():
        if not compiled:
            continue
        eager = rows.get((bb, bs, False))
        speedup = f"{r['step_pairs_per_s'] / eager['step_pairs_per_s']:.2f}x" if eager else "-"
        out.append([bb, str(bs), f"{eager['step_pairs_per_s']:,.1f}" if eager else "-", f"{r['step_pairs_per_s']:,.1f}",
                    speedup, f"{eager['first_step_s']:.1f}" if eager else "-", f"{r['first_step_s']:.1f}"])
    return md_table(["backbone", "batch", "eager pairs/s", "compiled pairs/s", "compiled / eager",
                     "eager first step s", "compiled first step s (compilation)"], out) + \
        f"\n\n`torch.compile` backend: {t.get('compile_backend')}, {t['device']}."


def loaders_md(d: dict) -> str:
    rows = [[c["case"], str(c["batch"]), str(c["workers"]), f"{c['worker_pairs_per_s']:,.0f}", f"{c['device_pairs_per_s']:,.0f}",
             f"{c['ratio']:.1f}x", f"{c['render_pairs_per_s']:,.0f} ({c['render_device']})",
             f"{1e3 * c['one_batch_epoch_worker_s']:.1f} / {1e3 * c['one_batch_epoch_device_s']:.1f}"]
            for c in d.get("cases", [])]
    return md_table(["case", "batch", "workers", "per-item pairs/s", "batched pairs/s", "batched / per-item",
                     "batched render pairs/s", "one-batch epoch ms (per-item / batched)"], rows) + \
        f"\n\n{d.get('cpu_cores')} cores; torch {d.get('torch')}."


def smoke_md(runs: list[dict]) -> str:
    rows = [[str(r["task"]), str(r["backbone"]), ", ".join(f"{k} {v:.3g}" for k, v in (r["test"] or {}).items()),
             f"{r['wall_time_s']:.1f}" if isinstance(r.get("wall_time_s"), (int, float)) else "-"] for r in runs]
    return md_table(["task", "backbone", "test metrics", "wall time s"], rows)


def parts_md(parts: list[dict]) -> str:
    # The CPU time of a stopped part is lost with its processes.
    rows = [[p["name"], p["status"], f"{p['elapsed_s']:.1f}", f"{p['cpu_s']:.1f}" if p["status"] == "ok" else "-",
             str(p["budget_s"])] for p in parts]
    total = sum(p["elapsed_s"] for p in parts)
    return md_table(["part", "status", "elapsed s", "CPU s", "budget s"], rows) + \
        f"\n\nParts together: {total:.1f} s (the report part's own time is in gpu_check.log)."


def cost_plan(pairs_per_s: dict[str, float], grids: Sequence[str], variants: Sequence[str]) -> list[dict]:
    """Jobs, optimizer steps and training GPU-hours of each grid (and each set of override ``variants``)."""
    from geo_transfer.run.plan import plan

    out = []
    for grid in grids:
        for variant in variants:
            jobs = plan([f"experiment={grid}", *variant.split()])
            hours = [j.gpu_hours(pairs_per_s) for j in jobs]
            missing = sorted({j.backbone for j, h in zip(jobs, hours, strict=True) if h is None and j.steps is not None})
            out.append(dict(grid=grid, overrides=variant, jobs=len(jobs),
                            steps=sum(j.steps for j in jobs if j.steps is not None),
                            gpu_hours=sum(h for h in hours if h is not None), no_throughput=missing))
    return out


def plan_md(plans: list[dict], device: str) -> str:
    rows = [[f"`{p['grid']}`", p["overrides"] or "-", str(p["jobs"]), f"{p['steps']:,}", f"{p['gpu_hours']:.1f}",
             ", ".join(p["no_throughput"]) or "-"] for p in plans]
    return md_table(["grid", "overrides", "jobs", "optimizer steps", f"GPU-hours ({device})", "no throughput for"],
                    rows) + "\n\nTraining only (no validation, test or start-up), each job at its backbone's pace at " \
                            "the table's largest batch; `python -m geo_transfer.run.sweeps plan experiment=<grid> " \
                            "--throughput throughput.json` lists every job."


def report_md(s: dict, plans: list[dict] | None) -> str:
    out = [f"# GPU check: {s.get('device') or 'no device measured'}"]
    if s.get("parts"):
        out += ["## Parts", parts_md(s["parts"])]
    if s.get("env"):
        v = s["env"]["versions"]
        out += ["## Environment", f"Python {s['env']['python']}; " + ", ".join(
            f"{k} {v[k]}" for k in ("torch", "lightning", "timm", "open-clip-torch", "hydra-core", "numpy") if v.get(k))]
        if s["env"].get("problems"):
            out += ["Unmet requirements: " + "; ".join(s["env"]["problems"])]
    if s.get("table"):
        out += ["## GPU table", gpu_table_md(s["table"])]
    if s.get("compile"):
        out += ["## torch.compile", compile_md(s["compile"])]
    if s.get("loaders"):
        out += ["## Loaders", loaders_md(s["loaders"])]
    if s.get("smoke"):
        out += ["## Smoke runs (train.py, data=sample)", smoke_md(s["smoke"])]
    if plans:
        out += ["## Cost plan", plan_md(plans, s["device"])]
    return "\n\n".join(out) + "\n"


def update_block(path: Path, text: str) -> None:
    """Replace what lies between the ``<!-- gpu-table -->`` markers of ``path`` with ``text``."""
    doc = path.read_text()
    pattern = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if len(pattern.findall(doc)) != 1:
        raise DataError(f"{path}: expected one block between {BEGIN} and {END}")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(pattern.sub(lambda _: f"{BEGIN}\n{text.strip()}\n{END}", doc))
    tmp.replace(path)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dir", type=Path, help="the folder of the GPU check's files")
    ap.add_argument("--work", type=Path, default=None, help="gpu_check.sh's work folder (parts, env, smoke runs)")
    ap.add_argument("--write", action="store_true", help="write gpu_check.json and gpu_check.md into DIR")
    ap.add_argument("--update", type=Path, default=None, help="replace the marked GPU-table block of this file")
    ap.add_argument("--grids", nargs="*", default=list(PAPER_GRIDS), help="experiments to plan (none: no plan)")
    ap.add_argument("--variant", action="append", default=None,
                    help="overrides to plan every grid with, one set per --variant (default: none)")
    args = ap.parse_args(argv)
    return run_command(lambda: _report(args))


def _report(args) -> int:
    if not args.dir.is_dir():
        raise DataError(f"{args.dir}: no such folder")
    summary, problems = collect(args.dir, args.work)
    table = summary.get("table")
    plans = None
    if table and table.get("pairs_per_s") and args.grids:
        plans = cost_plan(table["pairs_per_s"], args.grids, args.variant or [""])
        summary["plan"] = plans
    text = report_md(summary, plans)
    print(text)
    if args.write:
        summary["problems"] = problems
        (args.dir / "gpu_check.json").write_text(json.dumps(summary, indent=1) + "\n")
        (args.dir / "gpu_check.md").write_text(text)
    if args.update is not None:
        if not table:
            raise DataError(f"{args.dir / FILES['table']}: no GPU table to put in {args.update}")
        block = ["**GPU table** (`scripts/gpu_check.sh`, docs/performance.md): " + gpu_table_md(table)]
        if summary.get("compile"):
            block += ["`model.compile=true`:\n\n" + compile_md(summary["compile"])]
        if plans:
            block += ["Training GPU-hours of the paper's grids:\n\n" + plan_md(plans, summary["device"])]
        update_block(args.update, "\n\n".join(block))
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
