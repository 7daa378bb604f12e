"""Where the maps stage of ``model.cache_maps`` spends its time, before and after the maps were stored, and an
``experiment=f_sanity`` run's first and second run.

Prints, from one run on this machine, on ``--scenes`` training scenes of ``experiment=f_sanity`` (its val and
test pools scaled by the same factor; a fresh cache folder):

  (1) the breakdown of the stage, per pair and as shares: drawing the scenes and their correspondences,
      rendering the views into the image cache, making the items (crop and normalize: the "decoding" of the
      image cache), the backbone's forward pass, copying the maps into their array, writing the stored maps;
      once the way a run did it before (every step in the main process, float32 maps in memory) and once as
      now (scenes drawn and rendered by one worker process per CPU, items made by a loader worker, the
      backbone run by f_sanity's ``model.maps_engine``, float16 maps written to the cache), then a second
      run's read of the stored maps;
  (2) the same per-pair rates extrapolated to f_sanity's 4,096 + 32 + 256 pairs (a linear extrapolation:
      every step is per pair);
  (3) with ``--f-sanity``, the wall time and peak RSS of ``python train.py experiment=f_sanity`` run twice on
      an empty cache folder, seed 0 then seed 1 (the second reads the first's maps), each under
      ``/usr/bin/time -v``; with ``--before REV`` first the same seed-0 run of the tree at git revision ``REV``
      (checked out into a temporary worktree, on its own empty cache folder), so that before and now are timed
      in one run;
  (4) with ``--floor``, the least a first f_sanity run can take on this machine whatever its loop: its 1,000
      training steps at the time of one step on stored maps (the module's loss, backward and fused Adam, no
      Lightning), plus the backbone's forward over its 4,384 pairs and the drawing and rendering of its scenes at
      the rates of (1)'s "now" column (all three are compute on the same two cores: none of them overlaps another
      for free); with ``--before`` too, the largest speed-up over the tree before that this floor allows.

    python benchmarks/maps_stage.py [--scenes 256]
    python benchmarks/maps_stage.py --scenes 0 --f-sanity --cache /tmp/f_sanity_cache   # (3) alone, ~15 min
    python benchmarks/maps_stage.py --scenes 0 --f-sanity --before 508c4ff --cache /tmp/fsc   # and the tree before
    python benchmarks/maps_stage.py --floor          # (1), (2) and (4)

Every ratio is measured within this one run, so machine load affects both sides alike.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import open_dict  # noqa: E402

from geo_transfer.data.pairs.images import atomic_save_npy  # noqa: E402
from geo_transfer.data.planar import planar_scenes  # noqa: E402
from geo_transfer.run import maps_cache  # noqa: E402
from geo_transfer.run.training import build_module  # noqa: E402

F_SANITY_PAIRS = {"train": 4096, "val": 32, "test": 256}


def f_sanity_config(scenes: int, cache: Path):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="train", overrides=["experiment=f_sanity"])
    scale = scenes / F_SANITY_PAIRS["train"]
    with open_dict(cfg):
        cfg.paths.cache_dir = str(cache)
        cfg.paths.weights_dir = str(cache / "weights")
        cfg.data.scene.train_scenes = scenes
        cfg.data.scene.val_scenes = max(8, round(F_SANITY_PAIRS["val"] * scale))
        cfg.data.scene.test_scenes = max(8, round(F_SANITY_PAIRS["test"] * scale))
    return cfg


class Clock:
    """Seconds spent in named steps."""

    def __init__(self) -> None:
        self.s: dict[str, float] = {}

    def wrap(self, name: str, fn):
        def timed(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.s[name] = self.s.get(name, 0.0) + time.perf_counter() - t
        return timed


def breakdown(scenes: int, parallel: bool, dtype: str, workers: int, engine: str) -> tuple[dict[str, float], int]:
    """Seconds of each step of setup plus maps stage on a fresh cache, the backbone run by ``engine``
    (``model.maps_engine``); and the number of pairs."""
    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = f_sanity_config(scenes, Path(tmp))
        with open_dict(cfg):
            cfg.model.maps_dtype = "float32" if dtype == "float32-list" else dtype
            cfg.model.maps_engine = engine
        model = build_module(cfg)
        original = planar_scenes.parallel_workers
        planar_scenes.parallel_workers = original if parallel else (lambda n: 0)
        draw = planar_scenes.stage_scenes
        try:
            import geo_transfer.data.sample.planar_datamodule as pdm
            pdm.stage_scenes = clock.wrap("draw scenes", draw)
            t = time.perf_counter()
            dm = instantiate(cfg.data)
            dm.setup("fit")
            clock.s["render views"] = time.perf_counter() - t - clock.s["draw scenes"]
        finally:
            planar_scenes.parallel_workers, pdm.stage_scenes = original, draw
        pairs = len(dm.train_set) + len(dm.val_set) + len(dm.test_set)
        # The maps stage, each step timed on its own (the loader's items are made before the backbone runs).
        backbone = model.backbone.eval()
        encode = maps_cache.encode
        runner = backbone
        if engine == "onnxruntime":
            t = time.perf_counter()
            runner = maps_cache.OnnxRuntimeBackbone(backbone, int(cfg.backbone.img_size))
            clock.s["(engine export, once a run)"] = time.perf_counter() - t  # not per pair: never extrapolated
        with torch.no_grad():
            for ds in (dm.train_set, dm.val_set, dm.test_set):
                loader = torch.utils.data.DataLoader(ds, batch_size=maps_cache.ENCODE_BATCH, num_workers=workers,
                                                     collate_fn=maps_cache._image_batch)
                t = time.perf_counter()
                batches = list(loader)
                clock.s["items (crop, normalize)"] = clock.s.get("items (crop, normalize)", 0) + time.perf_counter() - t
                out = None
                for x, _ in batches:
                    t = time.perf_counter()
                    m = encode(runner, x, torch.device("cpu"))
                    clock.s["backbone"] = clock.s.get("backbone", 0) + time.perf_counter() - t
                    t = time.perf_counter()
                    if dtype == "float32-list":  # as before: a list of batches, then one torch.cat
                        out = [m] if out is None else [*out, m]
                    else:
                        if out is None:
                            out, k = np.empty((len(ds), *m.shape[1:]), dtype=maps_cache.MAPS_DTYPES[dtype]), 0
                        out[k : k + len(m)] = m.numpy()
                        k += len(m)
                    clock.s["copies"] = clock.s.get("copies", 0) + time.perf_counter() - t
                t = time.perf_counter()
                if dtype == "float32-list":
                    out = torch.cat(out).contiguous()
                    clock.s["copies"] += time.perf_counter() - t
                else:
                    atomic_save_npy(Path(tmp) / "maps.npy", out.view(np.uint8))
                    clock.s["write stored maps"] = clock.s.get("write stored maps", 0) + time.perf_counter() - t
                del batches, out
        t = time.perf_counter()
        _, done = maps_cache.stored_maps(cfg, model, dm)  # computes and stores them the way a run does
        clock.s["(stored_maps, computing)"] = time.perf_counter() - t
        t = time.perf_counter()
        _, again = maps_cache.stored_maps(cfg, model, dm)
        clock.s["(stored_maps, reading)"] = time.perf_counter() - t
        assert again["read"] == ["train", "val", "test"], again
    return clock.s, pairs


def print_breakdown(rows: dict[str, tuple[dict[str, float], int]]) -> None:
    steps = ["draw scenes", "render views", "items (crop, normalize)", "backbone", "copies", "write stored maps"]
    names = list(rows)
    print(f"{'step (ms per pair)':<28}" + "".join(f"{n:>24}" for n in names))
    for step in [*steps, "total", "(stored_maps, computing)", "(stored_maps, reading)"]:
        cells = []
        for n in names:
            s, pairs = rows[n]
            v = sum(s.get(k, 0.0) for k in steps) if step == "total" else s.get(step)
            total = sum(s.get(k, 0.0) for k in steps)
            cells.append("-" if v is None else f"{1e3 * v / pairs:9.1f} ({100 * v / total:4.0f}%)"
                         if step in steps or step == "total" else f"{1e3 * v / pairs:9.1f}")
        print(f"{step:<28}" + "".join(f"{c:>24}" for c in cells))
    n = sum(F_SANITY_PAIRS.values())
    print(f"extrapolated to f_sanity's {n} pairs (linear in pairs):")
    for name in names:
        s, pairs = rows[name]
        total = sum(s.get(k, 0.0) for k in steps)
        once = s.get("(engine export, once a run)")
        if once is not None:
            print(f"  {name:<22} + the engine's export, once a run: {once:.1f} s")
        print(f"  {name:<22} setup + maps {total / pairs * n:7.0f} s; a second run's read "
              f"{s['(stored_maps, reading)'] / pairs * n:6.1f} s (+ drawing the scenes again "
              f"{s['draw scenes'] / pairs * n:5.0f} s)")


def step_seconds(steps: int) -> float:
    """Seconds of one ``experiment=f_sanity`` training step on stored maps without Lightning: the module's own
    loss (``predict_and_loss``: the correlation, the two convolutions, the head, the F and pose terms), its
    backward pass and its optimizer (fused Adam), at the experiment's batch, on real maps of 64 planar scenes;
    the best of ``steps`` steps after two warm-up steps."""
    from torch.utils.data import DataLoader

    from geo_transfer.data.pairs.base import collate_pairs

    with tempfile.TemporaryDirectory() as tmp:
        cfg = f_sanity_config(2 * int(f_sanity_config(64, Path(tmp)).data.batch_size), Path(tmp))
        model = build_module(cfg)
        dm = instantiate(cfg.data)
        dm.setup("fit")
        maps, _ = maps_cache.stored_maps(cfg, model, dm)
        batches = list(DataLoader(maps["train"], batch_size=int(cfg.data.batch_size), collate_fn=collate_pairs))
        opt = model.configure_optimizers()
        model.train()
        times = []
        for k in range(steps + 2):
            t = time.perf_counter()
            _, losses = model.predict_and_loss(batches[k % len(batches)])
            opt.zero_grad()
            losses["loss"].backward()
            opt.step()
            times.append(time.perf_counter() - t)
        return min(times[2:])


def print_floor(rows: dict[str, tuple[dict[str, float], int]] | None, step_s: float, steps: int) -> float | None:
    """(4): the least a first ``experiment=f_sanity`` run can take on this machine, whatever its loop: its training
    steps at the measured step time, plus (with the breakdown) the backbone's forward over every pair and the
    scenes' drawing and rendering at the rates of the "now" column. Returns it in seconds (``None`` without rows)."""
    print(f"(4) one f_sanity training step on stored maps (no Lightning, best of the timed): {step_s:.3f} s; "
          f"its {steps} steps {step_s * steps:.0f} s", flush=True)
    if not rows:
        return None
    s, pairs = rows[list(rows)[-1]]
    n = sum(F_SANITY_PAIRS.values())
    parts = {"training steps": step_s * steps,
             "the backbone's forward": s["backbone"] / pairs * n + s.get("(engine export, once a run)", 0.0),
             "drawing and rendering the scenes": (s["draw scenes"] + s["render views"]) / pairs * n}
    floor = sum(parts.values())
    print("    floor of a first run: " + " + ".join(f"{k} {v:.0f} s" for k, v in parts.items()) + f" = {floor:.0f} s",
          flush=True)
    return floor


def timed_run(args: list[str], env: dict[str, str], log: Path, root: Path = ROOT) -> dict[str, float]:
    """Wall seconds, peak RSS (GB) and the maps line of ``python train.py args`` (the tree at ``root``) under
    ``/usr/bin/time -v``."""
    t = time.perf_counter()
    with open(log, "w") as f:
        rc = subprocess.call(["/usr/bin/time", "-v", sys.executable, str(root / "train.py"), *args], stdout=f,
                             stderr=subprocess.STDOUT, env=env, cwd=root)
    wall = time.perf_counter() - t
    text = log.read_text()
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    maps = re.search(r"model\.cache_maps: (.*)", text)
    return {"rc": rc, "wall_s": wall, "peak_rss_gb": int(rss.group(1)) / 2**20 if rss else float("nan"),
            "maps": maps.group(1) if maps else "?"}


def test_line(log: Path) -> str:
    """The test rotation, translation and SED of an f_sanity run's printed table (``?`` where missing)."""
    text = log.read_text()
    cells = [re.search(rf"^{name}\s+(\S+)", text, re.M) for name in ("rot_err_deg", "t_err_deg", "sed")]
    return "test rot. / transl. / SED " + " / ".join(c.group(1) if c else "?" for c in cells)


def f_sanity_before(rev: str, cache: Path) -> float:
    """f_sanity seed 0 of the tree at ``rev`` on its own empty cache folder, ``cache / "before"``."""
    tree = cache / "before-tree"
    subprocess.check_call(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        env = {**os.environ, "GEO_TRANSFER_CACHE": str(cache / "before"), "GEO_TRANSFER_LOGS": str(cache / "logs"),
               "GEO_TRANSFER_WEIGHTS": str(ROOT / "weights"), "PYTHONPATH": str(tree)}
        r = timed_run(["experiment=f_sanity", "seed=0", f"hydra.run.dir={cache}/before-run0"], env,
                      cache / "before-run0.log", root=tree)
        print(f"f_sanity seed=0 at {rev}: rc {r['rc']}, {r['wall_s']:.0f} s, peak RSS {r['peak_rss_gb']:.2f} GB; "
              f"{r['maps']}; {test_line(cache / 'before-run0.log')}", flush=True)
        return r["wall_s"]
    finally:
        subprocess.call(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)])


def f_sanity_twice(cache: Path) -> None:
    cache.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "GEO_TRANSFER_CACHE": str(cache), "GEO_TRANSFER_LOGS": str(cache / "logs"),
           "GEO_TRANSFER_WEIGHTS": str(ROOT / "weights"), "PYTHONPATH": str(ROOT)}
    for seed in (0, 1):
        r = timed_run(["experiment=f_sanity", f"seed={seed}", f"hydra.run.dir={cache}/run{seed}"], env,
                      cache / f"run{seed}.log")
        print(f"f_sanity seed={seed}: rc {r['rc']}, {r['wall_s']:.0f} s, peak RSS {r['peak_rss_gb']:.2f} GB; "
              f"{r['maps']}; {test_line(cache / f'run{seed}.log')}", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", type=int, default=256, help="training scenes of the breakdown (0: none)")
    ap.add_argument("--f-sanity", action="store_true", help="(3): two real f_sanity runs")
    ap.add_argument("--cache", type=Path, help="(3): an empty cache folder for the two runs")
    ap.add_argument("--before", metavar="REV", help="(3): first a seed-0 run of the tree at this git revision")
    ap.add_argument("--floor", action="store_true", help="(4): the least a first f_sanity run can take here")
    args = ap.parse_args(argv)
    print(f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the start", flush=True)
    rows = None
    if args.scenes:
        engine = str(f_sanity_config(8, Path(tempfile.gettempdir())).model.maps_engine)  # what f_sanity runs
        rows = {"before (main process, f32, torch)": breakdown(args.scenes, False, "float32-list", 0, "torch"),
                f"now (workers, f16 stored, {engine})": breakdown(args.scenes, True, "float16", 1, engine)}
        print_breakdown(rows)
    floor = print_floor(rows, step_seconds(10), int(f_sanity_config(8, Path(tempfile.gettempdir())).trainer.max_steps)) \
        if args.floor else None
    if args.f_sanity:
        cache = args.cache or Path(tempfile.mkdtemp(prefix="f_sanity_"))
        cache.mkdir(parents=True, exist_ok=True)
        before = f_sanity_before(args.before, cache) if args.before else None
        f_sanity_twice(cache)
        if before is not None and floor is not None:
            print(f"    the tree before took {before:.0f} s: no loop makes a first run more than "
                  f"{before / floor:.2f}x faster on this machine", flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} at the end", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
