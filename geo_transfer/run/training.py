"""Train, test and evaluate from a composed config; ``train.py`` and ``evaluate.py`` are thin
Hydra wrappers around :func:`train` and :func:`evaluate`, which tests call directly.

A run directory is complete when it holds ``metrics.json``; that file is written last, atomically.
A run that raises leaves ``failed.json`` (exception, traceback, config) instead, one stopped by a signal
``interrupted.json`` (:mod:`geo_transfer.run.preemption`). The records and their schema are
:mod:`geo_transfer.run.record`, the run directory's lock :mod:`geo_transfer.run.lock`, the skip/resume plan
:mod:`geo_transfer.run.resume`; every check and change of the config is made before any data is read
(:func:`geo_transfer.run.prepare.prepare_config`), and every training run also stops on a non-finite value
(:mod:`geo_transfer.run.finite`).
"""

from __future__ import annotations

import logging
import os
import time
import traceback
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from geo_transfer.baselines import baseline_names, score_baselines
from geo_transfer.data.commands.check import check_run_data
from geo_transfer.errors import ConfigError, DataError
from geo_transfer.models.backbones import weights_record
from geo_transfer.models.lora import is_adapter_parameter, load_plain_state, merge_lora
from geo_transfer.models.module import GeoTransferModule
from geo_transfer.run import budget, resume, sweeps
from geo_transfer.run.checkpoints import AtomicCheckpointIO, FinalCheckpoint, RestoreCheckpointPaths
from geo_transfer.run.finite import StopOnNonFinite
from geo_transfer.run.lock import RunLock, is_global_zero
from geo_transfer.run.maps_cache import cache_maps
from geo_transfer.run.preemption import RunInterrupted, StopOnSignal, cluster_plugins
from geo_transfer.run.prepare import prepare_config
from geo_transfer.run.record import (
    FAILED_FILE,
    METRICS_FILE,
    FailureRecord,
    RunRecord,
    UnwrittenRecordError,
    refuse_training_run_dir,
)
from geo_transfer.run.stored_config import CONFIG_KEY, ConfigInCheckpoint, load_checkpoint, model_config
from geo_transfer.run.tensorboard import ValPanels

log = logging.getLogger(__name__)


def build_module(cfg: DictConfig, pretrained: bool | None = None) -> GeoTransferModule:
    """The LightningModule of ``cfg`` (``pretrained`` overrides ``backbone.pretrained``, e.g. when
    the weights will come from a checkpoint anyway)."""
    backbone = OmegaConf.to_container(cfg.backbone, resolve=True)
    if pretrained is not None:
        backbone["pretrained"] = pretrained
    return GeoTransferModule(
        backbone=backbone,
        encoder=OmegaConf.to_container(cfg.encoder, resolve=True),
        task=OmegaConf.to_container(cfg.task, resolve=True),
        optim=OmegaConf.to_container(cfg.optim, resolve=True),
        finetune=cfg.get("finetune", "full"),
        panel_pairs=cfg.get("panel_pairs", 4),
        compile=bool(cfg.get("model", {}).get("compile", False)),
        lora=OmegaConf.to_container(cfg.lora, resolve=True) if cfg.get("lora") is not None else None,
        scheduler=OmegaConf.to_container(cfg.scheduler, resolve=True) if cfg.get("scheduler") is not None else None,
    )


def source_network_state(init: dict, cfg: DictConfig) -> dict[str, Any]:
    """The weights of a cross-domain run's source network (``init_ckpt``), without adapters: a ``finetune=lora``
    source's adapters are folded into the weights they adapt (:func:`geo_transfer.models.lora.merge_lora`, on the
    source network rebuilt from its stored config), so any run starts from the function the source computed, and
    a ``finetune=lora`` run puts new adapters on top.

    Args:
        init: the source checkpoint, as read (``state_dict`` and the stored config).
        cfg: this run's config (its paths; the network comes from the stored config).
    """
    state = init["state_dict"]
    if not any(is_adapter_parameter(k) for k in state):
        return state
    with torch.random.fork_rng():  # building the source draws initial weights: not from this run's generator
        source = build_module(model_config(init[CONFIG_KEY], cfg.copy(), "evaluate"), pretrained=False)
    source.load_state_dict(state)
    merged = merge_lora(source.backbone)
    log.info("init_ckpt: %d LoRA adapters of the source folded into its weights", merged)
    return source.state_dict()


def _instantiate_all(group: DictConfig | None) -> list:
    if not group:
        return []
    return [instantiate(c) for c in group.values() if c is not None and "_target_" in c]


def describe_run(cfg: DictConfig, dm, model: GeoTransferModule) -> dict[str, Any]:
    """The identifying fields of ``metrics.json`` (everything but the numbers), as :class:`RunRecord` arguments."""
    d = dm.describe()
    return {
        "task": cfg.task.name,
        "data": d["data"],
        "pairing": d.get("pairing"),
        "backbone": cfg.backbone.name,
        "family": model.backbone.family,
        "n_train": d["n_train"],
        "split": d["split"],
        "seed": cfg.seed,
        "freeze_blocks": cfg.backbone.get("freeze_blocks", 0),
        "frozen": cfg.backbone.get("frozen", False),
        "finetune": cfg.get("finetune", "full"),
        "lora": model.lora_record,
        "encoder": {"inputs": cfg.encoder.inputs, "features": cfg.encoder.features},
        "source": cfg.get("source"),
        "zero_shot": bool(cfg.get("zero_shot", False)),
        "params": model.param_counts(),
        # backbone.pretrained as configured, and the file (path, sha256) the backbone weights were read from
        "weights": {"pretrained": bool(cfg.backbone.get("pretrained", False)),
                    **weights_record(model.backbone, cfg.get("init_ckpt") or cfg.get("ckpt_path"))},
        **skipped_pairs(d),
    }


def skipped_pairs(described: dict[str, Any]) -> dict[str, Any]:
    """``{"skipped_pairs": {...}}``: the pairs a data module left out at setup and why (e.g. ``degenerate``:
    a baseline under ``data.min_baseline``, too little translation for an F or a pose direction; ``no_points``,
    per stage ``no_points_test``: too few correspondences consistent with the GT F); empty if none. F data also
    gives ``test_skipped_no_points`` (test pairs left out of every score, model and baselines alike) and
    ``subset_mode``."""
    counts = {k[len("skipped_"):]: v for k, v in described.items() if k.startswith("skipped_")}
    out: dict[str, Any] = {"skipped_pairs": counts} if counts else {}
    out.update({k: described[k] for k in ("test_skipped_no_points", "subset_mode", "ratio") if k in described})
    return out


def _overrides() -> list[str]:
    from hydra.core.hydra_config import HydraConfig

    return list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else []


def train(cfg: DictConfig) -> dict[str, Any]:
    """Train, test the best checkpoint, score the baselines and write ``metrics.json``.

    Returns the ``metrics.json`` content. On error, writes ``failed.json`` and re-raises; on a stop signal,
    writes ``last.ckpt`` and ``interrupted.json`` and raises :class:`~geo_transfer.run.preemption.RunInterrupted`
    (exit status 128 + the signal). A run whose directory already holds ``metrics.json`` returns it without
    training (``force=true`` re-runs); with ``resume=true`` an interrupted run continues from its
    ``last.ckpt`` (see :func:`geo_transfer.run.resume.prepare_run`). Another live process in the directory is refused
    (:class:`~geo_transfer.run.lock.RunLock`). Only rank 0 writes files. The config is checked and changed before any
    data is read (:func:`~geo_transfer.run.prepare.prepare_config`); only the budget's epochs wait for the size of the
    training set.
    """
    out = Path(cfg.paths.output_dir)
    ckpt_dir = Path(OmegaConf.select(cfg, "callbacks.checkpoint.dirpath", default=None) or out / "checkpoints")
    pristine = cfg.copy()  # a retry (sweeps.retry_not_learning) starts from the config as given, not as adapted
    # One process at a time in a run directory; a stop signal saves last.ckpt and leaves interrupted.json.
    with RunLock(out), StopOnSignal(out, ckpt_dir / resume.LAST_CKPT) as stop:
        metrics = _train_locked(cfg, out, ckpt_dir, stop)
    # after the lock is released: a retry trains in a directory of its own (sweeps.retry_dir)
    return sweeps.retry_not_learning(pristine, out, metrics, train)


def _train_locked(cfg: DictConfig, out: Path, ckpt_dir: Path, stop: StopOnSignal) -> dict[str, Any]:
    try:
        prepared = prepare_config(cfg, "fit", _overrides(), read_init=False)  # a completed run needs no source
    except Exception as e:
        if not (out / METRICS_FILE).exists():
            _record_failure(out, cfg, e)
        raise
    requested = prepared.requested  # before the run adapted it (init_ckpt; the budget's epochs)
    plan = resume.prepare_run(out, ckpt_dir, force=bool(cfg.get("force")), resume=bool(cfg.get("resume")),
                              config=requested)
    if plan.metrics is not None:
        log.info("%s already holds metrics.json: skipped (force=true re-runs it)", out)
        return plan.metrics
    log.info("run %s: pid %d on %s%s", out, os.getpid(), os.uname().nodename,
             f", resuming from {plan.resume_from}" if plan.resume_from else "")
    resume.start_attempt(out)  # failed.json, interrupted.json of an earlier attempt of this run
    try:
        prepared.read_init()  # a cross-domain run's source, before any data is read
        return _train(cfg, out, plan.resume_from, requested, guards=[stop, *run_guards()], init=prepared.init)
    except (KeyboardInterrupt, SystemExit) as e:
        # Not a failure: stopped by a signal (RunInterrupted, which wrote interrupted.json), or by submitit after
        # requeueing a job. No failed.json: the results list the job as interrupted until it resumes.
        log.warning("run %s interrupted (%s): re-running it resumes from its last checkpoint", out,
                    e if isinstance(e, RunInterrupted) else type(e).__name__)
        raise
    except BaseException as e:
        _record_failure(out, cfg, e)
        raise


def _record_failure(out: Path, cfg: DictConfig, e: BaseException) -> None:
    """Write ``failed.json`` (rank 0; nothing when the directory cannot be written), with the test result of a run
    whose ``metrics.json`` could not be written (:class:`~geo_transfer.run.record.UnwrittenRecordError`)."""
    if not is_global_zero():
        return
    try:
        FailureRecord(exception=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(), overrides=_overrides(),
                      config=OmegaConf.to_container(cfg, resolve=False),
                      result=e.result if isinstance(e, UnwrittenRecordError) else None).write(out)
    except (OSError, DataError) as err:  # DataError: a full disk
        log.warning("cannot write %s: %s", out / FAILED_FILE, err)


def run_guards() -> list[L.Callback]:
    """The callbacks every training run carries besides its config's: stop on a non-finite value, resume the
    best-checkpoint bookkeeping of a run directory that was moved or copied, and save ``last.ckpt`` of the weights
    at the end of training (after the non-finite check of the end)."""
    return [StopOnNonFinite(), RestoreCheckpointPaths(), FinalCheckpoint()]


def _train(cfg: DictConfig, out: Path, resume_from: Path | None = None, requested: dict | None = None,
           guards: list[L.Callback] = (), init: dict | None = None) -> dict[str, Any]:
    t0 = time.time()
    L.seed_everything(cfg.seed, workers=True)
    # Build data and model before anything is written or trained.
    dm = instantiate(cfg.data)
    dm.prepare_data()
    check_run_data(dm)  # the files this run reads, before any cache is built
    dm.setup("fit")
    budget.apply_budget(cfg, dm.n_train)
    stopping = budget.budget_callbacks(cfg, dm.n_train)
    model = build_module(cfg, pretrained=False if init is not None else None)
    if init is not None:  # the source run's weights, without its optimizer state
        load_plain_state(model, source_network_state(init, cfg), f"init_ckpt={cfg.init_ckpt}")
        log.info("initialised from %s (trained on %s)", cfg.init_ckpt, cfg.source)
    if cfg.model.get("cache_maps"):  # after the init checkpoint: the maps of the backbone that trains
        cache_maps(cfg, model, dm)
    counts = model.param_counts()
    log.info("parameters: backbone %s, trainable %s, total %s", f"{counts['backbone']:,}",
             f"{counts['trainable']:,}", f"{counts['total']:,}")

    loggers = _instantiate_all(cfg.get("logger"))
    callbacks = [*_instantiate_all(cfg.get("callbacks")), *stopping, ConfigInCheckpoint(cfg, requested), ValPanels(),
                 *guards]
    if not loggers:  # nothing to monitor learning rates into
        callbacks = [c for c in callbacks if not isinstance(c, L.pytorch.callbacks.LearningRateMonitor)]
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers or False,
                                     plugins=[AtomicCheckpointIO(), *cluster_plugins()])
    for lg in loggers:
        lg.log_hyperparams(_flat_hparams(cfg))

    if cfg.get("zero_shot"):
        log.info("zero-shot: no training")
    else:
        trainer.fit(model, datamodule=dm, ckpt_path=str(resume_from) if resume_from else None)

    ckpt = _test_checkpoint(cfg, trainer)
    test = run_test(trainer, model, dm, ckpt, cfg.test.get("passes", 1))
    record = RunRecord(test=test, **describe_run(cfg, dm, model))
    record.val_best = _val_best(trainer)
    record.training = stopping[0].record() if stopping else None
    record.retry_of = cfg.get("retry_of")
    record.baselines = (
        baselines_over_passes(model.task, dm, baseline_names(cfg), cfg.test.get("passes", 1)) if cfg.test.baselines else {}
    )
    record.checkpoint, record.overrides, record.run_dir = ckpt, _overrides(), str(out.resolve())
    record.wall_time_s = round(time.time() - t0, 2)
    record.config = requested  # what a later run in this directory is compared with before it is skipped
    for lg in loggers:
        lg.log_hyperparams(_flat_hparams(cfg), {f"hp/{k}": v for k, v in test.items()})
        lg.finalize("success")
    if trainer.is_global_zero:  # under DDP every rank gets here with the same reduced metrics
        log.info("wrote %s", record.write(out))
    return record.to_dict()


def _val_best(trainer: L.Trainer) -> dict[str, float] | None:
    """``{metric: value}``: the best validation value of the monitored checkpoint callback (``val/sed`` gives
    ``sed``), the score of the checkpoint ``test.ckpt=best`` tests; ``None`` when nothing was validated."""
    for cb in trainer.checkpoint_callbacks:
        if cb.monitor and cb.best_model_score is not None:
            return {cb.monitor.split("/", 1)[-1]: float(cb.best_model_score)}
    return None


def over_test_crops(dm, passes: int, fn) -> list:
    """``fn()`` once per pass, pass ``p`` seeing the test pairs under seeded random crop ``p``."""
    runs, before = [], dm.test_set.crop_seed
    try:
        for p in range(passes):
            dm.test_set.crop_seed = dm.eval_seed + 1000 + p
            runs.append(fn())
    finally:
        dm.test_set.crop_seed = before
    return runs


def run_test(trainer: L.Trainer, model: GeoTransferModule, dm, ckpt: str | None, passes: int = 1) -> dict[str, float]:
    """Test metrics ``{name: value}``; with ``passes > 1``, the mean over that many passes of seeded
    random crops of every test pair (test-time averaging; the authors used 10), plus ``<name>_std``."""
    def once() -> dict[str, float]:
        results = trainer.test(model, datamodule=dm, ckpt_path=ckpt, verbose=False)
        return {k.split("/", 1)[1]: float(v) for k, v in results[0].items() if k.startswith("test/")}

    if passes <= 1:
        return once()
    runs = over_test_crops(dm, passes, once)
    out = {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}
    out.update({f"{k}_std": float(np.std([r[k] for r in runs])) for k in runs[0]})
    out["passes"] = passes
    return out


def baselines_over_passes(task, dm, names: list[str], passes: int = 1) -> dict[str, dict[str, float]]:
    """:func:`score_baselines` on the same test crops as :func:`run_test` (averaged over the passes)."""
    if passes <= 1:
        return score_baselines(task, dm, names)
    runs = over_test_crops(dm, passes, lambda: score_baselines(task, dm, names))
    return {n: {k: float(np.mean([r[n][k] for r in runs])) for k in runs[0][n]} for n in names}


def _test_checkpoint(cfg: DictConfig, trainer: L.Trainer) -> str | None:
    """Path of the checkpoint to test: the best by the task's monitor (or last), if training made one."""
    if cfg.get("zero_shot") or trainer.checkpoint_callback is None or trainer.fast_dev_run:
        return None
    cb = trainer.checkpoint_callback
    # last.ckpt: from the checkpoint callback without a monitor (conf/callbacks/default.yaml `last`)
    last = next((c.best_model_path for c in trainer.checkpoint_callbacks if c.monitor is None and c.best_model_path),
                None) or cb.last_model_path
    path = cb.best_model_path if cfg.test.ckpt == "best" else last
    return path or last or None


def _flat_hparams(cfg: DictConfig) -> dict[str, Any]:
    resolved = OmegaConf.to_container(cfg, resolve=True)
    keep = {k: resolved[k] for k in ("backbone", "encoder", "task", "optim", "scheduler", "seed", "finetune", "lora") if k in resolved}
    keep["data"] = {k: v for k, v in resolved["data"].items() if k not in ("mean", "std")}
    flat = {}

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}/{k}" if prefix else str(k), v)
        else:
            flat[prefix] = node if isinstance(node, int | float | str | bool) else str(node)

    walk("", keep)
    return flat


def evaluate(cfg: DictConfig, overrides: list[str] | None = None) -> dict[str, Any]:
    """Evaluate a checkpoint (``ckpt_path``) or a baseline (``baseline=...``) and write ``metrics.json``."""
    overrides = _overrides() if overrides is None else overrides
    out = Path(cfg.paths.output_dir)
    refuse_training_run_dir(out)
    with RunLock(out), StopOnSignal(out):
        return _evaluate(cfg, overrides, out)


def _evaluate(cfg: DictConfig, overrides: list[str], out: Path) -> dict[str, Any]:
    cfg = prepare_config(cfg, "test", overrides).cfg
    L.seed_everything(cfg.seed, workers=True)
    dm = instantiate(cfg.data)
    dm.prepare_data()
    check_run_data(dm)
    dm.setup("test")
    if cfg.get("ckpt_path"):
        model = build_module(cfg, pretrained=False)  # the weights come from the checkpoint
        model.load_state_dict(load_checkpoint(cfg.ckpt_path)["state_dict"])
        trainer: L.Trainer = instantiate(cfg.trainer, logger=False, callbacks=[StopOnNonFinite()])
        test = run_test(trainer, model, dm, None, cfg.test.get("passes", 1))
        record = RunRecord(test=test, **describe_run(cfg, dm, model))
        task = model.task
    elif cfg.get("baseline"):
        from geo_transfer.models.tasks import make_task

        task = make_task(OmegaConf.to_container(cfg.task, resolve=True))
        d = dm.describe()
        test = baselines_over_passes(task, dm, [cfg.baseline], cfg.test.get("passes", 1))[cfg.baseline]
        record = RunRecord(test=test, task=cfg.task.name, data=d["data"], pairing=d.get("pairing"), backbone=None,
                           n_train=d["n_train"], split=d["split"], seed=cfg.seed, **skipped_pairs(d))
    else:
        raise ConfigError("evaluate.py needs ckpt_path=<checkpoint> or baseline=<name>")
    if cfg.test.baselines:
        record.baselines = baselines_over_passes(task, dm, baseline_names(cfg), cfg.test.get("passes", 1))
    record.checkpoint, record.baseline = cfg.get("ckpt_path"), cfg.get("baseline")
    record.overrides, record.run_dir = list(overrides), str(out.resolve())
    record.write(out)
    return record.to_dict()
