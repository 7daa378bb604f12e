"""Running studies as sweeps: the launch checks, and leaving completed jobs out.

An experiment sweep (``python train.py -m experiment=kitti_grid``) puts every job in
``<log_dir>/multiruns/<experiment>/<run name>``, where the run name (:func:`geo_transfer.runs.run_name`)
depends on the job's overrides only; any other ``-m`` sweep goes to ``<log_dir>/<task>/multiruns/<sweep>/<run name>``
(:func:`geo_transfer.runs.sweep_dir_name`). Running the same sweep again therefore finds the same directories,
and :func:`geo_transfer.runs.prepare_run` decides for each job whether it is skipped (``metrics.json``), resumed
(``checkpoints/last.ckpt``) or trained from scratch; :func:`split_completed` lets the submitit launchers leave the
completed jobs out of a submission.

Resuming gives the same final metrics as an uninterrupted run (on CPU; GPU kernels may not be
deterministic) because the training order and augmentation are pure functions of
``(seed, epoch, item)`` and the loader's position is stored in every checkpoint
(:class:`geo_transfer.data.pairs.base.TrainLoader`), and because checkpoints are written atomically
(:class:`geo_transfer.checkpoints.AtomicCheckpointIO`), so a job killed while saving still leaves its previous
``last.ckpt``.

The authors' retry rule (``retry.not_learning``, on under ``protocol=authors``): a job whose run met the authors'
not-learning criterion (``training.not_learning`` in its ``metrics.json``) is trained again, in the same job, with
the next seed of ``retry.seeds`` (the authors' ``SEED = [42, 300, 500]``), in the sibling directory
:func:`retry_dir`, until a seed learns or the list ends. Each attempt keeps its own ``metrics.json``; the retry
records ``retry_of``, so ``python -m geo_transfer.results --retries replace`` can show the tables with the failed
attempts replaced (the authors' means) and ``--retries first`` without the retries (docs/protocol.md says what that
does to a mean). A sweep run again skips every completed attempt and goes on where the chain stopped.

``python -m geo_transfer.sweeps plan experiment=<grid>`` sizes a sweep before it is submitted (:mod:`geo_transfer.plan`).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict, read_write

from geo_transfer.errors import ConfigError
from geo_transfer.runs import completed_record

log = logging.getLogger(__name__)

# --- launching -------------------------------------------------------------------------------


def check_required(cfg: DictConfig) -> None:
    """Stop a run that lacks a value its experiment needs (the keys listed in ``cfg.required``).

    Raises:
        ConfigError: a listed key is missing, null or empty; the message says how to give it.
    """
    for key in cfg.get("required") or []:
        if OmegaConf.select(cfg, key, default=None) in (None, ""):
            raise ConfigError(f"{key} is required by this experiment: add {key}=... to the command line")


def check_ddp_launch(
    trainer_cfg: Mapping[str, Any], multirun: bool | None = None, env: Mapping[str, str] | None = None
) -> None:
    """Refuse a multi-process run that Lightning would start by re-running the command line.

    With ``strategy=ddp`` and no cluster manager, Lightning starts ranks 1.. by running the same
    command again; inside a ``-m`` sweep each rank would then run the whole sweep. SLURM (one task
    per GPU: ``hydra/launcher=slurm``) and ``torchrun`` start the ranks themselves, and
    ``strategy=ddp_spawn`` starts them from inside the job, so those are fine.

    Args:
        trainer_cfg: the ``trainer`` config (``strategy``, ``devices``, ``num_nodes``).
        multirun: whether this job is part of a ``-m`` sweep (``None``: ask Hydra).
        env: the environment (``None``: ``os.environ``).

    Raises:
        ConfigError: a local multirun job with a re-launching DDP strategy and several devices.
    """
    if multirun is None:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        multirun = HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    env = os.environ if env is None else env
    strategy = str(trainer_cfg.get("strategy", "auto"))
    devices = trainer_cfg.get("devices", 1)
    if isinstance(devices, (list, tuple)) or OmegaConf.is_list(devices):
        several = len(devices) > 1
    else:
        several = str(devices) in ("auto", "-1") or int(devices) > 1
    several = several or int(trainer_cfg.get("num_nodes", 1)) > 1
    # "auto" picks ddp for several devices; spawn, fork and notebook variants start ranks in-process
    relaunches = strategy == "auto" or (
        strategy.startswith("ddp") and not any(s in strategy for s in ("spawn", "fork", "notebook"))
    )
    managed = int(env.get("SLURM_NTASKS", "1")) > 1 or "TORCHELASTIC_RUN_ID" in env
    if multirun and several and relaunches and not managed:
        raise ConfigError(
            f"trainer.strategy={strategy} with trainer.devices={devices} inside a local -m sweep: Lightning would "
            "re-run the whole sweep in every rank. Use hydra/launcher=slurm (tasks_per_node = trainer.devices), "
            "or trainer.strategy=ddp_spawn for a local sweep, or run the job on its own without -m."
        )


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
    ``force=true``) is completed (:func:`geo_transfer.runs.completed_record`): launchers that call this (``hydra/launcher=slurm``,
    ``submitit_local``) do not submit it, so it costs no cluster time. The job directory is
    ``hydra.sweep.dir / hydra.sweep.subdir`` of the job's composed config. When the subdir depends
    on the job's number (``${hydra.job.num}``), numbers shift once jobs are left out, so nothing is
    left out: every job is submitted and skips itself (:func:`geo_transfer.runs.prepare_run`).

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
            if not job.get("force") and completed_record(dirs[0]) is not None:
                completed[i] = dirs[0]
            else:
                pending.append(i)
    finally:
        HydraConfig.instance().set_config(config)
    return pending, completed


if __name__ == "__main__":  # python -m geo_transfer.sweeps plan experiment=<grid>: see geo_transfer/plan.py
    from geo_transfer.plan import main

    raise SystemExit(main())
