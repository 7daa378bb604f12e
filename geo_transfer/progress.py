"""Progress of a long loop that runs before the first training step (rendering scenes, computing maps): a bar on
a terminal, else a log line with the rate at every tenth of the way, so a batch job's log shows it moving."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterable, Iterator
from typing import TypeVar

from tqdm import tqdm

T = TypeVar("T")


def progress(items: Iterable[T], total: int, what: str, unit: str, log: logging.Logger,
             sizes: Iterable[int] | None = None) -> Iterator[T]:
    """Yield ``items`` (``total`` ``unit`` in all), showing how far the loop is.

    Args:
        what: what is being done, e.g. ``"maps of the train pairs"``.
        sizes: how many ``unit`` each item counts for (1 each if ``None``), e.g. the pairs of a batch.
    """
    sizes = iter(sizes) if sizes is not None else None
    if sys.stderr.isatty():
        with tqdm(total=total, desc=what, unit=f" {unit}", dynamic_ncols=True, leave=False) as bar:
            for item in items:
                yield item
                bar.update(next(sizes) if sizes is not None else 1)
        return
    t0, done = time.monotonic(), 0
    step = max(1, total // 10) if total >= 50 else total  # a short loop: its end only
    next_report = step
    for item in items:
        yield item
        done += next(sizes) if sizes is not None else 1
        if done >= next_report or done == total:
            elapsed = max(time.monotonic() - t0, 1e-9)
            rate = done / elapsed
            log.info("%s: %d/%d %s, %.1f %s/s, %.0f s left", what, done, total, unit, rate, unit,
                     (total - done) / rate if rate > 0 else float("nan"))
            next_report = done + step
