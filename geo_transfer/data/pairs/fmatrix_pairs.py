"""Fundamental-matrix pairs of real images: the data-module base shared by KITTI and FlyingThings3D.

:class:`FundamentalDataModule` lists the candidate :class:`ViewPair` of each stage (a subclass reads them from
disk), removes degenerate ones, takes the few-shot training subset
(:meth:`~geo_transfer.data.pairs.base.PairDataModule.train_subset`), replaces pairs without usable correspondences
and builds one :class:`~geo_transfer.data.pairs.fmatrix_dataset.FundamentalPairDataset` per stage (the items are
described there). The candidate pairs themselves (:class:`~geo_transfer.data.pairs.view_pairs.ViewPair`, frame
pairing, the degenerate-pair filter) are :mod:`geo_transfer.data.pairs.view_pairs`. (A few lines over 400: the
base is one concern, candidate pairs to the datasets of the three stages.)
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from functools import partial
from typing import Any

import numpy as np

from geo_transfer.data.pairs.base import PairDataModule
from geo_transfer.data.pairs.correspondences import (
    CorrespondenceCache,
    CorrespondenceConfig,
    LiveCorrespondences,
    PointRequest,
    Points,
)
from geo_transfer.data.pairs.device_augment import check_augment_on
from geo_transfer.data.pairs.fmatrix_dataset import FundamentalPairDataset, PairRecord
from geo_transfer.data.pairs.images import (
    Jitter,
    available_cpus,
    build_image_array,
    read_image,
    read_image_size,
)
from geo_transfer.data.pairs.subsets import (
    SUBSET_MODES,
    Window,
    contiguous_parts,
    window_anchor,
    window_growth_order,
)
from geo_transfer.data.pairs.view_pairs import ViewPair, drop_degenerate, evenly_spaced, frame_gaps
from geo_transfer.errors import ConfigError, DataError

log = logging.getLogger(__name__)

PAIRINGS = ("stereo", "sequential")
#: The authors' shortest window: ``if length < 8: length = 8`` (Dataset.py ``get_dataloader_stereo``).
AUTHORS_MIN_WINDOW = 8
CROPS = ("random", "center")


class FundamentalDataModule(PairDataModule):
    """Base of the F data modules of real image pairs: pair selection, correspondences, images, datasets.

    Subclasses list the candidate pairs of each stage in :meth:`pair_pools` and may override how the training
    pool is cut into disjoint few-shot parts (:meth:`train_parts`; default: each sequence into ``n_splits``
    equal contiguous chunks: the paper's KITTI parts are equal and disjoint; contiguous is ours, like the
    authors' head / mid / tail windows).

    Args (beyond :class:`~geo_transfer.data.pairs.base.PairDataModule`):
        pairing: ``stereo`` (the two cameras of one frame) or ``sequential`` (one camera at frames i, i + gap).
        frame_gap: frame distance of sequential pairs, or a list of them (pairs i, i + g for every g, so the
            motion, and with it F, varies more; see :func:`sequential_frame_pairs`).
        min_baseline: pairs whose cameras are closer than this (world units) are skipped at setup.
        val_size, test_size: caps on the evaluation pairs, taken evenly spaced over the pool (``None`` = all).
        correspondences: keyword arguments of :class:`~geo_transfer.data.pairs.correspondences.CorrespondenceConfig`.
        crop: crop of training items, ``random`` or ``center`` (evaluation is always centred).
        jitter: keyword arguments of :class:`~geo_transfer.data.pairs.images.Jitter` for training items, or ``None``.
        augment_on: where training items are cropped and jittered, ``worker`` or ``device``; see
            :class:`~geo_transfer.data.pairs.fmatrix_dataset.FundamentalPairDataset`.
        subset_mode: how the ``n`` training pairs are taken from the split's part of the pool:
            ``window`` (the authors'): one contiguous window of frames per sequence, its length proportional
            to the sequence, growing from the head / middle / tail of the part
            (:func:`~geo_transfer.data.pairs.subsets.window_orders`); ``random``: a seeded random sample of the part.
        ratio: instead of ``n``, the authors' size axis: the window of each training sequence is
            ``max(8, int(len(sequence) * ratio))`` pairs (``len``: the sequence's candidate pairs), so the number of
            training pairs follows from the sequences' lengths as in their ``get_dataloader_stereo``.
        val_window (a base argument): with ``ratio``, validate on the same windows of the val sequences (the
            authors': their val set shrinks with the training ratio) instead of ``val_size`` pairs evenly spaced.

    Pairs with fewer than ``correspondences.min_points`` matches are skipped at setup and counted; in the
    training subset each is replaced by the next usable pair of the split's fixed order (``window``: the next
    frame of the same window), so subsets stay nested across ``n`` and disjoint across splits. (With ``correspondences.cache: false`` matches are only
    computed per item, so no pair is skipped for lacking them.)
    """

    name = "fmatrix_pairs"

    def __init__(
        self,
        *,
        pairing: str = "stereo",
        frame_gap: int | Sequence[int] = 1,
        min_baseline: float = 0.0,
        val_size: int | None = None,
        test_size: int | None = None,
        correspondences: dict | None = None,
        crop: str = "random",
        jitter: dict | None = None,
        subset_mode: str = "window",
        augment_on: str = "worker",
        ratio: float | None = None,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if ratio is not None:
            if not 0 < float(ratio) <= 1:
                raise ConfigError(f"data.ratio={ratio}: expected a share of each sequence in (0, 1]")
            if self.n not in (None, -1):
                raise ConfigError(f"data.n={self.n} and data.ratio={ratio} both give the training size; set one "
                                  "(data.n=null for a ratio)")
            if subset_mode != "window":
                raise ConfigError(f"data.ratio takes a window of each sequence; data.subset_mode={subset_mode!r} "
                                  "draws pairs at random: use data.subset_mode=window, or data.n")
        self.ratio = None if ratio is None else float(ratio)
        self.augment_on = check_augment_on(augment_on)
        self.jitter = Jitter.from_config(jitter)
        if subset_mode not in SUBSET_MODES:
            raise ConfigError(f"data.subset_mode={subset_mode!r}: expected one of {SUBSET_MODES}")
        self.subset_mode = subset_mode
        if pairing not in PAIRINGS:
            raise ConfigError(f"data.pairing={pairing!r}: expected one of {PAIRINGS}")
        if crop not in CROPS:
            raise ConfigError(f"data.crop={crop!r}: expected one of {CROPS}")
        self.frame_gaps = frame_gaps(frame_gap)
        # One gap stays a number (as in the caches and metrics written before gap lists existed).
        frame_gap = self.frame_gaps[0] if len(self.frame_gaps) == 1 else list(self.frame_gaps)
        self.pairing, self.frame_gap, self.min_baseline = pairing, frame_gap, float(min_baseline)
        self.val_size, self.test_size, self.crop = val_size, test_size, crop
        self.correspondence_cfg = CorrespondenceConfig.from_dict(correspondences)
        self.skipped: dict[str, int] = {}
        self.correspondence_stats: dict[str, int] = {}
        #: what setup computed and what it read from the caches: pairs matched / loaded, images decoded / loaded
        self.cache_stats: dict[str, int] = {}

    # -- subclass hooks -------------------------------------------------------------------------------------

    def pair_pools(self) -> dict[str, list[ViewPair]]:
        """``{"train" | "val" | "test": candidate pairs}``, read from disk (called in :meth:`setup` only)."""
        raise NotImplementedError

    def train_parts(self, pairs: Sequence[ViewPair]) -> list[np.ndarray]:
        """Disjoint parts of the training pool: each sequence cut into ``n_splits`` contiguous chunks.

        ``pairs`` must be ordered by sequence (then frame) for the chunks to be contiguous.
        """
        sizes: list[int] = []
        last = None
        for p in pairs:
            if p.sequence != last:
                sizes.append(0)
                last = p.sequence
            sizes[-1] += 1
        return contiguous_parts(sizes, self.n_splits)

    def cache_params(self) -> dict[str, Any]:
        """What, beyond the matching parameters, identifies this module's correspondence cache."""
        return {"pairing": self.pairing, "frame_gap": self.frame_gap if self.pairing == "sequential" else None}

    # -- setup ----------------------------------------------------------------------------------------------

    def build_datasets(self) -> tuple[FundamentalPairDataset, FundamentalPairDataset, FundamentalPairDataset]:
        pools = self.pair_pools()
        cfg = self.correspondence_cfg
        cache = (
            CorrespondenceCache(self.cache_dir, self.name, cfg, self.image_size, self.cache_params())
            if cfg.cache
            else None
        )
        sizes: dict[str, tuple[int, int]] = {}
        self.skipped = {"degenerate": 0, "no_points": 0}
        self.cache_stats = {"images_decoded": 0, "images_loaded": 0}
        datasets = []
        for stage in ("train", "val", "test"):
            pool, n_degenerate = drop_degenerate(pools[stage], self.min_baseline, f"data={self.name} {stage}")
            self.skipped["degenerate"] += n_degenerate
            select = self._select_train if stage == "train" else self._select_eval
            pairs, requests, points = select(stage, pool, cache, sizes)
            datasets.append(self._dataset(stage, pairs, requests, points))
        if cache is not None:
            self.correspondence_stats = {"computed": cache.computed, "loaded": cache.loaded}
        self._log_cache_stats()
        return tuple(datasets)

    def _log_cache_stats(self) -> None:
        """One line saying what setup computed and what it read from the caches (``prepare`` leaves nothing to do)."""
        c, s = self.correspondence_stats, self.cache_stats
        self.cache_stats.update(pairs_computed=c.get("computed", 0), pairs_loaded=c.get("loaded", 0))
        ready = c and c["computed"] == 0 and s["images_decoded"] == 0
        done = ": every cache was ready, nothing computed" if ready else ""
        pairs = (f"matched {c['computed']} pairs (computed {c['computed']}), loaded {c['loaded']}" if c
                 else "correspondences not cached")
        log.info("data=%s caches in %s: %s; images decoded %d, loaded %d%s", self.name, self.cache_dir, pairs,
                 s["images_decoded"], s["images_loaded"], done)

    def _requests(self, pairs: Sequence[ViewPair], sizes: dict[str, tuple[int, int]]) -> list[PointRequest]:
        """Point requests of ``pairs`` with their image sizes (read from the headers once per file)."""
        out = []
        for p in pairs:
            for f in (p.file1, p.file2):
                if f not in sizes:
                    sizes[f] = read_image_size(f)
            if sizes[p.file1] != sizes[p.file2]:
                raise DataError(
                    f"the two images of a pair differ in size: {p.file1} is {sizes[p.file1][0]}x{sizes[p.file1][1]}, "
                    f"{p.file2} is {sizes[p.file2][0]}x{sizes[p.file2][1]}; both views must come from one camera setup"
                )
            out.append(PointRequest(p.sequence, p.file1, p.file2, p.fundamental(), sizes[p.file1], sizes[p.file2]))
        return out

    def _usable(self, points: Points) -> bool:
        return len(points[0]) >= self.correspondence_cfg.min_points

    def _report_no_points(self, stage: str, skipped: int, total: int) -> None:
        self.skipped["no_points"] += skipped
        self.skipped[f"no_points_{stage}"] = self.skipped.get(f"no_points_{stage}", 0) + skipped
        if skipped:
            log.warning(
                "data=%s %s: skipped %d of %d pairs with fewer than %d correspondences consistent with the GT F",
                self.name, stage, skipped, total, self.correspondence_cfg.min_points,
            )

    def ratio_length(self, sequence_length: int) -> int:
        """Pairs the authors' window takes from a sequence of ``sequence_length`` pairs at ``data.ratio``."""
        return max(AUTHORS_MIN_WINDOW, int(sequence_length * self.ratio))

    def _ratio_windows(self, windows: list[Window], pool: Sequence[ViewPair]) -> list[Window]:
        """``windows`` with the quotas of ``data.ratio``: per sequence, :meth:`ratio_length` of its whole length."""
        lengths: dict[str, int] = {}
        for p in pool:
            lengths[p.sequence] = lengths.get(p.sequence, 0) + 1
        out = []
        for w in windows:
            seq = pool[int(w.order[0])].sequence
            quota = self.ratio_length(lengths[seq])
            if quota > len(w.order):
                raise ConfigError(
                    f"data.ratio={self.ratio:g} asks sequence {seq} ({lengths[seq]} pairs) for {quota} pairs, but its "
                    f"part of split {self.split} holds {len(w.order)} (data.n_splits={self.n_splits}); use a smaller "
                    "ratio or fewer splits")
            out.append(Window(w.order, quota))
        return out

    def _select_train(self, stage, pool, cache, sizes):
        windows = self.train_subset(self.train_parts(pool), [p.sequence for p in pool])
        if self.ratio is not None:
            windows = self._ratio_windows(windows, pool)
        if self.subset_mode == "window":
            return self._select_windows(stage, pool, windows, cache, sizes)
        ((order, want),) = windows  # subset_mode=random: one window, the split's fixed order
        if cache is None:
            chosen = [pool[i] for i in order[:want]]
            requests = self._requests(chosen, sizes)
            return chosen, requests, LiveCorrespondences(requests, self.correspondence_cfg, self.image_size)
        chosen, requests, points, pos, skipped = [], [], [], 0, 0
        # Pairs without usable matches are replaced by the next ones of the fixed order, in rounds, so only the
        # pairs actually needed are ever matched.
        while len(chosen) < want and pos < len(order):
            batch = [pool[i] for i in order[pos : pos + want - len(chosen)]]
            pos += len(batch)
            batch_requests = self._requests(batch, sizes)
            for p, r, pts in zip(batch, batch_requests, cache.get(batch_requests), strict=True):
                if self._usable(pts):
                    chosen.append(p)
                    requests.append(r)
                    points.append(pts)
                else:
                    skipped += 1
        self._report_no_points(stage, skipped, pos)
        if len(chosen) < want:
            if self.n not in (None, -1):
                raise ConfigError(
                    f"data.n={self.n}: split {self.split} has only {len(chosen)} of its {len(order)} pairs with at "
                    f"least {self.correspondence_cfg.min_points} correspondences; use a smaller data.n, fewer "
                    "splits (data.n_splits) or a lower data.correspondences.min_points"
                )
            if not chosen:
                raise DataError(f"data={self.name} train: no pair of split {self.split} has usable correspondences")
        return chosen, requests, points

    def _select_windows(self, stage, pool, windows, cache, sizes):
        """``subset_mode=window``: per sequence of the split's part, the first ``quota`` usable pairs of its window.

        A pair without usable correspondences is replaced by the next frame of the same window (the window grows
        past it), never by a pair of another sequence, so the windows stay contiguous runs of frames.
        """
        orders = [w.order for w in windows]
        lengths = [len(o) for o in orders]
        quotas = [w.quota for w in windows]
        taken: list[list[tuple[int, PointRequest, Points | None]]] = [[] for _ in orders]
        pos = [0] * len(orders)
        skipped = 0
        while True:
            # one round: every window asks for as many further frames as it still lacks
            asks = [(g, orders[g][pos[g] : pos[g] + quotas[g] - len(taken[g])]) for g in range(len(orders))]
            asks = [(g, idx) for g, idx in asks if len(idx)]
            if not asks:
                break
            flat = [int(i) for _, idx in asks for i in idx]
            requests = self._requests([pool[i] for i in flat], sizes)
            points = cache.get(requests) if cache is not None else [None] * len(flat)
            k = 0
            for g, idx in asks:
                for i in idx:
                    r, pts = requests[k], points[k]
                    k += 1
                    pos[g] += 1
                    if pts is None or self._usable(pts):
                        taken[g].append((int(i), r, pts))
                    else:
                        skipped += 1
        self._report_no_points(stage, skipped, sum(pos))
        short = [g for g in range(len(orders)) if len(taken[g]) < quotas[g]]
        if short and (self.n not in (None, -1) or self.ratio is not None):
            g = short[0]
            seq = pool[int(orders[g][0])].sequence
            size = f"data.n={self.n}" if self.ratio is None else f"data.ratio={self.ratio:g}"
            raise ConfigError(
                f"{size}: the window of sequence {seq} in split {self.split} needs {quotas[g]} pairs but its "
                f"part has only {len(taken[g])} of {lengths[g]} with at least {self.correspondence_cfg.min_points} "
                "correspondences; use a smaller size, data.subset_mode=random or a lower "
                "data.correspondences.min_points"
            )
        chosen = sorted((t for group in taken for t in group), key=lambda t: t[0])
        if not chosen:
            raise DataError(f"data={self.name} train: no pair of split {self.split} has usable correspondences")
        pairs = [pool[i] for i, _, _ in chosen]
        requests = [r for _, r, _ in chosen]
        if cache is None:
            return pairs, requests, LiveCorrespondences(requests, self.correspondence_cfg, self.image_size)
        return pairs, requests, [pts for _, _, pts in chosen]

    def val_windows(self, pool: Sequence[ViewPair]) -> list[int]:
        """``data.val_window``: the indices of ``pool`` in the authors' window of each val sequence at ``data.ratio``,
        anchored as the training split (head / middle / tail of the whole sequence)."""
        anchor = window_anchor(self.split, self.n_splits)
        by_seq: dict[str, list[int]] = {}
        for i, p in enumerate(pool):
            by_seq.setdefault(p.sequence, []).append(i)
        out = []
        for idx in by_seq.values():
            take = min(len(idx), self.ratio_length(len(idx)))
            out += [idx[j] for j in sorted(window_growth_order(len(idx), anchor)[:take].tolist())]
        return out

    def _select_eval(self, stage, pool, cache, sizes):
        cap = self.val_size if stage == "val" else self.test_size
        if stage == "val" and self.val_window and self.ratio is not None:
            pairs = [pool[i] for i in self.val_windows(pool)]
        else:
            pairs = [pool[i] for i in evenly_spaced(len(pool), cap)]
        requests = self._requests(pairs, sizes)
        if cache is None:
            return pairs, requests, LiveCorrespondences(requests, self.correspondence_cfg, self.image_size)
        points = cache.get(requests)
        keep = [i for i, pts in enumerate(points) if self._usable(pts)]
        self._report_no_points(stage, len(pairs) - len(keep), len(pairs))
        if not keep:
            raise DataError(f"data={self.name} {stage}: none of the {len(pairs)} pairs has usable correspondences")
        return [pairs[i] for i in keep], [requests[i] for i in keep], [points[i] for i in keep]

    def _dataset(self, stage, pairs, requests, points) -> FundamentalPairDataset:
        files = list(dict.fromkeys(f for p in pairs for f in (p.file1, p.file2)))
        row = {f: i for i, f in enumerate(files)}
        images = build_image_array(
            [partial(read_image, f) for f in files], files, self.image_size, self.cache_dir, f"{self.name}-{stage}",
            self.grayscale, threads=min(8, available_cpus()), stats=self.cache_stats,
        )
        records = [
            PairRecord(row[p.file1], row[p.file2], r.F, r.wh1, r.wh2, p.meta(), p.K1, p.K2, p.R, p.t)
            for p, r in zip(pairs, requests, strict=True)
        ]
        return FundamentalPairDataset(
            images,
            records,
            points,
            train=stage == "train",
            random_crop=self.crop == "random",
            crop_size=self.crop_size,
            mean=self.mean,
            std=self.std,
            eval_seed=self.eval_seed + (0 if stage == "val" else 1),
            jitter=self.jitter if stage == "train" or self.eval_jitter else None,
            augment_on=self.augment_on,
            eval_jitter=self.eval_jitter,
            crop_seed=None if stage == "train" else self.eval_crop_seed(stage),
            eval_redraw=self.eval_redraw,
        )

    def describe(self) -> dict[str, Any]:
        out = super().describe()
        out.update(
            pairing=self.pairing,
            subset_mode=self.subset_mode,
            ratio=self.ratio,
            n_val=len(self.val_set),
            n_test=len(self.test_set),
            # skipped_degenerate, skipped_no_points and per stage skipped_no_points_test, ...
            **{f"skipped_{k}": v for k, v in {"degenerate": 0, "no_points": 0, **self.skipped}.items()},
            # test pairs left out of every score (model and baselines alike) for too few correspondences
            test_skipped_no_points=self.skipped.get("no_points_test", 0),
        )
        if self.pairing == "sequential":
            out["frame_gap"] = self.frame_gap
        return out
