"""Running studies as sweeps: the authors' retry of runs that did not learn, and leaving completed jobs out (the launch
checks of a sweep job are :mod:`geo_transfer.run.prepare`).

An experiment sweep (``python train.py -m experiment=kitti_grid``) puts every job in
``<log_dir>/multiruns/<experiment>/<run name>``, where the run name (:func:`geo_transfer.run.naming.run_name`)
depends on the job's overrides only; any other ``-m`` sweep goes to ``<log_dir>/<task>/multiruns/<sweep>/<run name>``
(:func:`geo_transfer.run.naming.sweep_dir_name`). Running the same sweep again therefore finds the same directories,
and :func:`geo_transfer.run.resume.prepare_run` decides for each job whether it is skipped (``metrics.json``), resumed
(``checkpoints/last.ckpt``) or trained from scratch; :func:`split_completed` lets the submitit launchers leave the
completed jobs out of a submission.

Resuming gives the same final metrics as an uninterrupted run (on CPU; GPU kernels may not be
deterministic) because the training order and augmentation are pure functions of
``(seed, epoch, item)`` and the loader's position is stored in every checkpoint
(:class:`geo_transfer.data.pairs.base.TrainLoader`), and because checkpoints are written atomically
(:class:`geo_transfer.run.checkpoints.AtomicCheckpointIO`), so a job killed while saving still leaves its previous
``last.ckpt``.

The authors' retry rule (``retry.not_learning``, on under ``protocol=authors``): a job whose run met the authors'
not-learning criterion (``training.not_learning`` in its ``metrics.json``) is trained again, in the same job, with
the next seed of ``retry.seeds`` (the authors' ``SEED = [42, 300, 500]``), in the sibling directory
:func:`retry_dir`, until a seed learns or the list ends. Each attempt keeps its own ``metrics.json``; the retry
records ``retry_of``, so ``python -m geo_transfer.results --retries replace`` can show the tables with the failed
attempts replaced (the authors' means) and ``--retries first`` without the retries (docs/protocol.md says what that
does to a mean). A sweep run again skips every completed attempt and goes on where the chain stopped.

``python -m geo_transfer.run.sweeps plan experiment=<grid>`` sizes a sweep before it is submitted (:mod:`geo_transfer.run.plan`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, open_dict, read_write

from geo_transfer.run.record import completed_record

log = logging.getLogger(__name__)

# --- the authors' retry of runs that did not learn -------------------------------------------------------------


def next_seed(seeds: Sequence[int], seed: int) -> int | None:
    """The seed after ``seed`` in ``seeds`` (``None`` at the end, or when ``seed`` is not in the list)."""
    seeds = [int(s) for s in seeds]
    return seeds[seeds.index(int(seed)) + 1] if int(seed) in seeds[:-1] else None


def retry_dir(out: Path, seed: int) -> Path:
    """The directory of the retry of the run in ``out`` with ``seed``: its sibling ``<name>,seed=<seed>`` (a
    ``seed=`` already in the name is replaced), the directory ``-m ... seed=<seed>`` would give it."""
    parts = [p for p in out.name.split(",") if not p.startswith("seed=")]
    return out.parent / ",".join(sorted([*parts, f"seed={seed}"]))


def retry_not_learning(cfg: DictConfig, out: Path, metrics: dict[str, Any],
                       train: Callable[[DictConfig], dict[str, Any]]) -> dict[str, Any]:
    """``metrics`` of the run in ``out``, or, when it met the authors' not-learning criterion and ``retry.not_learning``
    is on, the metrics of its retry with the next seed of ``retry.seeds`` (``train`` trains it; it retries again in
    turn). A seed outside the list, or its end, ends the chain with a warning."""
    retry = cfg.get("retry") or {}
    if not retry.get("not_learning") or not (metrics.get("training") or {}).get("not_learning"):
        return metrics
    seed = next_seed(retry.get("seeds") or [], cfg.seed)
    if seed is None:
        log.warning("%s did not learn (the authors' criterion) with seed %s, the last of retry.seeds=%s: no retry",
                    out, cfg.seed, list(retry.get("seeds") or []))
        return metrics
    again = cfg.copy()
    target = retry_dir(out, seed)
    with open_dict(again):
        again.seed = seed
        again.retry_of = out.name
        again.paths.output_dir = str(target)  # the checkpoint callbacks' dirpath follows it (an interpolation)
    log.warning("%s did not learn (the authors' criterion): training it again with seed %d in %s", out, seed, target)
    return train(again)


# --- completed jobs before submission --------------------------------------------------------


def split_completed(
    config: DictConfig, config_loader: Any, job_overrides: Sequence[Sequence[str]], initial_job_idx: int = 0
) -> tuple[list[int], dict[int, Path]]:
    """Which jobs of a sweep batch still have to run, decided in the launching process.

    A job whose directory already holds a readable ``metrics.json`` (and that is not run with
    ``force=true``) is completed (:func:`geo_transfer.run.record.completed_record`): launchers that call this (``hydra/launcher=slurm``,
    ``submitit_local``) do not submit it, so it costs no cluster time. The job directory is
    ``hydra.sweep.dir / hydra.sweep.subdir`` of the job's composed config. When the subdir depends
    on the job's number (``${hydra.job.num}``), numbers shift once jobs are left out, so nothing is
    left out: every job is submitted and skips itself (:func:`geo_transfer.run.resume.prepare_run`).

    Args:
        config: the sweep's config (the launcher's ``self.config``, with its ``hydra`` node).
        config_loader: Hydra's config loader (``hydra_context.config_loader``).
        job_overrides: the overrides of each job of the batch.
        initial_job_idx: the number of the batch's first job.

    Returns:
        ``(pending, completed)``: indices into ``job_overrides`` of the jobs to submit, and
        ``{index: job directory}`` of the completed ones.
    """
    from hydra.core.hydra_config import HydraConfig

    pending: list[int] = []
    completed: dict[int, Path] = {}
    try:
        for i, overrides in enumerate(job_overrides):
            job = config_loader.load_sweep_config(config, list(overrides))
            dirs = []
            for num in (initial_job_idx + i, initial_job_idx + i + 1):  # the second shows a num-dependent subdir
                with read_write(job.hydra.job), open_dict(job.hydra.job):
                    job.hydra.job.num = num
                HydraConfig.instance().set_config(job)
                dirs.append(Path(str(job.hydra.sweep.dir)) / str(job.hydra.sweep.subdir))
            if dirs[0] != dirs[1]:
                return list(range(len(job_overrides))), {}
            record = None if job.get("force") else completed_record(dirs[0])
            if record is not None and record.config is not None:  # one without: the job says why it cannot run
                completed[i] = dirs[0]
            else:
                pending.append(i)
    finally:
        HydraConfig.instance().set_config(config)
    return pending, completed


if __name__ == "__main__":  # python -m geo_transfer.run.sweeps plan experiment=<grid>: see geo_transfer/run/plan.py
    from geo_transfer.run.plan import main

    raise SystemExit(main())
