"""Throughput benchmark: where does the time of a training step go?

Prints, from one run on this machine:
  (0) per-worker loader pairs/s of both tasks, batched augmentation on the device (``data.augment_on=device``:
      the worker only reads the uint8 sources and draws the item's parameters) beside the per-item path
      (``augment_on=worker``: crop, warp and jitter in the worker), the device's batched render rate, and how
      long a step whose epoch is one batch (``data.n`` = batch size) waits for it on each path: rigid on
      ``data=sample``, F on the planar scenes (which have no jitter) and, if the slice is there, on KITTI
      sequence 01 with the authors' jitter (an F item's geometry stays in the worker on both paths);
  (a) data-loader pairs/s against training-step pairs/s, per backbone (random init);
  (b) Lightning's training step against a bare PyTorch loop over the same model and batches;
  (c) for the F task: correspondence-cache build time, loader pairs/s with the cache against
      SIFT per item, and the share of a training step spent in the loss.

    python benchmarks/throughput.py [--backbones tiny_resnet dino_vitb16] [--batch-size 8] [--steps 5]

``--loader-paths`` runs (0) alone with ``--workers`` workers and writes it as JSON (``--json``):

    python benchmarks/throughput.py --loader-paths --device cuda --workers 16 --json loaders.json

With ``--gpu-table`` it measures instead, on ``--device cuda|cpu``, for each of the seven paper backbones (random
init) at ``--table-batch-sizes`` (8 and 32): training-step pairs/s (bf16 autocast and fused Adam on CUDA, fp32
on CPU; CNNs channels-last everywhere) and the first step's time, loader pairs/s with ``--workers`` workers on
the device path, the backbone's forward FLOPs per pair and the training step's (3x the model's forward), counted
by ``torch.utils.flop_counter``, the chip's matmul rate measured in the same run (bf16 on CUDA, fp32 on CPU), and
the ratio of the achieved step rate to the FLOP-bound rate. ``--compile both`` measures each row eagerly and
then with the backbone compiled (``model.compile=true``), the first step then including the compilation. It
writes the table as JSON (``--json``) after every row, which ``python -m geo_transfer.run.sweeps plan ...
--throughput`` reads:

    python benchmarks/throughput.py --gpu-table --device cuda --json throughput.json
    python benchmarks/throughput.py --gpu-table --device cuda --backbones dino_vitb16 --table-batch-sizes 32 \
        --compile both --json compile.json
    python benchmarks/throughput.py --gpu-table --device cpu --steps 1 --table-batch-sizes 2  # end-to-end check

``scripts/gpu_check.sh`` runs all of these on a GPU machine in one call (docs/performance.md).
Every ratio is measured within this one run, so machine load affects both sides alike.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import sys
import time
from functools import partial
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import lightning as L  # noqa: E402
import torch  # noqa: E402

from geo_transfer.data.pairs.base import EpochItems, PairDataModule, TrainSampler  # noqa: E402
from geo_transfer.data.pairs.device_augment import apply_device_augment  # noqa: E402
from geo_transfer.data.sample.sample_datamodule import SampleData  # noqa: E402
from geo_transfer.models.backbones import PAPER_BACKBONES  # noqa: E402
from geo_transfer.models.module import GeoTransferModule  # noqa: E402

PHOTOS = dict(
    train_photos=["astronaut", "camera", "rocket", "moon", "brick", "grass"],
    val_photos=["clock"],
    test_photos=["coffee"],
)


def sample_datamodule(task: str, batch_size: int, num_workers: int, **kw) -> PairDataModule:
    """Set up ``data=sample`` for ``task`` with the benchmark's photos and jitter (the planar F scenes have none)."""
    dm = getattr(SampleData, task)(batch_size=batch_size, num_workers=num_workers, n_splits=1, tile_stride=32,
                                   jitter=dict(brightness=0.2, contrast=0.2, blur_prob=0.5), **PHOTOS, **kw)
    dm.setup()
    return dm


def batches(dm, n: int) -> list[dict]:
    """``n`` training batches, cycling over epochs if the training set is small."""
    out: list[dict] = []
    while len(out) < n:
        out += [b for _, b in zip(range(n - len(out)), dm.train_dataloader(), strict=False)]
    return out


def loader_pairs_per_s(dm, n_batches: int) -> float:
    """Pairs/s of ``n_batches`` training batches through the data module's loader (its workers, pinning and
    collation), timed once every worker has delivered a batch (worker start-up is not throughput).

    The items are the training items of consecutive epochs, in :class:`TrainSampler`'s order, drawn through
    one iterator: a restart at each end of a short epoch would leave all but a few workers idle and measure
    the restarts instead. This is the rate of a job whose epochs hold many batches; a few-shot job whose
    epoch is one batch waits instead for :func:`one_batch_epoch_s` at every step.
    """
    n, workers = len(dm.train_set), max(1, dm.num_workers)
    warm = workers
    order: list[int] = []
    sampler = TrainSampler(n, seed=0)
    for epoch in itertools.count():
        if len(order) >= (warm + n_batches) * dm.batch_size:
            break
        order += (epoch * n + sampler.epoch_indices(epoch)).tolist()
    loader = dm._loader(EpochItems(dm.train_set, 0), True, sampler=order[: (warm + n_batches) * dm.batch_size])
    it = iter(loader)
    for _ in range(warm):
        next(it)
    t, k = time.perf_counter(), 0
    for b in it:
        k += len(b["meta"])
    return k / (time.perf_counter() - t)


def one_batch_epoch_s(dm, epochs: int = 5) -> float:
    """Median seconds from the start of an epoch to the end of its only batch, on a data module whose training
    set is one batch (``data.n`` = batch size; persistent workers, as in training).

    Every step of such a job waits this long: the next epoch's loader starts only when the previous one has
    ended, and its one batch is built by one worker. The first epoch (worker start-up) is not counted.
    """
    loader = dm.train_dataloader()
    times = []
    for epoch in range(epochs + 1):
        loader.sampler.set_epoch(epoch)
        t = time.perf_counter()
        for _ in loader:
            pass
        times.append(time.perf_counter() - t)
    return statistics.median(times[1:])


def make_module(backbone: str, task: str, conv_channels: list[int] | None = None,
                head_hidden: list[int] | None = None) -> GeoTransferModule:
    """The training module with random init; the paper's encoder convolutions and head unless given."""
    encoder = {} if conv_channels is None else dict(conv_channels=conv_channels)
    task_cfg = dict(name=task, **({} if head_hidden is None else dict(head=dict(hidden=head_hidden))))
    return GeoTransferModule(backbone=dict(name=backbone, pretrained=False), encoder=encoder, task=task_cfg,
                             optim=dict(lr=1e-4), panel_pairs=0)


def bare_step_times(model: GeoTransferModule, batches: list[dict]) -> list[float]:
    opt = model.configure_optimizers()
    model.train()
    times = []
    for b in batches:
        t = time.perf_counter()
        loss = model.task.loss(model(b["img1"], b["img2"]), b)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    return times


class StepTimer(L.Callback):
    def __init__(self) -> None:
        self.times: list[float] = []

    def on_train_batch_start(self, *args) -> None:
        self._t = time.perf_counter()

    def on_train_batch_end(self, *args) -> None:
        self.times.append(time.perf_counter() - self._t)


def lightning_step_times(model: GeoTransferModule, batches: list[dict]) -> list[float]:
    timer = StepTimer()
    trainer = L.Trainer(max_steps=len(batches), accelerator="cpu", logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, callbacks=[timer],
                        limit_val_batches=0, num_sanity_val_steps=0)
    loader = torch.utils.data.DataLoader(batches, batch_size=None, collate_fn=lambda b: b)
    trainer.fit(model, train_dataloaders=loader)
    return timer.times


def med(xs: list[float]) -> float:
    return statistics.median(xs[1:] if len(xs) > 2 else xs)  # the first step warms up


def bench_backbone(name: str, batch_size: int, steps: int, workers: int) -> None:
    dm = sample_datamodule("rigid", batch_size, workers)
    lp = loader_pairs_per_s(dm, max(steps, 4))
    data = batches(dm, steps)
    # Warm both paths (allocator, oneDNN kernels) before timing, and time each on fresh, equal models.
    bare_step_times(make_module(name, "rigid"), data[:1])
    torch.manual_seed(0)
    bare = med(bare_step_times(make_module(name, "rigid"), data))
    torch.manual_seed(0)
    light = med(lightning_step_times(make_module(name, "rigid"), data))
    print(f"{name:<14} batch {batch_size:>3}  loader {lp:8.1f} pairs/s   train step {batch_size / bare:7.2f} pairs/s "
          f"(loader/step {lp * bare / batch_size:6.1f}x)   step: bare {bare * 1e3:7.0f} ms, Lightning "
          f"{light * 1e3:7.0f} ms (ratio {light / bare:.3f})")


def bench_fmatrix(batch_size: int, steps: int) -> None:
    """Loss share of a step on the planar-scene F data, and KITTI correspondence cache speed if present."""
    dm = sample_datamodule("fmatrix", batch_size, 0, scene=dict(train_scenes=8 * batch_size))
    model = make_module("tiny_resnet", "fmatrix")
    opt = model.configure_optimizers()
    loss_t, total = [], []
    for b in batches(dm, steps):
        t0 = time.perf_counter()
        pred = model(b["img1"], b["img2"])
        t1 = time.perf_counter()
        loss = model.task.loss(pred, b)["loss"]
        t2 = time.perf_counter()
        opt.zero_grad()
        loss.backward()
        opt.step()
        t3 = time.perf_counter()
        loss_t.append(t2 - t1)
        total.append(t3 - t0)
    print(f"fmatrix step (tiny_resnet, batch {batch_size}): {med(total) * 1e3:.0f} ms, loss forward "
          f"{med(loss_t) * 1e3:.2f} ms = {100 * med(loss_t) / med(total):.2f}% of the step")


def kitti_datamodule(kitti_root: Path, batch_size: int, num_workers: int, *, cache_dir: str, **kw):
    """Set up frames 0-20 of KITTI sequence 01 (the shared slice) as train, val and test, in one few-shot part."""
    from geo_transfer.data.kitti.kitti_datamodule import KittiDataModule

    dm = KittiDataModule(root=str(kitti_root), train_sequences=["01"], val_sequences=["01"], test_sequences=["01"],
                         frame_range=[0, 21], n_splits=1, batch_size=batch_size, num_workers=num_workers,
                         cache_dir=cache_dir, **kw)
    dm.setup()
    return dm


def bench_correspondences(kitti_root: Path, n_items: int) -> None:
    """Cache build time per 1,000 frames and cached vs per-item SIFT loader speed on a KITTI slice."""
    import tempfile

    def dm(cache_dir: str, cache: bool, pairing: str):
        return kitti_datamodule(kitti_root, 8, 0, cache_dir=cache_dir, pairing=pairing,
                                correspondences=dict(cache=cache))

    torch.set_num_threads(1)  # as inside DataLoader workers
    for pairing in ("stereo", "sequential"):
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            cached = dm(tmp, True, pairing)
            build = time.perf_counter() - t
            frames = 21
            ds = cached.train_set
            n = min(n_items, len(ds))
            t = time.perf_counter()
            for i in range(n):
                ds[i]
            per_cached = (time.perf_counter() - t) / n
            live = dm(tmp, False, pairing)
            t = time.perf_counter()
            for i in range(n):
                live.train_set[i]
            per_live = (time.perf_counter() - t) / n
        print(f"KITTI 01 {pairing:<10} cache build (setup of 21 frames) {build:6.1f} s = "
              f"{1000 * build / frames:6.0f} s per 1,000 frames; loader {1 / per_cached:7.1f} pairs/s cached vs "
              f"{1 / per_live:5.2f} pairs/s SIFT per item ({per_live / per_cached:5.0f}x)")
    torch.set_num_threads(os.cpu_count() or 1)


AUTHORS_JITTER = dict(brightness=0.3, contrast=0.3, blur_prob=1.0, blur_sigma=[0.1, 0.35], blur_kernel=3)


def bench_loader_paths(batch_size: int, n_batches: int, device: torch.device,
                       kitti_root: Path | None = None, workers: int = 1) -> list[dict]:
    """(0): the loader's pairs/s with ``workers`` workers on each augmentation path, side by side, per task and
    data, the batched render's rate on ``device``, and the wait of a step whose epoch is one batch; returns one
    record per case (``ratio`` = batched / per-item)."""
    import tempfile

    records = []
    n_batches = max(n_batches, 4 * workers)  # enough to keep every worker busy while timed
    with tempfile.TemporaryDirectory() as tmp:  # images decoded (scenes rendered) once, for both paths
        cases = {
            "rigid, data=sample": partial(sample_datamodule, "rigid", cache_dir=tmp),
            "fmatrix, planar scenes": partial(sample_datamodule, "fmatrix", cache_dir=tmp,
                                              scene=dict(train_scenes=8 * batch_size)),
        }
        if kitti_root is not None:
            cases["fmatrix, KITTI 01, jitter"] = partial(kitti_datamodule, kitti_root, cache_dir=tmp,
                                                         jitter=AUTHORS_JITTER)
        for case, make in cases.items():
            rates, epoch_s = {}, {}
            for path, n in (("worker", n_batches), ("device", 4 * n_batches)):  # the fast path: more batches
                dm = make(batch_size, workers, augment_on=path)
                rates[path] = loader_pairs_per_s(dm, n)
                one = min(batch_size, len(dm.train_set))  # a one-batch epoch (the KITTI slice has 21 pairs)
                epoch_s[path] = one_batch_epoch_s(make(batch_size, workers, augment_on=path, n=one))
            raw = [move(b, device) for b in batches(make(batch_size, 0, augment_on="device"), max(2, n_batches // 2))]
            render = render_pairs_per_s(raw, device)
            rec = dict(case=case, batch=batch_size, workers=workers, worker_pairs_per_s=rates["worker"],
                       device_pairs_per_s=rates["device"], ratio=rates["device"] / rates["worker"],
                       render_device=device.type, render_pairs_per_s=render,
                       one_batch_epoch_worker_s=epoch_s["worker"], one_batch_epoch_device_s=epoch_s["device"])
            records.append(rec)
            print(f"{case:<26} loader, {workers} worker{'s' * (workers > 1)}, batch {batch_size}: per-item "
                  f"(augment_on=worker) {rates['worker']:8.1f} pairs/s, batched (augment_on=device) "
                  f"{rates['device']:8.1f} pairs/s = {rec['ratio']:5.1f}x; batched render on {device.type}: "
                  f"{render:8.1f} pairs/s; a one-batch epoch waits {1e3 * epoch_s['worker']:6.1f} vs "
                  f"{1e3 * epoch_s['device']:6.1f} ms")
    return records


def move(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}


def sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def render_pairs_per_s(raw: list[dict], device: torch.device) -> float:
    """Pairs/s of the batched augmentation on ``device`` over already transferred raw batches."""
    apply_device_augment(dict(raw[0]))  # warm-up
    sync(device)
    t = time.perf_counter()
    for b in raw:
        apply_device_augment(dict(b))
    sync(device)
    return sum(len(b["meta"]) for b in raw) / (time.perf_counter() - t)


def matmul_flops_per_s(device: torch.device, reps: int = 10) -> tuple[float, str]:
    """The chip's measured dense matmul rate: bf16 on CUDA, fp32 on CPU (FLOP/s, dtype name)."""
    n, dtype = (8192, torch.bfloat16) if device.type == "cuda" else (1024, torch.float32)
    a = torch.randn(n, n, device=device, dtype=dtype)
    b = torch.randn(n, n, device=device, dtype=dtype)
    for _ in range(2):
        a @ b
    sync(device)
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    sync(device)
    return 2 * n**3 * reps / (time.perf_counter() - t), str(dtype).removeprefix("torch.")


def step_fn(model: GeoTransferModule, opt, device: torch.device):
    def step(b: dict) -> None:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=device.type == "cuda"):
            loss = model.task.loss(model(b["img1"], b["img2"]), b)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return step


def flops_per_pair(model: GeoTransferModule, b: dict) -> tuple[float, float]:
    """(backbone forward FLOPs per pair, training-step FLOPs per pair), counted by FlopCounterMode.

    The step is counted as 3x the whole model's forward (the backward costs about twice the forward):
    FlopCounterMode's count of a grouped convolution's backward ignores the groups (a depthwise 3x3
    conv's backward counts 66x its forward), which would inflate the EfficientNets' steps many times over.
    """
    from torch.utils.flop_counter import FlopCounterMode

    n = len(b["img1"])
    with torch.no_grad():
        with FlopCounterMode(display=False) as fc:
            model.backbone(torch.cat([b["img1"], b["img2"]]))
        backbone = fc.get_total_flops() / n
        with FlopCounterMode(display=False) as fc:
            model.task.loss(model(b["img1"], b["img2"]), b)
    return backbone, 3 * fc.get_total_flops() / n


def compile_modes(choice: str) -> list[bool]:
    """``--compile``: no -> [eager], yes -> [compiled], both -> [eager, compiled] (as ``compiled`` flags)."""
    return {"no": [False], "yes": [True], "both": [False, True]}[choice]


def time_steps(model: GeoTransferModule, data: list[dict], device: torch.device) -> tuple[float, float]:
    """(seconds of the first step, pairs/s of the others): the first step warms up (kernels, allocator, and
    with a compiled backbone the compilation), the others are timed together."""
    opt = model.configure_optimizers()
    model.train()
    step = step_fn(model, opt, device)
    sync(device)
    t = time.perf_counter()
    step(data[0])
    sync(device)
    first = time.perf_counter() - t
    t = time.perf_counter()
    for b in data[1:]:
        step(b)
    sync(device)
    return first, sum(len(b["img1"]) for b in data[1:]) / (time.perf_counter() - t)


def gpu_table(args, write=None) -> dict:
    """The per-backbone table (module docstring); ``write(table)`` is called after every row, so a run stopped
    part-way still leaves the rows it measured (``complete`` is false until the last)."""
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device is visible to torch")
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"cpu ({os.cpu_count()} cores)"
    rate, dtype = matmul_flops_per_s(device)
    print(f"{name}: measured {dtype} matmul {rate / 1e12:.2f} TFLOP/s")
    import tempfile

    loaders, dms = {}, {}
    with tempfile.TemporaryDirectory() as tmp:  # the photos decoded once, for every data module below
        for bs in args.table_batch_sizes:
            dm = sample_datamodule("rigid", bs, args.workers, augment_on="device", cache_dir=tmp)
            loaders[bs] = loader_pairs_per_s(dm, max(args.steps, 4 * args.workers))
            dms[bs] = sample_datamodule("rigid", bs, 0, augment_on="device", cache_dir=tmp)
        del dm
    modes = compile_modes(args.compile)
    table = dict(device=name, torch=torch.__version__, cpu_cores=os.cpu_count(), matmul_dtype=dtype,
                 matmul_flops_per_s=rate, steps=args.steps, bf16_autocast=device.type == "cuda",
                 compile_backend=args.compile_backend if any(modes) else None,
                 batch_for_pairs_per_s=max(args.table_batch_sizes), rows=[], pairs_per_s={}, complete=False)
    for backbone in args.backbones or PAPER_BACKBONES:
        for bs in args.table_batch_sizes:
            data = [apply_device_augment(move(b, device)) for b in batches(dms[bs], args.steps + 1)]
            bb_flops = train_flops = None
            for compiled in modes:
                torch.manual_seed(0)  # the same initial weights for every mode
                model = make_module(backbone, "rigid", args.conv_channels, args.head_hidden).to(device)
                if bb_flops is None:  # counted on the eager model: a compiled one hides its ops from the counter
                    bb_flops, train_flops = flops_per_pair(model, data[0])
                model.compile_backbone = compiled
                backend = {} if args.compile_backend == "inductor" else {"backend": args.compile_backend}
                model.prepare_for_device(**backend)
                first_s, step_rate = time_steps(model, data, device)
                bound = rate / train_flops
                row = dict(backbone=backbone, batch=bs, compiled=compiled, first_step_s=first_s,
                           step_pairs_per_s=step_rate, loader_pairs_per_s=loaders[bs], loader_workers=args.workers,
                           backbone_fwd_flops_per_pair=bb_flops, train_flops_per_pair=train_flops,
                           flop_bound_pairs_per_s=bound, achieved_over_bound=step_rate / bound,
                           fused_adam=device.type == "cuda", channels_last=model.backbone.family == "cnn")
                table["rows"].append(row)
                print(f"{backbone:<18} batch {bs:>3} {'compiled' if compiled else 'eager':>8}  first step "
                      f"{first_s:7.2f} s  step {step_rate:9.1f} pairs/s  loader {loaders[bs]:9.1f} pairs/s "
                      f"({loaders[bs] / step_rate:6.1f}x)  backbone {bb_flops / 1e9:7.1f} GFLOP/pair  step "
                      f"{train_flops / 1e9:7.1f} GFLOP/pair  bound {bound:9.1f} pairs/s  achieved "
                      f"{100 * step_rate / bound:5.1f}%", flush=True)
                table["pairs_per_s"] = pace(table["rows"], table["batch_for_pairs_per_s"])
                if write is not None:
                    write(table)
                del model
            del data
            if device.type == "cuda":
                torch.cuda.empty_cache()
    table["complete"] = True
    if write is not None:
        write(table)
    return table


def pace(rows: list[dict], batch: int) -> dict[str, float]:
    """The pace of a training job per backbone: the slower of step and loader at the grid's ``batch`` (the
    largest measured), from the eager rows (``model.compile`` is off by default), else the compiled ones."""
    out: dict[str, float] = {}
    for compiled in (True, False):  # eager rows, where present, overwrite compiled ones
        for r in rows:
            if r["batch"] == batch and r["compiled"] == compiled:
                out[r["backbone"]] = min(r["step_pairs_per_s"], r["loader_pairs_per_s"])
    return out


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` through a temporary file, so a reader never sees half a table."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    tmp.replace(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backbones", nargs="+", default=["tiny_resnet", "dino_vitb16"])
    ap.add_argument("--batch-size", type=int, nargs="+", default=None,
                    help="one per backbone, or one for all (default: 16 for the tiny backbones, 4 for the others)")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--shared-data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where steps and batched augmentation run")
    ap.add_argument("--gpu-table", action="store_true", help="the per-backbone table against the chip's FLOP bound")
    ap.add_argument("--loader-paths", action="store_true",
                    help="only (0), with --workers workers, written to --json: the loader comparison of both tasks")
    ap.add_argument("--table-batch-sizes", type=int, nargs="+", default=[8, 32])
    ap.add_argument("--compile", nargs="?", const="yes", default="no", choices=["no", "yes", "both"],
                    help="--gpu-table: torch.compile the backbone (model.compile); both: each row eager, then compiled")
    ap.add_argument("--compile-backend", default="inductor",
                    help="--gpu-table --compile: torch.compile's backend (model.compile uses inductor, the default; "
                         "eager checks the capture in seconds on a CPU)")
    ap.add_argument("--conv-channels", type=int, nargs=2, default=None,
                    help="--gpu-table: the encoder's two convolutions (encoder.conv_channels; default: the paper's)")
    ap.add_argument("--head-hidden", type=int, nargs="+", default=None,
                    help="--gpu-table: the head's hidden sizes (task.head.hidden; default: the paper's)")
    ap.add_argument("--json", type=Path, default=Path("throughput.json"),
                    help="--gpu-table, --loader-paths: where the results go")
    ap.add_argument("--loader-batch-size", type=int, default=32, help="(0): batch of the loader comparison")
    args = ap.parse_args()
    torch.set_num_threads(os.cpu_count() or 1)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} cores", flush=True)
    kitti = args.shared_data / "kitti_odometry"
    if args.gpu_table:
        if "--backbones" not in sys.argv:
            args.backbones = None  # the seven paper backbones
        gpu_table(args, write=partial(write_json, args.json))
        print(f"wrote {args.json} (python -m geo_transfer.run.sweeps plan experiment=<grid> --throughput {args.json})")
        return
    if args.loader_paths:
        records = bench_loader_paths(args.loader_batch_size, 8, torch.device(args.device),
                                     kitti if kitti.is_dir() else None, workers=args.workers)
        write_json(args.json, dict(cpu_cores=os.cpu_count(), torch=torch.__version__, cases=records))
        print(f"wrote {args.json}")
        return
    print("(0) loader per worker: batched augmentation on the device vs per item in the worker")
    bench_loader_paths(args.loader_batch_size, 8, torch.device(args.device), kitti if kitti.is_dir() else None)
    print("(a, b) rigid task on data=sample, random init")
    sizes = args.batch_size or [16 if name.startswith("tiny") else 4 for name in args.backbones]
    if len(sizes) == 1:
        sizes = sizes * len(args.backbones)
    if len(sizes) != len(args.backbones):
        ap.error(f"--batch-size: {len(sizes)} sizes for {len(args.backbones)} backbones; give one, or one per backbone")
    for name, bs in zip(args.backbones, sizes, strict=True):
        bench_backbone(name, bs, args.steps, args.workers)
    print("(c) fmatrix task")
    bench_fmatrix(sizes[0], args.steps)
    if kitti.is_dir():
        bench_correspondences(kitti, 20)
    else:
        print(f"no KITTI slice at {args.shared_data}: correspondence-cache benchmark skipped")


if __name__ == "__main__":
    main()
