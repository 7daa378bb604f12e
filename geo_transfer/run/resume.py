"""The skip/resume plan of a job: skipped (``metrics.json``), resumed (``checkpoints/last.ckpt``) or trained from
scratch (:func:`prepare_run`), with the config of a completed run or of a checkpoint compared with the new one
(:func:`config_differences`) before it is skipped or resumed.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from geo_transfer.errors import ConfigError
from geo_transfer.run.lock import is_global_zero
from geo_transfer.run.naming import flat_config, in_result
from geo_transfer.run.record import FAILED_FILE, INTERRUPTED_FILE, METRICS_FILE, completed_record
from geo_transfer.run.stored_config import upgrade

log = logging.getLogger(__name__)

LAST_CKPT = "last.ckpt"

#: Trainer keys that the epoch budget (:func:`geo_transfer.run.budget.apply_budget`) derives from ``budget``
#: when ``budget.mode=epochs``.
BUDGET_DERIVED = ("trainer.max_epochs", "trainer.max_steps", "trainer.check_val_every_n_epoch",
                  "trainer.val_check_interval")



# --- skip, resume or start afresh --------------------------------------------------------------


@dataclass(frozen=True)
class RunPlan:
    """What :func:`prepare_run` decided for a job.

    Attributes:
        metrics: the ``metrics.json`` of a completed job as a dict (:meth:`RunRecord.to_dict`; the job is
            skipped), else ``None``.
        resume_from: the checkpoint to resume training from, else ``None`` (train from scratch).
    """

    metrics: dict | None = None
    resume_from: Path | None = None



def config_differences(stored: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """The result-changing settings in which two resolved configs differ, as ``key: old -> new``.

    Keys matching :data:`NOT_IN_RESULT` are left out, and so are the trainer keys the budget derives
    (:data:`BUDGET_DERIVED`) when both configs train a ``budget.mode=epochs`` budget.
    """
    a, b = flat_config(stored), flat_config(new)
    exclude = BUDGET_DERIVED if a.get("budget.mode") == "epochs" and b.get("budget.mode") == "epochs" else ()
    diffs = []
    for key in sorted(set(a) | set(b)):
        if not in_result(key, exclude):
            continue
        if a.get(key, "<absent>") != b.get(key, "<absent>"):
            diffs.append(f"{key}: {a.get(key, '<absent>')} -> {b.get(key, '<absent>')}")
    return diffs


def _resumable(ckpt_dir: Path, config: Mapping | None) -> Path:
    """The newest checkpoint in ``ckpt_dir`` that can be read, ``last.ckpt`` first, checked against ``config``.

    Raises:
        CheckpointError: no checkpoint there can be read (the message says how to start over).
        ConfigError: the checkpoint was trained with other result-changing settings (named).
    """
    from geo_transfer.errors import CheckpointError
    from geo_transfer.run.stored_config import REQUESTED_KEY, load_checkpoint

    last = ckpt_dir / LAST_CKPT
    others = sorted((p for p in ckpt_dir.glob("*.ckpt") if p != last), key=lambda p: p.stat().st_mtime, reverse=True)
    problems = []
    for path in [last, *others]:
        try:
            ckpt = load_checkpoint(path, key="resume")
        except CheckpointError as e:
            log.warning("%s; trying the previous checkpoint", e)
            problems.append(str(e))
            continue
        stored = ckpt.get(REQUESTED_KEY)
        if config is not None and stored is not None:
            diffs = config_differences(stored, config)
            if diffs:
                raise ConfigError(
                    f"resume=true would continue {path}, which was trained with other settings ({'; '.join(diffs)}); "
                    f"give the checkpoint's values to resume it, or force=true to start over with these")
        check_moved(ckpt, path, ckpt_dir)
        if path != last:
            log.warning("resuming from %s instead of the damaged %s", path.name, last.name)
        return path
    raise CheckpointError(f"{problems[0]}; no other checkpoint in {ckpt_dir} can be resumed from: run again with "
                          f"force=true to train from scratch")


def check_moved(ckpt: Mapping[str, Any], path: Path, ckpt_dir: Path) -> None:
    """Resuming a run whose directory was moved or copied: the checkpoints its best-checkpoint record names must
    be in ``ckpt_dir`` now (the record is then moved along: :class:`geo_transfer.run.checkpoints.RestoreCheckpointPaths`).

    Raises:
        CheckpointError: a checkpoint the record names is missing (the message names it and the way out).
    """
    from geo_transfer.errors import CheckpointError
    from geo_transfer.run.checkpoints import missing_after_move, moved_checkpoint_states

    here = os.path.realpath(ckpt_dir)
    moved = moved_checkpoint_states(dict(ckpt), here)
    if not moved:
        return
    was = sorted({str(state["dirpath"]) for state in moved.values()})
    missing = missing_after_move(dict(ckpt), here)
    if missing:
        raise CheckpointError(
            f"resume=true would continue {path}, written in {', '.join(was)}, whose best-checkpoint record names "
            f"{', '.join(Path(p).name for p in missing)}, not in {here}: move or copy the whole run directory, or "
            f"force=true to train from scratch")
    log.info("%s was written in %s: its best-checkpoint record moves along to %s", path.name, ", ".join(was), here)


def prepare_run(out: Path, ckpt_dir: Path, *, force: bool = False, resume: bool = False,
                config: Mapping[str, Any] | None = None) -> RunPlan:
    """Decide whether a job is skipped, resumed or trained from scratch, and clean up accordingly.

    - ``metrics.json`` present: the job completed; it is returned without training (``force=true`` re-runs); a
      ``metrics.json`` without a config (``evaluate.py``'s) is refused, never taken for this job's result;
    - ``checkpoints/last.ckpt`` present and ``resume=true`` (the default): the job was interrupted (killed,
      timed out, preempted, failed); training resumes from that checkpoint;
    - otherwise the job trains from scratch, after removing checkpoints an earlier attempt left behind.

    Args:
        out: the job's directory (``metrics.json``, ``failed.json``).
        ckpt_dir: where its checkpoints are written (``best.ckpt``, ``last.ckpt``).
        force: discard earlier results (``metrics.json``, checkpoints) and train from scratch.
        resume: resume from ``ckpt_dir/last.ckpt`` when it exists (from the newest readable checkpoint
            there when ``last.ckpt`` is damaged).
        config: the new run's resolved config. A completed job whose ``metrics.json`` records another
            config, or a checkpoint trained with another one, is refused rather than skipped or resumed
            (:func:`config_differences` names the keys); ``force=true`` starts over.

    Resuming rebuilds the network from the run's own config, which this check has found equal to the
    checkpoint's in every result-changing key; nothing is taken from the checkpoint's config.

    Starting from scratch removes the checkpoints of an earlier attempt: Lightning would otherwise
    write ``last-v1.ckpt`` beside a stale ``last.ckpt``, and a later resume would pick the stale one.
    Temporary files of an interrupted checkpoint write are removed. Only rank 0 touches files; every
    rank returns the same plan.

    Raises:
        ConfigError: the stored result or checkpoint belongs to another config.
        CheckpointError: every checkpoint to resume from is damaged.
    """
    metrics_path = out / METRICS_FILE
    if force:
        if is_global_zero():
            metrics_path.unlink(missing_ok=True)
    else:
        record = completed_record(out)
        if record is not None and record.config is None and config is not None:
            raise ConfigError(
                f"{out} already holds a {METRICS_FILE} without a config (an evaluate.py record, or one written before "
                f"records held their config): it cannot be compared with this run, so it is neither skipped nor "
                f"replaced; give another run directory, or force=true to discard that result and train this config")
        if record is not None:
            diffs = config_differences(upgrade(record.config), config) if config else []
            if diffs:
                raise ConfigError(
                    f"{out} already holds the result of another config ({'; '.join(diffs)}); give another run "
                    f"directory, or force=true to discard that result and train this config")
            return RunPlan(metrics=record.to_dict())
    if ckpt_dir.is_dir() and is_global_zero():
        for tmp in ckpt_dir.glob(".*.tmp"):  # left by a write that was killed (see AtomicCheckpointIO)
            log.warning("removing %s, left by an interrupted checkpoint write", tmp)
            tmp.unlink(missing_ok=True)
    last = ckpt_dir / LAST_CKPT
    if resume and not force and last.is_file():
        return RunPlan(resume_from=_resumable(ckpt_dir, config))
    stale = sorted(ckpt_dir.glob("*.ckpt")) if ckpt_dir.is_dir() else []
    if stale and is_global_zero():
        log.warning("training %s from scratch: removing %s", out, ", ".join(p.name for p in stale))
        for p in stale:
            p.unlink(missing_ok=True)
    return RunPlan()




def start_attempt(run_dir: Path) -> None:
    """Remove the records of an earlier attempt of this run (``failed.json``, ``interrupted.json``); rank 0 only."""
    if is_global_zero():
        for name in (FAILED_FILE, INTERRUPTED_FILE):
            (Path(run_dir) / name).unlink(missing_ok=True)
