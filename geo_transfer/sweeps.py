"""Running studies as sweeps: deterministic job directories, skipping and resuming jobs, budgets.

An experiment sweep (``python train.py -m experiment=kitti_grid``) puts every job in
``<log_dir>/multiruns/<experiment>/<run name>``, where the run name (:func:`run_name`) depends on the
job's overrides only; any other ``-m`` sweep goes to ``<log_dir>/<task>/multiruns/<sweep>/<run name>``
(:func:`sweep_dir_name`: ``sweep_name``, or the sweep's command line). Running the same sweep again
therefore finds the same directories, and :func:`prepare_run` decides for each job what to do:

- ``metrics.json`` present: the job completed; it is returned without training (``force=true`` re-runs);
- ``checkpoints/last.ckpt`` present and ``resume=true`` (the default): the job
  was interrupted (killed, timed out, preempted, failed); training resumes from that checkpoint;
- otherwise the job trains from scratch, after removing checkpoints an earlier attempt left behind.

Resuming gives the same final metrics as an uninterrupted run (on CPU; GPU kernels may not be
deterministic) because the training order and augmentation are pure functions of
``(seed, epoch, item)`` and the loader's position is stored in every checkpoint
(:class:`geo_transfer.data.base.TrainLoader`), and because checkpoints are written atomically
(:class:`AtomicCheckpointIO`), so a job killed while saving still leaves its previous ``last.ckpt``.
"""

from __future__ import annotations

import bisect
import fnmatch
import hashlib
import json
import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities import rank_zero_only
from omegaconf import DictConfig, OmegaConf, open_dict, read_write

log = logging.getLogger(__name__)

METRICS_FILE = "metrics.json"
LAST_CKPT = "last.ckpt"

#: Overrides that do not change what a job computes, left out of its run name: where things are
#: stored, loader throughput, display, and the skip/resume switches themselves.
NON_IDENTIFYING = (
    "experiment",
    "sweep_name",
    "force",
    "resume",
    "paths.*",
    "hydra.*",
    "data.root",
    "data.cache_dir",
    "data.num_workers",
    "data.pin_memory",
    "trainer.enable_progress_bar",
)
_MAX_NAME = 200  # bytes; file systems allow 255 per path component

#: Config keys that do not change a run's result, for comparing a run's stored config with a new one
#: (resume, skip): :data:`NON_IDENTIFYING`, plus keys that follow from where the run lives or only
#: change what is logged or shown.
NOT_IN_RESULT = (
    *NON_IDENTIFYING,
    "backbone.weights_dir",
    "callbacks.*.dirpath",          # where checkpoints are written (best and last)
    "callbacks.lr_monitor.*",
    "logger",
    "logger.*",
    "trainer.log_every_n_steps",
    "trainer.enable_model_summary",
    "panel_pairs",
    "backbone.family",              # registry facts that records written before the registry was their
    "backbone.mean",                # one source still hold under backbone; they follow from backbone.name
    "backbone.std",
)
#: Trainer keys that :func:`apply_budget` derives from ``budget`` when ``budget.mode=epochs``.
BUDGET_DERIVED = ("trainer.max_epochs", "trainer.max_steps", "trainer.check_val_every_n_epoch",
                  "trainer.val_check_interval")


# --- run names -------------------------------------------------------------------------------


def run_name(overrides: Sequence[str], exclude: Sequence[str] = NON_IDENTIFYING) -> str:
    """The directory name of a sweep job: its identifying overrides, sorted, as ``k=v,k=v``.

    Args:
        overrides: the job's overrides as Hydra gives them (``hydra.overrides.task``), e.g.
            ``["backbone=dino_vitb16", "data.n=32", "data.split=0"]``.
        exclude: keys (``fnmatch`` patterns such as ``paths.*``) that do not identify the job.

    A value holding a path separator (``init_ckpt=/runs/x/checkpoints/best.ckpt``) becomes
    ``<file stem>@<8 hex digits of its SHA-1>``, so the name stays one short path component; so does a
    name longer than 200 bytes (truncated, with the hash of the whole). A deletion (``~key``) stays
    ``~key``. ``default`` when nothing is left.

    Raises:
        ValueError: an override that is neither ``key=value`` nor ``~key``.
    """
    items = []
    for override in overrides:
        text = str(override).lstrip("+")
        key, sep, value = text.lstrip("~").partition("=")
        if not sep and not text.startswith("~"):
            raise ValueError(f"override {override!r} is not of the form key=value or ~key")
        if any(fnmatch.fnmatchcase(key, pattern) for pattern in exclude):
            continue
        if "/" in value or os.sep in value:
            value = f"{Path(value).stem}@{_digest(value)}"
        items.append((key, f"{key}={value}" if sep else f"~{key}"))
    name = ",".join(item for _, item in sorted(items)) or "default"
    if len(name.encode()) > _MAX_NAME:
        name = f"{name.encode()[: _MAX_NAME - 10].decode(errors='ignore')}@{_digest(name)}"
    return name


def _digest(text: str) -> str:
    return hashlib.sha1(text.encode()).hexdigest()[:8]


def _run_name_resolver(overrides: Any) -> str:
    return run_name(list(OmegaConf.to_container(overrides) if OmegaConf.is_config(overrides) else overrides))


def sweep_dir_name(sweep_name: Any, overrides: Any) -> str:
    """The directory name of a whole sweep: ``sweep_name`` when given, else the :func:`run_name` of
    the sweep's command-line overrides (``backbone=tiny_resnet,tiny_vit,data.n=8``), so running the
    same command again finds the same job directories."""
    if sweep_name not in (None, ""):
        name = str(sweep_name)
        if "/" in name or os.sep in name or name in (".", ".."):
            raise ValueError(f"sweep_name={name!r} must be one directory name, without '/'")
        return name
    return _run_name_resolver(overrides)


def uses_gpu(accelerator: Any) -> bool:
    """Whether a Trainer with this ``trainer.accelerator`` runs on GPUs where it finds them
    (``auto``, ``gpu``, ``cuda``); ``cpu`` and the rest do not."""
    return str(accelerator).lower() in ("auto", "gpu", "cuda")


def _if_gpu(accelerator: Any, on_gpu: Any, on_cpu: Any) -> Any:
    return on_gpu if uses_gpu(accelerator) else on_cpu


# ``hydra.sweep.subdir: ${run_name:${hydra.overrides.task}}`` in the experiment configs,
# ``${sweep_dir_name:...}`` in conf/hydra/default.yaml and ``${if_gpu:${trainer.accelerator},a,b}``
# in conf/hydra/launcher/slurm.yaml. Registered on import; train.py imports this module (through
# geo_transfer.training) before Hydra resolves the job directory, in the launching process and in
# every launcher worker.
# ``sweep_dir_name`` is cached like Hydra's ``now``: a job's config takes over the launching config's
# cache (``load_sweep_config``), so every job gets the sweep's directory, not one named by its own overrides.
for _name, _fn, _cache in (("run_name", _run_name_resolver, False), ("sweep_dir_name", sweep_dir_name, True),
                           ("if_gpu", _if_gpu, False)):
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _fn, use_cache=_cache)


# --- skip, resume or start afresh ------------------------------------------------------------


@dataclass(frozen=True)
class RunPlan:
    """What :func:`prepare_run` decided for a job.

    Attributes:
        metrics: the ``metrics.json`` of a completed job (the job is skipped), else ``None``.
        resume_from: the checkpoint to resume training from, else ``None`` (train from scratch).
    """

    metrics: dict | None = None
    resume_from: Path | None = None


def is_global_zero() -> bool:
    """Whether this process is rank 0 (also before the Trainer exists: Lightning reads the rank from
    ``RANK``, ``LOCAL_RANK`` or ``SLURM_PROCID``). Only rank 0 writes or removes a job's files."""
    return getattr(rank_zero_only, "rank", 0) == 0


def read_metrics(path: Path) -> dict | None:
    """The content of a job's ``metrics.json``, or ``None`` when it is missing or unreadable."""
    if not path.is_file():
        return None
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        log.warning("%s cannot be read (%s): the job runs again", path, e)
        return None
    if not isinstance(metrics, dict) or "test" not in metrics:
        log.warning("%s holds no test metrics: the job runs again", path)
        return None
    return metrics


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, Mapping) and node:
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: node}


def config_differences(stored: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """The result-changing settings in which two resolved configs differ, as ``key: old -> new``.

    Keys matching :data:`NOT_IN_RESULT` are left out, and so are the trainer keys the budget derives
    (:data:`BUDGET_DERIVED`) when both configs train a ``budget.mode=epochs`` budget.
    """
    a, b = _flatten(stored), _flatten(new)
    exclude = list(NOT_IN_RESULT)
    if a.get("budget.mode") == "epochs" and b.get("budget.mode") == "epochs":
        exclude += BUDGET_DERIVED
    diffs = []
    for key in sorted(set(a) | set(b)):
        if any(fnmatch.fnmatchcase(key, pattern) for pattern in exclude):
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
    from geo_transfer.checkpoints import REQUESTED_KEY, load_checkpoint
    from geo_transfer.errors import CheckpointError, ConfigError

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
        if path != last:
            log.warning("resuming from %s instead of the damaged %s", path.name, last.name)
        return path
    raise CheckpointError(f"{problems[0]}; no other checkpoint in {ckpt_dir} can be resumed from: run again with "
                          f"force=true to train from scratch")


def prepare_run(out: Path, ckpt_dir: Path, *, force: bool = False, resume: bool = False,
                config: Mapping[str, Any] | None = None) -> RunPlan:
    """Decide whether a job is skipped, resumed or trained from scratch, and clean up accordingly.

    Args:
        out: the job's directory (``metrics.json``, ``failed.json``).
        ckpt_dir: where its checkpoints are written (``best.ckpt``, ``last.ckpt``).
        force: discard earlier results (``metrics.json``, checkpoints) and train from scratch.
        resume: resume from ``ckpt_dir/last.ckpt`` when it exists (from the newest readable checkpoint
            there when ``last.ckpt`` is damaged).
        config: the new run's resolved config. A completed job whose ``metrics.json`` records another
            config, or a checkpoint trained with another one, is refused rather than skipped or resumed
            (:func:`config_differences` names the keys); ``force=true`` starts over.

    Starting from scratch removes the checkpoints of an earlier attempt: Lightning would otherwise
    write ``last-v1.ckpt`` beside a stale ``last.ckpt``, and a later resume would pick the stale one.
    Temporary files of an interrupted checkpoint write are removed. Only rank 0 touches files; every
    rank returns the same plan.

    Raises:
        ConfigError: the stored result or checkpoint belongs to another config.
        CheckpointError: every checkpoint to resume from is damaged.
    """
    from geo_transfer.errors import ConfigError

    metrics_path = out / METRICS_FILE
    if force:
        if is_global_zero():
            metrics_path.unlink(missing_ok=True)
    else:
        metrics = read_metrics(metrics_path)
        if metrics is not None:
            diffs = config_differences(metrics["config"], config) if config and metrics.get("config") else []
            if diffs:
                raise ConfigError(
                    f"{out} already holds the result of another config ({'; '.join(diffs)}); give another run "
                    f"directory, or force=true to discard that result and train this config")
            return RunPlan(metrics=metrics)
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


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint writer, through a temporary file and ``os.replace``.

    A job killed while writing ``last.ckpt`` (SIGKILL, a node failure, a SLURM time limit) then keeps
    the previous, complete file instead of a truncated one it could not resume from.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        path = Path(path)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        try:
            super().save_checkpoint(checkpoint, tmp, storage_options)
            os.replace(tmp, path)
        except BaseException:  # a failed or interrupted write leaves no temporary file behind
            tmp.unlink(missing_ok=True)
            raise


# --- training budget -------------------------------------------------------------------------


def epochs_for(n_train: int, epochs: int | Mapping[int, int]) -> int:
    """Number of epochs for a training set of ``n_train`` pairs.

    Args:
        n_train: training pairs.
        epochs: one number for every size, or a table ``{size: epochs}``: the entry of the largest
            listed size not above ``n_train`` (the smallest size's entry below all of them).

    Raises:
        ValueError: an empty table, or a size or number of epochs that is not a positive integer.
    """
    if isinstance(epochs, Mapping):
        if not epochs:
            raise ValueError("budget.epochs is an empty table; give {size: epochs} entries or one number")
        table = sorted((int(k), v) for k, v in epochs.items())
        for size, e in table:
            if size < 1 or not isinstance(e, int) or isinstance(e, bool) or e < 1:
                raise ValueError(f"budget.epochs entry {size}: {e!r}; expected a positive size and number of epochs")
        sizes = [size for size, _ in table]
        return table[max(0, bisect.bisect_right(sizes, n_train) - 1)][1]
    if not isinstance(epochs, int) or isinstance(epochs, bool) or epochs < 1:
        raise ValueError(f"budget.epochs={epochs!r}; expected a positive number of epochs or a {{size: epochs}} table")
    return epochs


def apply_budget(cfg: DictConfig, n_train: int) -> None:
    """Set the Trainer's length from ``cfg.budget`` (in place; nothing to do without one).

    ``budget.mode``:
        ``steps``: ``trainer.max_steps`` optimizer steps at every size, validating every
        ``trainer.val_check_interval`` steps (the project default).
        ``epochs``: ``epochs_for(n_train, budget.epochs)`` epochs, validating every
        ``budget.val_every_n_epochs`` epochs (at the epoch's end), as the authors' code did. Both may be one
        number or a ``{size: value}`` table. ``budget.patience_epochs`` (optional, number or table) sets the
        early-stopping patience in epochs: ``ceil(patience_epochs / val_every_n_epochs)`` validation rounds.

    Raises:
        ValueError: an unknown mode.
    """
    budget = cfg.get("budget")
    if not budget:
        return
    mode = budget.get("mode", "steps")
    if mode == "steps":
        return
    if mode != "epochs":
        raise ValueError(f"budget.mode={mode!r} is unknown; choose steps or epochs")
    epochs = OmegaConf.to_container(budget.epochs) if OmegaConf.is_config(budget.epochs) else budget.epochs
    n_epochs = epochs_for(n_train, epochs)
    every = epochs_for(n_train, _table(budget.get("val_every_n_epochs", 1)))
    with open_dict(cfg):
        cfg.trainer.max_epochs = n_epochs
        cfg.trainer.max_steps = -1
        cfg.trainer.check_val_every_n_epoch = every
        cfg.trainer.val_check_interval = 1.0
        patience = budget.get("patience_epochs")
        stopping = cfg.get("callbacks", {}).get("early_stopping") if cfg.get("callbacks") else None
        if patience is not None and stopping:
            stopping.patience = -(-epochs_for(n_train, _table(patience)) // every)
    log.info("budget: %d epochs for %d training pairs, validating every %d", n_epochs, n_train, every)


def _table(value: Any) -> Any:
    """A plain int or dict from a config value (budget entries are a number or a ``{size: value}`` table)."""
    return OmegaConf.to_container(value) if OmegaConf.is_config(value) else value


# --- cross-domain initialisation -------------------------------------------------------------


def adopt_source_model(cfg: DictConfig, source: Mapping[str, Any]) -> str:
    """Make ``cfg`` build the network of a source checkpoint's config, and return the source dataset.

    Cross-domain runs start from a checkpoint trained on another dataset (``init_ckpt``). The
    network must be the one that was trained, so ``backbone``, ``encoder`` and ``task.head`` come
    from the checkpoint's stored config (``geo_transfer_config``), with ``backbone.pretrained``
    off (the weights come from the checkpoint); freezing (``backbone.freeze_blocks``,
    ``backbone.frozen``) and everything else stay as ``cfg`` says. Sets ``cfg.source``.

    Args:
        cfg: the run's config (modified in place).
        source: the config stored in the checkpoint.

    Returns:
        The source dataset's name, e.g. ``kitti`` (the ``name`` of its data module class).

    Raises:
        ValueError: the checkpoint was trained on another task.
    """
    from hydra.utils import get_class

    src_task = source.get("task", {}).get("name")
    if src_task != cfg.task.name:
        raise ValueError(
            f"init_ckpt={cfg.init_ckpt} was trained on task {src_task!r}, but this run is task={cfg.task.name}"
        )
    target = source.get("data", {}).get("_target_")
    name = getattr(get_class(target), "name", None) if target else None
    with open_dict(cfg):
        keep = {k: cfg.backbone.get(k) for k in ("freeze_blocks", "frozen") if k in cfg.backbone}
        cfg.backbone = OmegaConf.merge(source["backbone"], keep, {"pretrained": False})
        cfg.encoder = source["encoder"]
        cfg.task.head = source["task"]["head"]
        cfg.source = name
    return name


# --- launching -------------------------------------------------------------------------------


def check_required(cfg: DictConfig) -> None:
    """Stop a run that lacks a value its experiment needs (the keys listed in ``cfg.required``).

    Raises:
        ValueError: a listed key is missing, null or empty; the message says how to give it.
    """
    for key in cfg.get("required") or []:
        if OmegaConf.select(cfg, key, default=None) in (None, ""):
            raise ValueError(f"{key} is required by this experiment: add {key}=... to the command line")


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
        ValueError: a local multirun job with a re-launching DDP strategy and several devices.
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
        raise ValueError(
            f"trainer.strategy={strategy} with trainer.devices={devices} inside a local -m sweep: Lightning would "
            "re-run the whole sweep in every rank. Use hydra/launcher=slurm (tasks_per_node = trainer.devices), "
            "or trainer.strategy=ddp_spawn for a local sweep, or run the job on its own without -m."
        )


# --- completed jobs before submission --------------------------------------------------------


def split_completed(
    config: DictConfig, config_loader: Any, job_overrides: Sequence[Sequence[str]], initial_job_idx: int = 0
) -> tuple[list[int], dict[int, Path]]:
    """Which jobs of a sweep batch still have to run, decided in the launching process.

    A job whose directory already holds a readable ``metrics.json`` (and that is not run with
    ``force=true``) is completed: launchers that call this (``hydra/launcher=slurm``,
    ``submitit_local``) do not submit it, so it costs no cluster time. The job directory is
    ``hydra.sweep.dir / hydra.sweep.subdir`` of the job's composed config. When the subdir depends
    on the job's number (``${hydra.job.num}``), numbers shift once jobs are left out, so nothing is
    left out: every job is submitted and skips itself (:func:`prepare_run`).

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
            if not job.get("force") and read_metrics(dirs[0] / METRICS_FILE) is not None:
                completed[i] = dirs[0]
            else:
                pending.append(i)
    finally:
        HydraConfig.instance().set_config(config)
    return pending, completed


if __name__ == "__main__":  # python -m geo_transfer.sweeps plan experiment=<grid>: see geo_transfer/plan.py
    from geo_transfer.plan import main

    raise SystemExit(main())
