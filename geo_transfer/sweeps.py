"""Running studies as sweeps: deterministic job directories, skipping and resuming jobs, budgets.

An experiment sweep (``python train.py -m experiment=kitti_grid``) puts every job in
``<log_dir>/multiruns/<experiment>/<run name>``, where the run name (:func:`run_name`) depends on the
job's overrides only. Running the same sweep again therefore finds the same directories, and
:func:`prepare_run` decides for each job what to do:

- ``metrics.json`` present: the job completed; it is returned without training (``force=true`` re-runs);
- ``checkpoints/last.ckpt`` present and ``resume=true`` (the default of the experiment configs): the job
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
from omegaconf import DictConfig, OmegaConf, open_dict

log = logging.getLogger(__name__)

METRICS_FILE = "metrics.json"
LAST_CKPT = "last.ckpt"

#: Overrides that do not change what a job computes, left out of its run name: where things are
#: stored, loader throughput, display, and the skip/resume switches themselves.
NON_IDENTIFYING = (
    "experiment",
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


# ``hydra.sweep.subdir: ${run_name:${hydra.overrides.task}}`` in the experiment configs. Registered on
# import; train.py imports this module (through geo_transfer.training) before Hydra resolves the
# job directory, in the launching process and in every launcher worker.
if not OmegaConf.has_resolver("run_name"):
    OmegaConf.register_new_resolver("run_name", _run_name_resolver)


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


def prepare_run(out: Path, ckpt_dir: Path, *, force: bool = False, resume: bool = False) -> RunPlan:
    """Decide whether a job is skipped, resumed or trained from scratch, and clean up accordingly.

    Args:
        out: the job's directory (``metrics.json``, ``failed.json``).
        ckpt_dir: where its checkpoints are written (``best.ckpt``, ``last.ckpt``).
        force: discard earlier results (``metrics.json``, checkpoints) and train from scratch.
        resume: resume from ``ckpt_dir/last.ckpt`` when it exists.

    Starting from scratch removes the checkpoints of an earlier attempt: Lightning would otherwise
    write ``last-v1.ckpt`` beside a stale ``last.ckpt``, and a later resume would pick the stale one.
    Only rank 0 touches files; every rank returns the same plan.
    """
    metrics_path = out / METRICS_FILE
    if force:
        if is_global_zero():
            metrics_path.unlink(missing_ok=True)
    else:
        metrics = read_metrics(metrics_path)
        if metrics is not None:
            return RunPlan(metrics=metrics)
    last = ckpt_dir / LAST_CKPT
    if resume and not force and last.is_file():
        return RunPlan(resume_from=last)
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
        super().save_checkpoint(checkpoint, tmp, storage_options)
        os.replace(tmp, path)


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


if __name__ == "__main__":  # python -m geo_transfer.sweeps plan experiment=<grid>: see geo_transfer/plan.py
    from geo_transfer.plan import main

    raise SystemExit(main())
