"""Error handling shared by ``train.py`` and ``evaluate.py``."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, open_dict

from geo_transfer.errors import GeoTransferError, report_user_error
from geo_transfer.run.lock import is_global_zero
from geo_transfer.run.record import METRICS_FILE

log = logging.getLogger("geo_transfer")

#: Errors that describe bad input (a path, a value, a file line): shown as one clear message. Only the
#: project's own type: any other exception (a ``KeyError``, a ``TypeError``) is a bug and keeps its traceback.
USER_ERRORS = (GeoTransferError,)


def run_main(fn: Callable[[DictConfig], dict], cfg: DictConfig) -> float | None:
    """Run ``fn(cfg)`` inside a Hydra job, with the run directory as ``paths.output_dir``.

    A single run that fails on bad input (:class:`geo_transfer.errors.GeoTransferError`) prints the
    message and exits with status 2; any other exception is a bug: it propagates with its traceback
    (exit status 1). In a multirun, a failed job has written its ``failed.json`` and the sweep goes on
    with the others.
    Returns the first test metric (for Hydra sweepers).
    """
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    hc = HydraConfig.get()
    with open_dict(cfg):
        cfg.paths.output_dir = hc.runtime.output_dir
    multirun = hc.mode == RunMode.MULTIRUN
    try:
        metrics = fn(cfg)
    except USER_ERRORS as e:
        _restore_finished_record()
        if multirun:
            log.error("job %s failed: %s", hc.job.num, e)
            return None
        sys.exit(report_user_error(e))
    except Exception:
        if multirun:
            log.exception("job %s failed", hc.job.num)
            return None
        raise
    _restore_finished_record()
    if not multirun and is_global_zero():
        print(summary(metrics))
    test = metrics.get("test", {})
    return next((v for k, v in test.items() if k != "loss"), None)


def summary(metrics: dict) -> str:
    """A short table of the test metrics beside every baseline, and where the outputs are."""
    test = {k: v for k, v in (metrics.get("test") or {}).items() if k != "loss"}
    baselines = metrics.get("baselines") or {}
    widths = {b: max(13, len(b) + 2) for b in baselines}  # a column as wide as its name: sift_magsac_full
    kw = max([16, *(len(k) + 2 for k in test)])  # and pose_skipped_small_t
    head = f"{'metric':<{kw}}{'model':>11}" + "".join(f"{b:>{widths[b]}}" for b in baselines)
    if baselines:
        ref = next(iter(baselines))
        head += f"   model/{ref}"
    lines = [
        f"\ntest on {metrics.get('data')} ({metrics.get('task')}), backbone {metrics.get('backbone')}, "
        f"{metrics.get('n_train')} training pairs, split {metrics.get('split')}, seed {metrics.get('seed')}",
        head,
        "-" * len(head),
    ]
    for k, v in test.items():
        row = f"{k:<{kw}}{v:>11.4g}" + "".join(f"{m.get(k, float('nan')):>{widths[b]}.4g}" for b, m in baselines.items())
        if baselines:
            r = baselines[ref].get(k)
            row += f"   {v / r:>.3f}" if r else "   -"
        lines.append(row)
    run_dir = metrics.get("run_dir")
    if run_dir:
        lines += ["", f"run directory: {run_dir}  (metrics.json, checkpoints/)",
                  f"TensorBoard:   tensorboard --logdir {run_dir}/tb"]
    return "\n".join(lines)


class CheckRunDirectory(Callback):
    """Stop with one ``error:`` line when the run (or sweep) directory cannot be written, before Hydra
    fails on it with a traceback, or when another live process runs in it (its ``run.lock``), before Hydra
    rewrites that run's ``.hydra/`` (``hydra.callbacks.run_dir`` in ``conf/hydra/default.yaml``)."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config.hydra.run.dir, "hydra.run.dir")
        from geo_transfer.run.lock import RunLockedError, check_unlocked

        try:  # before Hydra rewrites .hydra/ and appends to train.log of the run in progress there
            check_unlocked(Path(config.hydra.run.dir))
        except RunLockedError as e:
            sys.exit(report_user_error(e))
        _keep_finished_record(Path(config.hydra.run.dir), config.hydra.output_subdir)

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config.hydra.sweep.dir, "hydra.sweep.dir")

    @staticmethod
    def _check(path: str, key: str) -> None:
        from geo_transfer.errors import DataError
        from geo_transfer.run.prepare import writable_dir

        try:
            writable_dir(path, key, create=False)  # created by Hydra (its timestamp may differ by a second)
        except DataError as e:
            sys.exit(report_user_error(e))


#: ``.hydra/`` of a finished run whose directory this run re-uses: ``(metrics.json path, its bytes, {file: bytes})``.
_finished_record: tuple[Path, bytes, dict[Path, bytes]] | None = None


def _keep_finished_record(run_dir: Path, output_subdir: str | None) -> None:
    """Remember the ``.hydra/`` files of a finished run in ``run_dir`` before Hydra rewrites them.

    Hydra writes this run's config into ``<run dir>/.hydra/`` before any of our code runs. When the directory
    already holds a ``metrics.json`` and this run does not replace it (it is refused for another config, or
    skipped as done), :func:`_restore_finished_record` puts the finished run's files back, so the directory
    never contradicts its own result. Called from :meth:`CheckRunDirectory.on_run_start` (single runs).
    """
    global _finished_record
    _finished_record = None
    metrics = run_dir / METRICS_FILE
    if output_subdir is None or not metrics.is_file():
        return
    hydra_dir = run_dir / output_subdir
    files = {p: p.read_bytes() for p in hydra_dir.glob("*.yaml")} if hydra_dir.is_dir() else {}
    _finished_record = (metrics, metrics.read_bytes(), files)


def _restore_finished_record() -> None:
    """Put back the ``.hydra/`` files kept by :func:`_keep_finished_record` if ``metrics.json`` is unchanged."""
    global _finished_record
    if _finished_record is None:
        return
    metrics, before, files = _finished_record
    _finished_record = None
    try:
        if metrics.is_file() and metrics.read_bytes() == before:
            for path, data in files.items():
                path.write_bytes(data)
    except OSError as e:
        log.warning("could not restore %s: %s", metrics.parent, e)
