"""Point correspondences of real image pairs: SIFT matches filtered by the ground-truth F, and their disk cache.

The matcher and the filter are :mod:`geo_transfer.matching` (shared with the classical baselines); this module
decides what is matched with which parameters and keeps the result.

The F task scores a predicted F by the epipolar distances of correspondences, so every pair needs matches
that are consistent with its ground truth. They are computed once per pair on the full-resolution images
(SIFT + Lowe's ratio test), filtered by their symmetric epipolar distance (SED) under the GT F, and stored
in one ``.npz`` per sequence; a data loader then only maps the stored points through its resize and crop.

Units of the filter threshold (``sed_resolution``): ``full`` (the authors', default) measures the squared SED
in pixels² of the full-resolution source images; ``resized`` measures it in pixels² of the images *resized to*
``image_size`` x ``image_size`` (256), the scale of the network's 224 x 224 crops (a crop moves points without
scaling them), which on KITTI (1241 x 376 -> 256 x 256) is about 2x looser for the same 0.01.

The ratio test is Lowe's (``ratio``) or, with ``ratio_decay_every: k``, the authors' schedule
(``FunMatrix.py`` ``get_keypoints``): matches are visited in query order and the threshold is
``ratio / (1 + accepted // k)``, so after every ``k`` accepted matches it gets stricter.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import re
import threading
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from geo_transfer.data.pairs.build_lock import BuildLock
from geo_transfer.data.pairs.images import CACHE_DIGEST, read_gray
from geo_transfer.errors import ConfigError
from geo_transfer.geometry.image_transforms import resize_matrix
from geo_transfer.matching.features import Points, match_features, sift_features
from geo_transfer.matching.gt_filter import filter_by_gt

log = logging.getLogger(__name__)

# Part of every cache key: bump it when the matching or filtering code changes what is stored.
CACHE_FORMAT = 1

SED_RESOLUTIONS = ("full", "resized")


@dataclass(frozen=True)
class CorrespondenceConfig:
    """How the correspondences of a real pair are made (the ``data.correspondences`` config group).

    Args:
        cache: keep the filtered matches in an on-disk cache built at setup; ``False`` matches every item
            anew with SIFT (slow; for comparing loader speed).
        ratio: ratio-test threshold of the nearest / second-nearest descriptor distance.
        ratio_decay_every: ``None`` for Lowe's fixed test; ``k`` for the authors' schedule, where the threshold is
            ``ratio / (1 + accepted // k)`` over matches visited in query order (module docstring).
        n_features: SIFT ``nfeatures`` (keypoints kept per image, best first); 0 keeps all.
        sed_threshold: largest squared SED under the GT F, pixels² at ``sed_resolution``.
        sed_resolution: ``full`` (pixels of the source images, the authors') or ``resized`` (of the
            ``image_size`` x ``image_size`` resize).
        max_points: at most this many matches per pair are kept (the most distinctive: lowest ratio); ``None`` keeps
            all.
        min_points: pairs with fewer filtered matches (at full resolution) are skipped at setup.
        threads: SIFT threads while building the cache (``None`` = all cores, at most 8); no effect on results.
        lock_timeout: seconds a run waits for another process that is building the same cache group, counted from
            that builder's last sign of life (it reports every matched pair); then the run stops with an error that
            names the builder. No effect on results.
    """

    cache: bool = True
    ratio: float = 0.8
    ratio_decay_every: int | None = None
    n_features: int = 0
    sed_threshold: float = 0.01
    sed_resolution: str = "full"
    max_points: int | None = None
    min_points: int = 8
    threads: int | None = None
    lock_timeout: float = 600.0

    @classmethod
    def from_dict(cls, cfg: Mapping | None) -> CorrespondenceConfig:
        """Build from a config mapping; unknown keys are an error (a typo would otherwise be silently ignored)."""
        cfg = dict(cfg or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigError(f"data.correspondences: unknown keys {unknown}; expected some of {sorted(known)}")
        out = cls(**cfg)
        if not 0 < out.ratio <= 1:
            raise ConfigError(f"data.correspondences.ratio={out.ratio}: expected 0 < ratio <= 1")
        if out.sed_resolution not in SED_RESOLUTIONS:
            raise ConfigError(
                f"data.correspondences.sed_resolution={out.sed_resolution!r}: expected one of {SED_RESOLUTIONS}"
            )
        if out.ratio_decay_every is not None and out.ratio_decay_every < 1:
            raise ConfigError(
                f"data.correspondences.ratio_decay_every={out.ratio_decay_every}: expected a positive count or null"
            )
        if not out.lock_timeout > 0:
            raise ConfigError(f"data.correspondences.lock_timeout={out.lock_timeout}: expected a positive number of seconds")
        bad_cap = out.max_points is not None and out.max_points < 1
        if out.sed_threshold <= 0 or bad_cap or out.min_points < 0 or out.n_features < 0:
            raise ConfigError(
                f"data.correspondences: expected sed_threshold > 0, max_points >= 1 (or null), min_points >= 0 and "
                f"n_features >= 0, got {out}"
            )
        return out

    def match_params(self) -> dict:
        """The parameters that change the stored matches (everything but ``cache``, ``threads`` and ``lock_timeout``)."""
        out = asdict(self)
        for key in ("cache", "threads", "lock_timeout"):
            out.pop(key)
        return out

@dataclass(frozen=True, eq=False)
class PointRequest:
    """The correspondences wanted for one pair of source images.

    Attributes:
        group: cache group (one ``.npz`` per group), e.g. the sequence name.
        file1, file2: full-resolution source images.
        F: ``(3, 3)`` float64 GT F in pixels of the source images, x2ᵀ F x1 = 0.
        wh1, wh2: ``(W, H)`` of the source images.
    """

    group: str
    file1: str
    file2: str
    F: np.ndarray
    wh1: tuple[int, int]
    wh2: tuple[int, int]

    def entry_key(self) -> str:
        """Identity of the stored matches: both files (path, size, mtime) and the GT F they were filtered with."""
        h = hashlib.sha1()
        for f in (self.file1, self.file2):
            st = os.stat(f)
            h.update(f"{f}|{st.st_size}|{st.st_mtime_ns}|".encode())
        F = np.asarray(self.F, dtype=np.float64)
        h.update(np.round(F / max(np.linalg.norm(F), 1e-300), 12).tobytes())
        return h.hexdigest()[:20]


def match_pair(
    request: PointRequest, cfg: CorrespondenceConfig, image_size: int, features=None
) -> Points:
    """Full-resolution SIFT matches of one pair that agree with its GT F.

    Args:
        request: the pair.
        cfg: matching and filtering parameters.
        image_size: side of the resized images at which ``cfg.sed_threshold`` is measured when
            ``cfg.sed_resolution`` is ``resized`` (see module docstring).
        features: optional ``path -> (xy, desc)`` function, to reuse the features of an image shared by pairs.

    Returns:
        pts1, pts2: ``(N, 2)`` float32 full-resolution pixels (at most ``cfg.max_points``), most distinctive first.
    """
    if features is None:
        feat1 = sift_features(read_gray(request.file1), cfg.n_features)
        feat2 = sift_features(read_gray(request.file2), cfg.n_features)
    else:
        feat1, feat2 = features(request.file1), features(request.file2)
    pts1, pts2 = match_features(feat1, feat2, cfg.ratio, cfg.ratio_decay_every)
    if cfg.sed_resolution == "resized":
        A1 = resize_matrix(request.wh1, (image_size, image_size), dtype=torch.float64)
        A2 = resize_matrix(request.wh2, (image_size, image_size), dtype=torch.float64)
    else:
        A1 = A2 = None
    pts1, pts2 = filter_by_gt(request.F, pts1, pts2, cfg.sed_threshold, A1, A2)
    return pts1[: cfg.max_points], pts2[: cfg.max_points]


class _FeatureMemo:
    """SIFT features of the last few images: consecutive-frame pairs share an image with the previous pair."""

    def __init__(self, n_features: int, size: int = 4) -> None:
        self.n_features, self.size = n_features, size
        self.items: OrderedDict[str, tuple[np.ndarray, np.ndarray]] = OrderedDict()

    def __call__(self, path: str) -> tuple[np.ndarray, np.ndarray]:
        if path in self.items:
            self.items.move_to_end(path)
            return self.items[path]
        feat = sift_features(read_gray(path), self.n_features)
        self.items[path] = feat
        if len(self.items) > self.size:
            self.items.popitem(last=False)
        return feat


class LiveCorrespondences:
    """Correspondences computed anew for every item (``correspondences.cache: false``): SIFT on each access.

    Indexing ``[i]`` returns :func:`match_pair` of ``requests[i]``. Picklable, so it works in loader workers.
    """

    def __init__(self, requests: Sequence[PointRequest], cfg: CorrespondenceConfig, image_size: int) -> None:
        self.requests, self.cfg, self.image_size = list(requests), cfg, image_size

    def __len__(self) -> int:
        return len(self.requests)

    def __getitem__(self, i: int) -> Points:
        return match_pair(self.requests[i], self.cfg, self.image_size)


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "group"


def _digest(*arrays: np.ndarray) -> str:
    """The content digest a correspondence cache file holds beside its arrays (``digest``), checked on reading:
    the arrays' dtypes, shapes and bytes, in order."""
    h = hashlib.new(CACHE_DIGEST)
    for a in arrays:
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


class CorrespondenceCache:
    """Filtered SIFT matches of many pairs, one ``.npz`` per group (sequence) in ``cache_dir``.

    The file name holds a hash of every parameter that produced the matches (``cfg``'s matching parameters,
    ``image_size`` and the caller's ``key_params``, e.g. pairing and frame gap); inside, each pair's entry is
    keyed by :meth:`PointRequest.entry_key` (its two files with size and mtime, and its GT F), so a changed image
    or pose re-matches only the pairs it touches. Entries are added as new pairs are requested, so a file holds
    the pairs that any run has needed so far. Files are written through a temporary file and a rename, so an
    interrupted build never leaves a half-written cache, and hold the digest of their arrays (:func:`_digest`):
    a file whose points changed since (or without a digest) is matched again, with a warning. With ``cache_dir=None`` the matches live in memory only.

    Attributes:
        computed: pairs matched by this object so far (0 when everything came from the cache).
        loaded: pairs read from the cache.
    """

    def __init__(
        self,
        cache_dir: str | Path | None,
        tag: str,
        cfg: CorrespondenceConfig,
        image_size: int,
        key_params: Mapping | None = None,
    ) -> None:
        self.cache_dir = None if cache_dir is None else Path(cache_dir)
        self.tag, self.cfg, self.image_size = tag, cfg, image_size
        params = {**cfg.match_params(), "image_size": image_size, "format": CACHE_FORMAT, **dict(key_params or {})}
        self.params_key = hashlib.sha1(json.dumps(params, sort_keys=True, default=str).encode()).hexdigest()[:12]
        self._groups: dict[str, dict[str, Points]] = {}
        self.computed = self.loaded = 0

    def path(self, group: str) -> Path | None:
        """The cache file of ``group`` (``None`` without a cache folder)."""
        if self.cache_dir is None:
            return None
        return self.cache_dir / "correspondences" / f"{self.tag}-{_safe_name(group)}-{self.params_key}.npz"

    def _entries(self, group: str) -> dict[str, Points]:
        if group not in self._groups:
            self._groups[group] = self._read(self.path(group))
        return self._groups[group]

    @staticmethod
    def _read(path: Path | None) -> dict[str, Points]:
        if path is None or not path.is_file():
            return {}
        try:
            with np.load(path) as z:
                keys, offsets, pts1, pts2 = z["keys"], z["offsets"], z["pts1"], z["pts2"]
                recorded = str(z["digest"]) if "digest" in z else None
        except Exception as e:  # a damaged cache is rebuilt, never trusted
            log.warning("ignoring unreadable correspondence cache %s (%s); it will be rebuilt", path, e)
            return {}
        actual = _digest(keys, offsets, pts1, pts2)
        if recorded != actual:  # points changed since they were matched and stored: matched again
            log.warning("ignoring correspondence cache %s: %s; it will be rebuilt", path,
                        "no content digest in it" if recorded is None else
                        f"its content is not the one written with it ({CACHE_DIGEST} {actual[:12]}..., "
                        f"recorded {recorded[:12]}...)")
            return {}
        return {str(k): (pts1[a:b], pts2[a:b]) for k, a, b in zip(keys, offsets[:-1], offsets[1:], strict=True)}

    def lock_path(self, group: str) -> Path | None:
        """The lock file of ``group``'s cache file (held while the group is built; see :class:`BuildLock`)."""
        path = self.path(group)
        return None if path is None else path.with_name(f".{path.name}.lock")

    def _merge_stored(self, group: str) -> dict[str, Points]:
        """``group``'s entries, with those another run has written to its file since it was read."""
        entries = self._entries(group)
        for k, v in self._read(self.path(group)).items():
            entries.setdefault(k, v)
        return entries

    def _write(self, group: str) -> None:
        """Write ``group``'s entries, merged with those another run has written there since they were read.

        Called with the group's :class:`BuildLock` held, so the read-merge-write of one run is whole and runs that
        share the cache but need different pairs each add theirs.
        """
        path = self.path(group)
        if path is None:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        entries = self._merge_stored(group)
        keys = list(entries)
        lengths = [len(entries[k][0]) for k in keys]
        offsets = np.concatenate([[0], np.cumsum(lengths, dtype=np.int64)]).astype(np.int64)
        cat = lambda j: np.concatenate([entries[k][j] for k in keys]) if keys else np.zeros((0, 2), np.float32)  # noqa: E731
        arrays = {"keys": np.array(keys, dtype="U20"), "offsets": offsets, "pts1": cat(0).astype(np.float32),
                  "pts2": cat(1).astype(np.float32)}
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays, digest=np.array(_digest(*arrays.values())))
        os.replace(tmp, path)

    def _match_chunk(self, chunk: list[tuple[str, PointRequest]], done: dict[str, Points], stop: threading.Event,
                     bar: tqdm, lock: BuildLock | None = None) -> None:
        """Match ``(key, request)`` pairs into ``done`` one by one, until ``stop`` is set."""
        # one feature memo per contiguous chunk: neighbouring pairs share images
        features = _FeatureMemo(self.cfg.n_features)
        for key, request in chunk:
            if stop.is_set():
                return
            done[key] = match_pair(request, self.cfg, self.image_size, features)
            bar.update()
            if lock is not None:
                lock.beat()

    def _missing(self, group: str, idx: list[int], keys: list[str]) -> list[int]:
        """The indices of ``idx`` whose entry ``group`` lacks, one per distinct entry."""
        entries, seen, out = self._entries(group), set(), []
        for i in idx:
            if keys[i] not in entries and keys[i] not in seen:
                seen.add(keys[i])
                out.append(i)
        return out

    def get(self, requests: Sequence[PointRequest]) -> list[Points]:
        """Correspondences of every request (full-resolution pixels), matching and storing the missing ones.

        Missing pairs are matched with a progress bar, group by group. With a cache folder, each group is built
        under its :class:`BuildLock`: a run that needs a group another process is building waits for it and then
        matches only what is still missing, so concurrent runs never match the same pair twice. Each group's file
        is rewritten as soon as its pairs are done, and when the build stops early (a stop signal, whose handler
        raises in this thread while it waits, or a pair that fails), the threads stop after the pair each is on and the
        pairs finished so far are written: a re-run matches only the rest.
        """
        keys = [r.entry_key() for r in requests]
        missing: dict[str, list[int]] = {}
        for i, r in enumerate(requests):
            missing.setdefault(r.group, []).append(i)
        missing = {g: m for g, idx in missing.items() if (m := self._missing(g, idx, keys))}
        computed = 0
        if missing:
            n_threads = self.cfg.threads or min(8, os.cpu_count() or 1)
            with tqdm(total=sum(len(v) for v in missing.values()), desc=f"SIFT correspondences ({self.tag})",
                      unit="pair") as bar, ThreadPoolExecutor(n_threads) as pool:
                for group, idx in missing.items():
                    lock_path = self.lock_path(group)
                    lock = None if lock_path is None else BuildLock(
                        lock_path, self.cfg.lock_timeout, f"the correspondence cache {self.path(group)}",
                        "data.correspondences.lock_timeout")
                    with lock if lock is not None else contextlib.nullcontext():
                        if lock is not None:  # what another run built while this one waited is not matched again
                            self._merge_stored(group)
                            todo = self._missing(group, idx, keys)
                            bar.total -= len(idx) - len(todo)
                            bar.refresh()
                            idx = todo
                        if not idx:
                            continue
                        # OpenCV releases the GIL, so threads match contiguous chunks of pairs in parallel
                        chunks = [c.tolist() for c in np.array_split(np.array(idx), n_threads) if len(c)]
                        done: dict[str, Points] = {}
                        stop = threading.Event()
                        futures = [pool.submit(self._match_chunk, [(keys[i], requests[i]) for i in c], done, stop,
                                               bar, lock) for c in chunks]
                        try:
                            for future in futures:
                                future.result()
                        finally:
                            # A signal (the run's stop handler raises here), or a failed pair: the threads stop after
                            # the pair under way, and what was finished is written, so a re-run matches the rest only.
                            stop.set()
                            wait(futures)
                            self._entries(group).update(done)
                            if done:
                                self._write(group)
                            computed += len(done)
        self.computed += computed
        self.loaded += len(requests) - computed
        return [self._entries(r.group)[k] for r, k in zip(requests, keys, strict=True)]
