"""Few-shot training subsets: nested across sizes, disjoint across splits.

The training pool is first divided into ``n_splits`` disjoint *parts* (randomly, or as contiguous
chunks of each sequence for KITTI: the paper's parts are equal and disjoint; contiguous is ours, like the
authors' head / mid / tail windows). Split ``s`` of size ``n`` is the first ``n``
items of a fixed, seeded permutation of part ``s``. Hence, for one split, the subset of size 32 is
contained in the subset of size 64, and subsets of different splits never share an item, whatever
their sizes. The permutation depends on ``subset_seed`` only, not on the training seed, so runs
that vary the seed train on the same pairs. Every data module takes its training subset through
:func:`subset_windows` (:meth:`geo_transfer.data.pairs.base.PairDataModule.train_subset`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from geo_transfer.errors import ConfigError


def random_parts(n_items: int, n_parts: int, seed: int = 0) -> list[np.ndarray]:
    """Partition ``range(n_items)`` into ``n_parts`` disjoint random parts of (nearly) equal size."""
    if n_parts < 1:
        raise ConfigError(f"n_splits must be >= 1, got {n_parts}")
    perm = np.random.default_rng([seed, 0x5EED]).permutation(n_items)
    return [np.sort(p) for p in np.array_split(perm, n_parts)]


def contiguous_parts(group_sizes: Sequence[int], n_parts: int) -> list[np.ndarray]:
    """Cut each group (e.g. a sequence) into ``n_parts`` equal contiguous chunks; part ``j`` takes chunk ``j`` of every group.

    Items are numbered consecutively across groups in the given order. Contiguous chunks keep
    neighbouring, nearly identical video frames inside one part, so splits are really disjoint.
    """
    if n_parts < 1:
        raise ConfigError(f"n_splits must be >= 1, got {n_parts}")
    parts: list[list[np.ndarray]] = [[] for _ in range(n_parts)]
    offset = 0
    for size in group_sizes:
        for j, chunk in enumerate(np.array_split(np.arange(offset, offset + size), n_parts)):
            parts[j].append(chunk)
        offset += size
    return [np.concatenate(p) if p else np.empty(0, dtype=np.int64) for p in parts]


def few_shot_subset(parts: Sequence[np.ndarray], n: int | None, split: int, seed: int = 0) -> np.ndarray:
    """Indices of the ``n``-item training subset of ``split``.

    Args:
        parts: disjoint parts of the training pool (see :func:`random_parts`, :func:`contiguous_parts`).
        n: subset size; ``None`` (or ``-1``) takes the whole part.
        split: which part, ``0 <= split < len(parts)``.
        seed: ``subset_seed`` of the permutation inside the part.

    Raises:
        ConfigError: ``split`` out of range, or ``n`` larger than the part.
    """
    if not 0 <= split < len(parts):
        raise ConfigError(f"data.split={split} is out of range: expected 0 <= split < data.n_splits={len(parts)}")
    part = np.asarray(parts[split])
    order = part[np.random.default_rng([seed, split]).permutation(len(part))]
    if n is None or n == -1:
        return order
    if n < 1:
        raise ConfigError(f"data.n={n}: expected a positive number of training pairs (or null for all)")
    if n > len(order):
        raise ConfigError(
            f"data.n={n} is larger than the {len(order)} training pairs available in split {split} "
            f"(the pool of {sum(len(p) for p in parts)} is divided into {len(parts)} disjoint splits); "
            f"use data.n <= {len(order)} or fewer splits (data.n_splits)"
        )
    return order[:n]


# --- contiguous windows (data.subset_mode=window) ------------------------------------------------

SUBSET_MODES = ("window", "random")
ANCHORS = ("head", "middle", "tail")


def window_anchor(split: int, n_splits: int) -> str:
    """Where the windows of ``split`` start growing: ``head`` (first split), ``tail`` (last), else ``middle``.

    With three splits this is the authors' ``PART`` = head / mid / tail of every training sequence.
    """
    if not 0 <= split < n_splits:
        raise ConfigError(f"data.split={split} is out of range: expected 0 <= split < data.n_splits={n_splits}")
    return "head" if split == 0 else "tail" if split == n_splits - 1 else "middle"


def window_growth_order(length: int, anchor: str) -> np.ndarray:
    """``(length,)`` positions ``0..length-1`` in the order they join a window that grows from ``anchor``.

    For every ``L``, ``order[:L]`` is one contiguous run of ``L`` positions: the first ``L`` (``head``), the
    last ``L`` (``tail``) or the run ``[c - L // 2, c - L // 2 + L)`` centred on ``c = length // 2``
    (``middle``, the authors' ``mid_start = len // 2 - L // 2``). Windows of a growing ``L`` are nested.
    """
    if anchor not in ANCHORS:
        raise ConfigError(f"window anchor {anchor!r}: expected one of {ANCHORS}")
    if anchor == "head":
        return np.arange(length)
    if anchor == "tail":
        return np.arange(length)[::-1].copy()
    c, order = length // 2, []
    for L in range(1, length + 1):
        start = c - L // 2
        # the window of L - 1 was [c - (L - 1) // 2, ...): the new position is at its left or its right end
        order.append(start if start < c - (L - 1) // 2 else start + L - 1)
    return np.asarray(order, dtype=np.int64)


def proportional_quotas(sizes: Sequence[int], n: int) -> np.ndarray:
    """Split ``n`` items over groups in proportion to ``sizes``, at most ``sizes[g]`` each.

    Seats are handed out one at a time to the group with the largest ``size / (quota + 0.5)``
    (Sainte-Laguë), ties to the first group, so the quotas for ``n + 1`` are those for ``n`` plus
    one: subsets built from them are nested across ``n``.

    Raises:
        ConfigError: ``n`` is negative or larger than ``sum(sizes)``.
    """
    sizes = np.asarray(sizes, dtype=np.int64)
    if n < 0 or n > sizes.sum():
        raise ConfigError(f"cannot take {n} items from groups of sizes {sizes.tolist()} (total {int(sizes.sum())})")
    quotas = np.zeros(len(sizes), dtype=np.int64)
    for _ in range(n):
        priority = np.where(quotas < sizes, sizes / (quotas + 0.5), -1.0)
        quotas[int(np.argmax(priority))] += 1
    return quotas


def group_runs(part: np.ndarray, group_of: Sequence) -> list[np.ndarray]:
    """Cut a part's sorted item indices into runs of one group each (``group_of[i]``: item ``i``'s sequence)."""
    runs: list[list[int]] = []
    last = object()
    for i in np.sort(np.asarray(part)):
        if group_of[int(i)] != last:
            runs.append([])
            last = group_of[int(i)]
        runs[-1].append(int(i))
    return [np.asarray(r, dtype=np.int64) for r in runs]


def window_orders(parts: Sequence[np.ndarray], group_of: Sequence, split: int) -> list[np.ndarray]:
    """Per sequence of part ``split``, its item indices in the order they join that sequence's window.

    Taking the first ``q`` items of each order (``q`` from :func:`proportional_quotas`) gives one contiguous
    window per sequence, anchored as :func:`window_anchor` says.
    """
    anchor = window_anchor(split, len(parts))
    return [run[window_growth_order(len(run), anchor)] for run in group_runs(parts[split], group_of)]


# --- the training subset of a data module ---------------------------------------------------------


class Window(NamedTuple):
    """One run of a training subset: it takes the first ``quota`` items of ``order``.

    Attributes:
        order: ``(L,)`` int64 item indices in the order they join the subset.
        quota: how many of them the subset takes. The items after them replace, one at a time, taken items that
            turn out unusable (F pairs with too few correspondences), so the subset stays nested across ``n``.
    """

    order: np.ndarray
    quota: int


def subset_windows(
    parts: Sequence[np.ndarray],
    n: int | None,
    split: int,
    seed: int = 0,
    mode: str = "random",
    group_of: Sequence | None = None,
) -> list[Window]:
    """The ``n``-item training subset of ``split``, as the windows it is taken from.

    Args:
        parts: disjoint parts of the training pool (see :func:`random_parts`, :func:`contiguous_parts`).
        n: subset size; ``None`` (or ``-1``) takes the whole part.
        split: which part, ``0 <= split < len(parts)``.
        seed: ``subset_seed`` of the permutation inside the part (``random`` only).
        mode: ``random``: one window, the seeded permutation of the part (:func:`few_shot_subset`), quota ``n``;
            ``window``: one window per group of the part (:func:`window_orders`), quotas in proportion to the
            groups' sizes summing to ``n`` (:func:`proportional_quotas`).
        group_of: ``group_of[i]``: the group (sequence) of item ``i``; needed by ``window``.

    Raises:
        ValueError: ``split`` out of range, ``n`` larger than the part, an unknown ``mode``, or ``window``
            without groups.
    """
    few_shot_subset(parts, n, split, seed)  # raises early for a bad n or split
    if mode not in SUBSET_MODES:
        raise ConfigError(f"data.subset_mode={mode!r}: expected one of {SUBSET_MODES}")
    if mode == "random":
        order = few_shot_subset(parts, None, split, seed)
        return [Window(order, len(order) if n is None or n == -1 else int(n))]
    if group_of is None:
        raise ConfigError("data.subset_mode=window takes contiguous frames of sequences; this data has none, "
                         "use data.subset_mode=random")
    orders = window_orders(parts, group_of, split)
    lengths = [len(o) for o in orders]
    quotas = proportional_quotas(lengths, sum(lengths) if n is None or n == -1 else int(n))
    return [Window(o, int(q)) for o, q in zip(orders, quotas, strict=True)]


def subset_indices(windows: Sequence[Window]) -> np.ndarray:
    """``(n,)`` int64: the subset without replacements, the first ``quota`` items of each window in turn."""
    return np.concatenate([w.order[: w.quota] for w in windows]).astype(np.int64, copy=False)
