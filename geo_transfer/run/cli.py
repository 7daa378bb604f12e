"""Error handling shared by ``train.py`` and ``evaluate.py``: one ``error:`` line and exit status 2 for bad input,
whether Hydra finds it while composing the config (:func:`hydra_command`, :func:`composition_error`) or the run does
(:func:`run_main`), and the exit status of a sweep with failed jobs (:class:`SweepFailed`)."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf, open_dict

from geo_transfer.errors import ConfigError, GeoTransferError, report_user_error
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
    (exit status 1). In a multirun, a failed job has written its ``failed.json``; its error is logged and
    re-raised, so that Hydra records the job as failed, and the sweep goes on with the others
    (:class:`hydra_plugins.geo_transfer_launcher.sweeper.CountingSweeper` counts them at its end).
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
        else:
            sys.exit(report_user_error(e))
        raise
    except Exception:
        if multirun:
            log.exception("job %s failed", hc.job.num)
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
    if run_dir:  # what the run wrote there: an evaluation has no checkpoints/, a run with logger=none no tb/
        kept = ", ".join([METRICS_FILE, *(f"{d}/" for d in ("checkpoints", "tb") if (Path(run_dir) / d).is_dir())])
        lines += ["", f"run directory: {run_dir}  ({kept})"]
        if (Path(run_dir) / "tb").is_dir():
            lines.append(f"TensorBoard:   tensorboard --logdir {run_dir}/tb")
    return "\n".join(lines)


class CheckRunDirectory(Callback):
    """Stop with one ``error:`` line when the run (or sweep) directory cannot be written, before Hydra
    fails on it with a traceback, or when another live process runs in it (its ``run.lock``), or when ``evaluate.py``
    is given a training run's directory, before Hydra rewrites that run's ``.hydra/`` (``hydra.callbacks.run_dir`` in
    ``conf/hydra/default.yaml``)."""

    def on_run_start(self, config: DictConfig, **kwargs) -> None:
        self._check(config.hydra.run.dir, "hydra.run.dir")
        from geo_transfer.run.lock import RunLockedError, check_unlocked

        try:  # before Hydra rewrites .hydra/ and appends to train.log of the run in progress there
            check_unlocked(Path(config.hydra.run.dir))
        except RunLockedError as e:
            sys.exit(report_user_error(e))
        if OmegaConf.select(config, "hydra.job.config_name") == "eval":  # before Hydra writes .hydra/ and evaluate.log
            from geo_transfer.run.record import refuse_training_run_dir

            try:
                refuse_training_run_dir(Path(config.hydra.run.dir))
            except GeoTransferError as e:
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


# --- the command line around Hydra ------------------------------------------------------------------------------


class SweepFailed(GeoTransferError):
    """Jobs of a ``-m`` sweep failed (each has its ``failed.json``): the sweep exits with :attr:`status`, 2 when
    every failure was bad input (:class:`GeoTransferError`), 1 when any was a bug."""

    def __init__(self, message: str, status: int) -> None:
        super().__init__(message)
        self.status = status


def composition_errors() -> tuple[type[Exception], ...]:
    """What Hydra raises for a command line it cannot compose a config from: a misspelt key, config group or
    option, a value it cannot parse, a sweep given without ``-m``."""
    from hydra.errors import ConfigCompositionException, OverrideParseException

    return ConfigCompositionException, OverrideParseException


def composition_error(error: Exception) -> ConfigError:
    """Hydra's multi-line message of a composition error as one line: its config search path left out, a list of
    options (``Available options in 'backbone':`` and one per line) joined after its heading."""
    text = str(error).split("Config search path:")[0]
    parts: list[str] = []
    listing = False  # under a heading that ends with ":", the indented lines are its items
    for line in text.splitlines():
        item = line.strip()
        if not item:
            continue
        if listing and line[:1].isspace():
            if not item.startswith("_"):  # _defaults.yaml and the like: shared defaults, not options
                parts[-1] += (" " if parts[-1].endswith(":") else ", ") + item
            continue
        parts.append(item)
        listing = item.endswith(":")
    message = ""
    for part in parts:
        message += part if not message else (" " if message.endswith(".") else "; ") + part
    return ConfigError(message)


def hydra_command(main: Callable[[], object]) -> None:
    """Run a ``@hydra.main`` function as the command line (``train.py``, ``evaluate.py``).

    A config that cannot be composed (:func:`composition_errors`) gives one ``error:`` line and exit status 2,
    as every other bad input does, in place of Hydra's multi-line text and status 1; a sweep with failed jobs
    gives one line counting them and :attr:`SweepFailed.status`. Hydra has no hook for either: they are caught
    inside its ``run_and_report``, the one function through which it runs composition and the jobs, so that
    everything else keeps Hydra's reporting (a bug: its traceback, status 1).
    """
    from hydra._internal import utils

    report = utils.run_and_report
    errors = composition_errors()

    def run_and_report(func: Callable[[], object]) -> object:
        def run() -> object:
            try:
                return func()
            except errors as e:
                sys.exit(report_user_error(composition_error(e)))
            except SweepFailed as e:
                report_user_error(e)
                sys.exit(e.status)

        return report(run)

    utils.run_and_report = run_and_report
    try:
        main()
    finally:
        utils.run_and_report = report
