"""Does the F model learn geometry? The overfit check and the CPU learning curve of ``docs/f_learning.md``.

Both train the framework's own model and loss (:func:`geo_transfer.run.training.build_module`, ``task.loss``) on a
config composed as ``train.py`` composes it, and score with the task's own metrics (SED and the pose recovered
from the predicted F, :mod:`geo_transfer.metrics`) beside the constant F, the eight-point algorithm on the GT
points and the GT floor on the *same* pairs:

    # 8 training pairs, scored on those 8 pairs (centre crops, no jitter: the items the model trains on)
    python benchmarks/f_learning.py overfit --steps 300 data=sample "++data.scene.train_scenes=8"
    python benchmarks/f_learning.py overfit --steps 300 data=kitti data.pairing=sequential \\
        data.root=../shared/data/kitti_odometry "data.train_sequences=[01]" "data.val_sequences=[01]" \\
        "data.test_sequences=[01]" "data.frame_range=[0,21]"
    # the learning curve: every backbone of --backbones x --sizes, test SED and pose at each of --steps
    python benchmarks/f_learning.py curve --out docs/f_learning --backbones tiny_resnet --sizes 64 256
    # more runs into the same figure; a fixed backbone (finetune=head_conv) on centre crops trains on its maps,
    # computed once
    python benchmarks/f_learning.py curve --out docs/f_learning --append --backbones lite0_pretrained \\
        --sizes 2048 --label frozen -- finetune=head_conv ++data.scene.crop=center ++data.scene.train_scenes=2048

Config overrides come last (after ``--`` where a list option precedes them). ``overfit`` prints one table row per
evaluation; ``curve`` writes ``curve.csv`` (one row per run and step, the
baselines as rows with ``run`` = their name, one per training size), ``curve.md`` (the table) and ``curve.png`` (drawn by
:func:`geo_transfer.results.figures.plot_step_curves`). Evaluations are taken along one run per setting:
with a constant learning rate, the model after s steps of a longer run is the model of an s-step run.
Run it under ``nice``: it uses every core it is given (on a machine shared with other jobs,
``OMP_NUM_THREADS=1`` was 2-7x faster per step than two threads: docs/f_learning.md).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import lightning as L  # noqa: E402
import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import DictConfig, OmegaConf, open_dict  # noqa: E402
from torch.utils.data import DataLoader  # noqa: E402

import geo_transfer.run.naming  # noqa: E402,F401  (registers the config resolvers)
from geo_transfer.baselines.eight_point import eight_point_predictor  # noqa: E402
from geo_transfer.baselines.simple import constant_predictor, gt_predictor  # noqa: E402
from geo_transfer.data.pairs.base import collate_pairs  # noqa: E402
from geo_transfer.run.maps_cache import PairMaps, cache_problems, compute_maps  # noqa: E402
from geo_transfer.run.plan import CONF_DIR  # noqa: E402
from geo_transfer.run.training import build_module  # noqa: E402

#: Metrics reported per evaluation (keys of the task's metrics).
REPORTED = ("sed", "rot_err_deg", "t_err_deg", "pose_auc@10")
#: The reference predictors scored on the same pairs.
REFERENCES = {"constant": constant_predictor, "eight_point": eight_point_predictor, "gt": gt_predictor}
#: Every overfit/curve run: the head that learns geometry (``f_head=orthonormal``; ``f_head=paper`` on the command
#: line gives the paper's), our protocol's deterministic evaluation, CPU, no logger, no panels, the loader in the
#: main process.
COMMON = ["task=fmatrix", "f_head=orthonormal", "protocol=ours", "trainer=cpu", "logger=none", "panel_pairs=0",
          "data.num_workers=0"]


def compose_config(overrides: list[str], out: Path | None = None) -> DictConfig:
    """The config ``train.py`` would compose from ``COMMON + overrides`` (outputs under ``out`` if given)."""
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="train", overrides=[*COMMON, *overrides])
    with open_dict(cfg):
        cfg.paths.output_dir = str(out or ROOT / "outputs" / "f_learning")
    return cfg


def pairs_loader(dataset, batch_size: int) -> DataLoader:
    """The pairs of ``dataset`` in order, batched as the data modules batch them."""
    return DataLoader(dataset, batch_size=batch_size, shuffle=False, collate_fn=collate_pairs)


@torch.no_grad()
def score(task, loader: DataLoader, predict) -> dict[str, float]:
    """The task's metrics of ``predict(batch) -> F (B, 3, 3)`` over ``loader``."""
    metrics = task.make_metrics()
    for batch in loader:
        task.update_metrics(metrics, predict(batch), batch)
    return {k: float(m.compute()) for k, m in metrics.items()}


def model_predictor(model):
    def predict(batch):
        model.eval()
        return model(batch["img1"], batch["img2"])

    return predict


#: Where a fixed backbone's maps are kept between runs (``curve --maps-cache DIR``); None: computed per run.
MAPS_CACHE: Path | None = None


def train_and_score(cfg: DictConfig, eval_steps: list[int], on: str, log=print) -> tuple[list[dict], dict]:
    """Train the model of ``cfg`` for ``max(eval_steps)`` optimizer steps, scoring it after each of ``eval_steps``.

    Args:
        cfg: a composed F config.
        eval_steps: steps after which the model is scored (0 = before training).
        on: ``train`` (the training pairs themselves: give ``cfg`` centre crops and no jitter) or ``test``.

    Returns:
        ``(rows, references)``: one ``{step, wall_s, train_loss, <metric>...}`` per evaluation; the reference
        predictors' metrics on the same pairs, ``{name: {metric: value}}``.
    """
    L.seed_everything(cfg.seed, workers=True)
    dm = instantiate(cfg.data)
    dm.prepare_data()
    dm.setup("fit")
    log(f"  data: {dm.describe()}")
    model = build_module(cfg)
    task = model.task
    opt = model.configure_optimizers()
    scored = dm.train_set if on == "train" else dm.test_set
    loader = pairs_loader(scored, dm.batch_size)
    references = {name: score(task, loader, make(task, dm)) for name, make in REFERENCES.items()}
    print_references(references, log)  # in the log at once: a run stopped early keeps its lines
    if not cache_problems(cfg, model, dm):  # a fixed backbone on items equal at every epoch: train on its maps
        key = json.dumps([OmegaConf.to_container(cfg.backbone, resolve=True),
                          OmegaConf.to_container(cfg.data, resolve=True), cfg.seed, on], sort_keys=True, default=str)
        return train_and_score_cached(model, opt, dm, scored, eval_steps, log, key), references
    train_loader = dm.train_dataloader()
    rows, step, epoch, t0, recent = [], 0, 0, time.time(), []
    targets = sorted(set(eval_steps))
    while True:
        if step in targets:
            row = {"step": step, "wall_s": round(time.time() - t0, 1),
                   "train_loss": float(sum(recent) / len(recent)) if recent else float("nan"),
                   **score(task, loader, model_predictor(model))}
            rows.append(row)
            log("  step {step:5d}  {wall_s:7.1f} s  loss {train_loss:10.4g}  ".format(**row)
                + "  ".join(f"{k} {row[k]:.4g}" for k in REPORTED))
            recent = []
        if step >= targets[-1]:
            break
        train_loader.sampler.set_epoch(epoch)
        for batch in train_loader:
            model.train()
            loss = model.predict_and_loss(batch)[1]["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            recent.append(loss.detach().item())
            step += 1
            if step in targets:
                break
        else:
            epoch += 1
    return rows, references


def backbone_maps(model, dataset) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """The fixed backbone's feature maps of every pair of ``dataset`` (both ``(N, D, h, w)``) and the pairs'
    targets collated into one batch without the images (``F``, ``pts1``, ``pts2``, ``pts_mask``, ``K1``, ...):
    the maps ``train.py`` trains on with ``model.cache_maps=true`` (:func:`geo_transfer.run.maps_cache.compute_maps`, float32)."""
    was_training = model.backbone.training
    model.backbone.eval()
    with torch.no_grad():
        maps = PairMaps(dataset, *compute_maps(model.backbone, dataset, torch.device("cpu"), "float32", "maps"))
    model.backbone.train(was_training)
    targets = {k: v for k, v in collate_pairs(maps.items).items() if k != "meta"}
    return maps.views(0), maps.views(1), targets


def take(targets: dict, idx: torch.Tensor) -> dict:
    return {k: v[idx] for k, v in targets.items()}


def train_and_score_cached(model, opt, dm, scored, eval_steps: list[int], log=print, key: str | None = None
                           ) -> list[dict]:
    """:func:`train_and_score` for a fixed backbone and deterministic training items (centre crops): the
    backbone's maps are computed once, and each step trains the encoder's convolutions and the head on them.
    With :data:`MAPS_CACHE` set, the maps are kept there under a hash of ``key`` (the backbone and data configs)
    and read back by the next run of the same backbone on the same pairs.

    The same optimization as the loop over images (the backbone is in eval mode and gets no gradient either
    way); only the order of the shuffled batches differs. Returns one row per evaluation, as
    :func:`train_and_score`.
    """
    t0 = time.time()
    cached = None
    if MAPS_CACHE is not None and key is not None:
        cached = MAPS_CACHE / f"maps_{hashlib.sha256(key.encode()).hexdigest()[:16]}.pt"
    if cached is not None and cached.exists():
        train1, train2, train_targets, test1, test2, test_targets = torch.load(cached, weights_only=True)
        how = f"read from {cached}"
    else:
        train1, train2, train_targets = backbone_maps(model, dm.train_set)
        test1, test2, test_targets = backbone_maps(model, scored)
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            tmp = cached.with_name(f".{cached.name}.{os.getpid()}.tmp")  # two runs may write the same maps
            torch.save((train1, train2, train_targets, test1, test2, test_targets), tmp)
            tmp.replace(cached)
        how = f"computed in {time.time() - t0:.1f} s" + (f", kept in {cached}" if cached is not None else "")
    log(f"  fixed backbone: maps {tuple(train1.shape[1:])} of {len(train1)} training and {len(test1)} scored "
        f"pairs {how}")
    task, side = model.task, torch.tensor([int(dm.crop_size)])

    def batch_of(maps1, maps2, targets, idx):
        return {**take(targets, idx), "map1": maps1[idx], "map2": maps2[idx], "input_side": side}

    def predict(a, b):
        return model.head(model.features({"map1": a, "map2": b}))

    @torch.no_grad()
    def evaluate() -> dict[str, float]:
        model.eval()
        metrics = task.make_metrics()
        for start in range(0, len(test1), 64):
            idx = torch.arange(start, min(start + 64, len(test1)))
            task.update_metrics(metrics, predict(test1[idx], test2[idx]), take(test_targets, idx))
        return {k: float(m.compute()) for k, m in metrics.items()}

    g = torch.Generator().manual_seed(int(torch.initial_seed()) % 2**31)
    rows, step, recent, targets = [], 0, [], sorted(set(eval_steps))
    batch_size, n = int(dm.batch_size), len(train1)
    order = torch.randperm(n, generator=g)
    pos = 0
    t0 = time.time()
    while True:
        if step in targets:
            row = {"step": step, "wall_s": round(time.time() - t0, 1),
                   "train_loss": float(sum(recent) / len(recent)) if recent else float("nan"), **evaluate()}
            rows.append(row)
            log("  step {step:5d}  {wall_s:7.1f} s  loss {train_loss:10.4g}  ".format(**row)
                + "  ".join(f"{k} {row[k]:.4g}" for k in REPORTED))
            recent = []
        if step >= targets[-1]:
            return rows
        if pos + batch_size > n:  # a new epoch (the last incomplete batch dropped, as the training loader does)
            order, pos = torch.randperm(n, generator=g), 0
        idx = order[pos : pos + batch_size]
        pos += batch_size
        model.train()
        loss = model.predict_and_loss(batch_of(train1, train2, train_targets, idx))[1]["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        recent.append(loss.detach().item())
        step += 1


def print_references(references: dict, log=print) -> None:
    for name, m in references.items():
        log(f"  {name:>14s}: " + "  ".join(f"{k} {m[k]:.4g}" for k in REPORTED))


# -- overfit ------------------------------------------------------------------------------------------------------


def overfit_overrides(overrides: list[str], n: int) -> list[str]:
    """``overrides`` plus what makes the training items the scored items: ``n`` pairs, centre crops, no jitter."""
    data = next((o.split("=", 1)[1] for o in overrides if o.startswith("data=")), "sample")
    fixed = [f"data.n={n}", f"data.batch_size={min(n, 8)}", "data.n_splits=1"]
    if data == "sample":
        fixed += ["++data.scene.crop=center"]
    else:
        fixed += ["data.crop=center", "data.jitter=null", "data.val_size=4", "data.test_size=4"]
    return [*fixed, *overrides]


def overfit(overrides: list[str], n: int = 8, steps: int = 300, every: int = 50, log=print) -> tuple[list[dict], dict]:
    """Train on ``n`` pairs and score on the same pairs every ``every`` steps; ``(rows, references)``."""
    cfg = compose_config(["backbone=tiny_resnet", *overfit_overrides(overrides, n)])
    log(f"overfit: {n} pairs, backbone {cfg.backbone.name}, "
        f"head {cfg.task.head.parametrization}/{cfg.task.head.frame}, loss frame {cfg.task.loss.frame}, "
        f"lr {cfg.optim.lr}; scored on the training pairs")
    return train_and_score(cfg, list(range(0, steps + 1, every)), "train", log)


# -- loss landscape without a network ----------------------------------------------------------------------------

#: The losses compared by :func:`direct_fit`: (label, parametrization, loss keywords).
DIRECT_FIT_LOSSES = (
    ("orthonormal, normalized F terms", "orthonormal", dict(frame="normalized", sign="align", beta=0.0)),
    ("orthonormal, normalized F terms, fixed sign", "orthonormal", dict(frame="normalized", sign="fixed", beta=0.0)),
    ("orthonormal, normalized F terms + 0.001 SED", "orthonormal", dict(frame="normalized", sign="align", beta=1e-3)),
    ("orthonormal, normalized F terms + 10 SED", "orthonormal", dict(frame="normalized", sign="align", beta=10.0)),
    ("orthonormal, SED only", "orthonormal", dict(frame="normalized", sign="align", alpha=0.0, beta=1.0, only_sed=True)),
    ("orthonormal, pixel F terms", "orthonormal", dict(frame="pixel", sign="fixed", beta=0.0)),
    ("authors' layer, pixel F terms + 10 SED (paper)", "authors", dict(frame="pixel", sign="fixed", beta=10.0)),
    ("authors' layer, pixel F terms", "authors", dict(frame="pixel", sign="fixed", beta=0.0)),
)


def planar_pairs(n: int, points: int = 96) -> dict[str, torch.Tensor]:
    """A batch of the first ``n`` planar training scenes under the centre crop: ``F``, ``pts1``, ``pts2``,
    ``pts_mask``, ``K1``, ``K2``, ``R``, ``t`` (float64), as the F items hold them, without rendering images."""
    import numpy as np

    from geo_transfer.data.pairs.fmatrix_dataset import (
        PairRecord,
        crop_fundamental,
        pair_cameras,
        pair_maps,
    )
    from geo_transfer.data.planar.planar_scenes import (
        PlanarSceneConfig,
        sample_scene,
        scene_points,
        scene_rng,
    )
    from geo_transfer.geometry.image_transforms import map_points, points_in_crop

    cfg, size, crop = PlanarSceneConfig(), 256, 224
    x0 = (size - crop) // 2
    items = []
    for i in range(n):
        scene = sample_scene(cfg, [(512, 512)] * 3, scene_rng(cfg.seed, "train", i), size)
        rec = PairRecord(0, 1, scene.fundamental(), (size, size), (size, size), {}, scene.K, scene.K, scene.R, scene.t)
        A1, A2 = pair_maps(rec, size, x0, x0)
        p1, p2 = (map_points(A, p) for A, p in zip((A1, A2), scene_points(scene, size, 2 * points), strict=True))
        keep = np.flatnonzero(points_in_crop(p1, p2, crop))[:points]
        items.append({"F": crop_fundamental(rec, A1, A2), "pts1": torch.from_numpy(p1[keep]),
                      "pts2": torch.from_numpy(p2[keep]), **pair_cameras(rec, A1, A2)})
    batch = collate_pairs(items)
    return {k: v.double() if torch.is_floating_point(v) else v for k, v in batch.items() if k != "meta"}


def direct_fit(n: int = 32, steps: int = 400, lr: float = 1e-2, log=print) -> list[dict]:
    """Fit each pair's head outputs directly (no network) with each loss of :data:`DIRECT_FIT_LOSSES`, from the
    initial output of the head plus noise (Adam, as training); SED and pose of the fits on the pairs' points."""
    from geo_transfer.geometry.fundamental import (
        normalize_fundamental,
        orthonormal_fundamental,
        rank2_fundamental,
        to_pixel_frame,
    )
    from geo_transfer.models.heads import ORTHONORMAL_BIAS
    from geo_transfer.models.losses import fundamental_loss
    from geo_transfer.models.tasks import make_task

    batch = planar_pairs(n)
    task = make_task({"name": "fmatrix"})
    layers = {"orthonormal": (torch.tensor(ORTHONORMAL_BIAS, dtype=torch.float64),
                              lambda p: normalize_fundamental(to_pixel_frame(orthonormal_fundamental(p), 224))),
              "authors": (torch.zeros(8, dtype=torch.float64), lambda p: normalize_fundamental(rank2_fundamental(p)))}
    from geo_transfer.baselines.simple import mean_fundamental

    constant = mean_fundamental(batch["F"])
    rows = [{"loss": "constant F (the pairs' mean)", **score(task, [batch], lambda b: constant.expand(n, 3, 3))}]
    log(f"  {rows[0]['loss']:48s} " + "  ".join(f"{k} {rows[0][k]:.4g}" for k in REPORTED))
    for label, layer, kw in DIRECT_FIT_LOSSES:
        kw = dict(kw)
        only_sed = kw.pop("only_sed", False)
        start, make = layers[layer]
        g = torch.Generator().manual_seed(0)
        p = (start + 0.3 * torch.randn(n, len(start), generator=g, dtype=torch.float64)).requires_grad_(True)
        opt = torch.optim.Adam([p], lr=lr)
        for _ in range(steps):
            terms = fundamental_loss(make(p), batch["F"], batch["pts1"], batch["pts2"], batch["pts_mask"],
                                     image_size=224, **kw)
            loss = terms["sed_loss"] if only_sed else terms["loss"]
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            fitted = make(p)
        m = score(task, [batch], lambda b, F=fitted: F)
        rows.append({"loss": label, **m})
        log(f"  {label:48s} " + "  ".join(f"{k} {m[k]:.4g}" for k in REPORTED))
    return rows


# -- learning curve -----------------------------------------------------------------------------------------------

#: The curve's data settings (``transfer_mini``'s scene pools; the paper's learning rate, 1e-4); overrides win.
CURVE_DEFAULTS = ["data=sample", "data.n_splits=1", "data.batch_size=8",
                  "++data.scene.train_scenes=256", "++data.scene.val_scenes=16", "++data.scene.test_scenes=32"]
#: The curve's runs: (label, backbone overrides).
BACKBONES = {
    "tiny_resnet": ["backbone=tiny_resnet"],
    "lite0_pretrained": ["backbone=efficientnet_lite0", "backbone.pretrained=true",
                                      "backbone.freeze_blocks=4"],
    "lite0_random": ["backbone=efficientnet_lite0", "backbone.pretrained=false",
                                  "backbone.freeze_blocks=4"],
}


def curve(out: Path, backbones: list[str], sizes: list[int], steps: list[int], overrides: list[str],
          label: str | None = None, append: bool = False, log=print) -> Path:
    """Run every backbone x size, score on the test pairs at each of ``steps``; write csv, md and png to ``out``.

    ``label`` is added to the runs' names (``tiny_resnet, n=256, <label>``: runs that differ by their overrides);
    ``append`` keeps the rows of ``out/curve.csv`` that this call does not measure again, so that several calls
    build one figure.
    """
    import pandas as pd

    out.mkdir(parents=True, exist_ok=True)
    kept = pd.read_csv(out / "curve.csv").to_dict("records") if append and (out / "curve.csv").exists() else []
    rows: list[dict] = []
    for name in backbones:
        for n in sizes:
            cfg = compose_config([*CURVE_DEFAULTS, *BACKBONES[name], f"data.n={n}", *overrides])
            run = ", ".join([name, f"n={n}", *([label] if label else [])])
            log(f"curve: {run}")
            runs, refs = train_and_score(cfg, steps, "test", log)
            pool = OmegaConf.select(cfg, "data.scene.train_scenes")
            rows += curve_rows(run, name, n, runs, refs, f"n={n}" + (f" of {pool}" if pool else ""))
            write_curve(out, merge_rows(kept, rows), figure=False)  # after every run: a partial curve survives
    df = write_curve(out, merge_rows(kept, rows))
    log(f"wrote {out / 'curve.csv'}, {out / 'curve.md'}, {out / 'curve.png'} ({df['step'].notna().sum()} rows)")
    return out


def curve_rows(run: str, backbone: str, n: int, runs: list[dict], refs: dict, train_set: str) -> list[dict]:
    """The rows of one run, then one row per reference predictor on its test pairs (``of_run``: the run). The
    constant F is the mean of the run's training F's (``train_set`` says which: ``n=256 of 2048`` scenes); the
    other references depend on the test pairs only."""
    return ([{"run": run, "backbone": backbone, "n": n, "train_set": train_set, **r} for r in runs]
            + [{"run": ref, "backbone": None, "n": n, "train_set": train_set, "of_run": run, "step": None, **m}
               for ref, m in refs.items()])


def merge_rows(kept: list[dict], rows: list[dict]) -> list[dict]:
    """``kept`` then ``rows``, a run measured again replacing all its earlier rows and references."""
    import pandas as pd

    remeasured = {r["run"] for r in rows if not pd.isna(r["step"])}
    return [*(r for r in kept if r["run"] not in remeasured and r.get("of_run") not in remeasured), *rows]


def write_curve(out: Path, rows: list[dict], figure: bool = True):
    """``curve.csv``, ``curve.md`` (:func:`curve_table`) and, with ``figure``, ``curve.png`` in ``out``."""
    import pandas as pd

    from geo_transfer.results.figures import plot_step_curves

    df = pd.DataFrame(rows)
    df.to_csv(out / "curve.csv", index=False)
    (out / "curve.md").write_text(curve_table(df))
    if figure:
        plot_step_curves(df, out / "curve.png", metrics=(*REPORTED[:3], "pose_auc@10"))
    return df


def curve_table(df) -> str:
    """Markdown: one row per run and step (test SED, rotation and translation error, AUC@10), then each reference
    once (the constant F once per training set)."""
    import pandas as pd

    from geo_transfer.results.tables import baseline_label

    head = ("| run | steps | SED (px²) | rot. err. (°) | transl. err. (°) | AUC@10 |\n"
            "|---|---|---|---|---|---|\n")
    lines, seen = [], set()
    for r in sorted(df.to_dict("records"), key=lambda r: pd.isna(r["step"])):
        step = "" if pd.isna(r["step"]) else int(r["step"])
        run = r["run"]
        if step == "":
            run = baseline_label(run, "fmatrix") + (f" (train {r['train_set']})" if r["run"] == "constant" else "")
            if run in seen:
                continue
            seen.add(run)
        values = " | ".join(f"{r[k]:.3g}" for k in REPORTED)
        lines.append(f"| {run} | {step} | {values} |")
    return head + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("overfit", help="train on a handful of pairs, score on those pairs")
    o.add_argument("--n", type=int, default=8)
    o.add_argument("--steps", type=int, default=300)
    o.add_argument("--every", type=int, default=50)
    o.add_argument("--json", type=Path, help="also write the rows and references here")
    d = sub.add_parser("direct", help="fit each pair's head outputs directly with each loss (no network)")
    d.add_argument("--n", type=int, default=32)
    d.add_argument("--steps", type=int, default=400)
    c = sub.add_parser("curve", help="test SED and pose against steps, per backbone and training size")
    c.add_argument("--out", type=Path, default=ROOT / "docs" / "f_learning")
    c.add_argument("--backbones", nargs="+", default=list(BACKBONES), choices=list(BACKBONES))
    c.add_argument("--sizes", nargs="+", type=int, default=[256])
    c.add_argument("--steps", nargs="+", type=int, default=[0, 100, 200, 400, 800, 1600])
    c.add_argument("--label", help="added to the runs' names (runs that differ by their overrides)")
    c.add_argument("--append", action="store_true", help="keep the rows of OUT/curve.csv not measured again")
    c.add_argument("--maps-cache", type=Path, help="keep a fixed backbone's maps here, for the next run on them")
    for p in (o, c):
        p.add_argument("overrides", nargs="*", help="config overrides, as for train.py")
    args = parser.parse_args(argv)
    if args.cmd == "overfit":
        rows, refs = overfit(args.overrides, args.n, args.steps, args.every)
        if args.json:
            args.json.write_text(json.dumps({"rows": rows, "references": refs}, indent=1))
    elif args.cmd == "direct":
        direct_fit(args.n, args.steps)
    else:
        global MAPS_CACHE
        MAPS_CACHE = args.maps_cache
        curve(args.out, args.backbones, args.sizes, args.steps, args.overrides, args.label, args.append)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
