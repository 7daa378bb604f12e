"""Building every cache of a grid once: ``python -m geo_transfer.data prepare experiment=<grid> [overrides ...]``.

The jobs of a grid are composed as ``python train.py -m`` would start them (:func:`geo_transfer.run.plan.compose_jobs`,
the same overrides), and grouped by what their data setup reads and caches: jobs that differ only in the backbone
(its normalization), the loader or the augmentation share one setup, so the 147 jobs of ``kitti_grid`` are 21
setups (7 sizes x 3 splits) over one val and one test set. Every setup's tree is checked first
(:func:`geo_transfer.data.commands.check.check_run_data`), then the setups are run one after another, largest training
set first, each matching its missing pairs and decoding its images on all the CPUs of the job
(``data.correspondences.threads``); nested subsets and the shared val and test pairs are then read from the cache.
A job of the grid started afterwards computes nothing: its log says ``matched 0 pairs (computed 0)``. Jobs with
``model.cache_maps=true`` also find their fixed backbone's maps stored (:func:`prepare_maps`; their log says
``read train+val+test``).

Runs that share a cache but start before it is complete wait for the process that builds a group rather than
matching it too (:class:`geo_transfer.data.pairs.build_lock.BuildLock`).
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict
from tqdm import tqdm

from geo_transfer.data.commands.check import check_run_data, human_bytes
from geo_transfer.data.pairs.images import available_cpus
from geo_transfer.errors import ConfigError

log = logging.getLogger(__name__)

#: ``data`` keys that change neither which pairs and images a setup reads nor what it caches.
NOT_CACHED = ("mean", "std", "batch_size", "num_workers", "pin_memory", "jitter", "crop", "augment_on")
#: ``data`` keys that decide which files of the tree a setup reads (what its check looks at).
TREE_KEYS = ("_target_", "root", "train_sequences", "val_sequences", "test_sequences", "frame_range", "pairing",
             "letters", "render_pass", "intrinsics_size")
#: keys of ``data.correspondences`` without an effect on the stored matches.
NOT_MATCHED = ("threads", "lock_timeout")


def setup_key(cfg: DictConfig) -> str:
    """What identifies the caches a job's data setup builds: its resolved ``data`` config without
    :data:`NOT_CACHED` (and the matching threads)."""
    data = OmegaConf.to_container(cfg.data, resolve=True)
    data = {k: v for k, v in data.items() if k not in NOT_CACHED}
    if isinstance(data.get("correspondences"), dict):
        data["correspondences"] = {k: v for k, v in data["correspondences"].items() if k not in NOT_MATCHED}
    return json.dumps(data, sort_keys=True, default=str)


def distinct_setups(jobs: Sequence[tuple[str, DictConfig]]) -> list[tuple[list[str], DictConfig]]:
    """``(job names, config of the first)`` of each distinct data setup, largest training set first."""
    groups: dict[str, tuple[list[str], DictConfig]] = {}
    for name, cfg in jobs:
        groups.setdefault(setup_key(cfg), ([], cfg))[0].append(name)
    return sorted(groups.values(), key=lambda g: -_size(g[1]))


def _size(cfg: DictConfig) -> float:
    """What orders a grid's setups, largest first: ``data.ratio`` on a ratio axis, else ``data.n`` (all pairs: inf);
    a grid sweeps one of the two, never both."""
    if cfg.data.get("ratio") is not None:
        return float(cfg.data.ratio)
    return float("inf") if cfg.data.get("n") in (None, -1) else int(cfg.data.n)


def cache_files(cache_dirs: Sequence[Path]) -> dict[Path, int]:
    """``{file: bytes}`` of the caches (``.npy`` image arrays, ``correspondences/*.npz``, ``maps/*.npy``) under
    ``cache_dirs``."""
    out = {}
    for d in cache_dirs:
        for pattern in ("*.npy", "correspondences/*.npz", "maps/*.npy"):
            for p in d.glob(pattern):
                out[p] = p.stat().st_size
    return out


def prepare_maps(jobs: Sequence[tuple[str, DictConfig]], dm) -> Counter:
    """Compute (or find) the stored maps of the ``model.cache_maps`` jobs of one data setup ``dm`` (set up), once
    per distinct backbone (:func:`geo_transfer.run.maps_cache.stored_maps`); ``maps_computed``, ``maps_loaded``
    count the stages. A job that ``model.cache_maps`` would refuse is named and left to fail when it runs."""
    import lightning as L

    from geo_transfer.run.maps_cache import cache_problems, stored_maps
    from geo_transfer.run.training import build_module

    counts: Counter = Counter()
    backbones: dict[str, str] = {}
    for name, cfg in jobs:
        if not cfg.model.get("cache_maps"):
            continue
        spec = json.dumps([OmegaConf.to_container(cfg.backbone, resolve=True), cfg.get("finetune"), cfg.seed,
                           OmegaConf.select(cfg, "model.maps_dtype"), OmegaConf.select(cfg, "model.maps_engine")],
                          sort_keys=True, default=str)
        if spec in backbones:  # a seed matters only to a randomly initialized backbone; one build each is cheap
            continue
        backbones[spec] = name
        L.seed_everything(cfg.seed, verbose=False)
        model = build_module(cfg)
        problems = cache_problems(cfg, model, dm)
        if problems:
            print(f"  {name}: model.cache_maps would refuse it ({problems[0]}); no maps stored", flush=True)
            continue
        _, done = stored_maps(cfg, model, dm)
        counts.update(maps_computed=len(done["computed"]), maps_loaded=len(done["read"]))
    return counts


def prepare(overrides: Sequence[str], workers: int | None = None) -> dict[str, int]:
    """Build the caches of every job of the grid ``overrides`` select (module docstring); returns the totals
    (``setups``, ``jobs``, ``pairs_computed``, ``pairs_loaded``, ``images_decoded``, ``images_loaded``, ``bytes``).

    Raises:
        ConfigError: the overrides compose no job, or a data setup without caches.
        DataError: a job's tree lacks what it reads (the check's first problem; nothing is built then).
    """
    from geo_transfer.run.plan import compose_jobs

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    threads = workers or available_cpus()
    jobs = compose_jobs(list(overrides))
    if not jobs:
        raise ConfigError(f"{' '.join(overrides)} composes no job")
    setups = distinct_setups(jobs)
    print(f"{len(jobs)} jobs, {len(setups)} distinct data setups; {threads} threads", flush=True)
    modules, checked = [], set()
    for names, cfg in setups:
        cfg = cfg.copy()
        with open_dict(cfg):
            if "correspondences" in cfg.data:
                cfg.data.correspondences.threads = threads
        dm = instantiate(cfg.data)
        reads = json.dumps({k: v for k, v in OmegaConf.to_container(cfg.data, resolve=True).items()
                            if k in TREE_KEYS}, sort_keys=True, default=str)
        if reads not in checked:  # every tree checked before anything is built, each once
            check_run_data(dm)
            checked.add(reads)
        modules.append((names, cfg, dm))
    cache_dirs = sorted({Path(cfg.data.cache_dir) for _, cfg, _ in modules if cfg.data.get("cache_dir")})
    if not cache_dirs:
        raise ConfigError("data.cache_dir is null: there is no cache to prepare")
    before = cache_files(cache_dirs)
    totals: Counter = Counter()
    t0 = time.time()
    for k, (names, cfg, dm) in enumerate(tqdm(modules, desc="prepare", unit="setup", disable=None), start=1):
        what = ", ".join(f"data.{key}={cfg.data.get(key)}" for key in ("n", "split") if key in cfg.data)
        print(f"[{k}/{len(modules)}] {what} ({len(names)} jobs, e.g. {names[0]})", flush=True)
        dm.setup("fit")
        totals.update(getattr(dm, "cache_stats", {}))
        totals.update(prepare_maps([(n, dict(jobs)[n]) for n in names], dm))
    after = cache_files(cache_dirs)
    size = sum(after.values())
    new = sum(b for p, b in after.items() if before.get(p) != b)
    kinds = {"correspondences": [b for p, b in after.items() if p.suffix == ".npz"],
             "images": [b for p, b in after.items() if p.suffix == ".npy" and p.parent.name != "maps"],
             "maps": [b for p, b in after.items() if p.parent.name == "maps"]}
    print(f"prepared {len(jobs)} jobs ({len(modules)} setups) in {time.time() - t0:.0f} s: matched "
          f"{totals['pairs_computed']} pairs and decoded {totals['images_decoded']} images; "
          f"{totals['pairs_loaded']} pairs and {totals['images_loaded']} images were ready"
          + (f"; the fixed backbone's maps of {totals['maps_computed']} stages computed, "
             f"{totals['maps_loaded']} ready" if totals["maps_computed"] or totals["maps_loaded"] else ""))
    print(f"caches in {', '.join(map(str, cache_dirs))}: " + ", ".join(
        f"{kind} {human_bytes(sum(b))} ({len(b)} files)" for kind, b in kinds.items())
        + f"; {human_bytes(size)} on disk, {human_bytes(new)} written now")
    return {"setups": len(modules), "jobs": len(jobs), "bytes": size, **{k: int(v) for k, v in totals.items()}}
