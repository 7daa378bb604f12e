"""Every check and every change of a run's config, before any data is read, model built or file written:
:func:`prepare_config`, called at the start of :func:`geo_transfer.run.training.train` and
:func:`geo_transfer.run.training.evaluate`, and the checks it runs.

Each check stops a run that could not give a right result with a :class:`~geo_transfer.errors.ConfigError` (or
:class:`~geo_transfer.errors.DataError` for a directory that cannot be written) naming the key, its value and what
is expected. The one value computed later is the budget's number of epochs, which needs the size of the training
set (:func:`geo_transfer.run.budget.apply_budget`); every ``budget.*`` value it reads is checked here.
"""

from __future__ import annotations

import difflib
import inspect
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from geo_transfer.errors import ConfigError, DataError, GeoTransferError
from geo_transfer.run.budget import check_budget, check_budget_overrides

#: Ranges that the data module draws from and the task normalizes by: they must agree, or targets are
#: scaled by one and metrics by the other. The task's key is the one to set; the data configs follow it.
SHARED_RANGES = ("max_angle_deg", "max_shift_px")

#: Keys under which ``+key=value`` may add entries that no config file lists: free-form groups whose
#: receivers check their own arguments (callbacks, loggers) or take arbitrary keyword arguments
#: (``data.scene``: the planar-scene settings of ``data=sample task=fmatrix``).
OPEN_KEYS = ("callbacks", "logger", "data.scene", "hydra")

#: ``+budget.*``: the training-budget block of the experiment configs (geo_transfer.run.budget.apply_budget).
BUDGET_KEYS = ("mode", "study", "tables", "stopping", "epochs", "val_every_n_epochs", "patience_epochs", "size_axis",
               "min_share", "min_share_by_backbone", "max_factor", "not_learning")

#: Keys of ``optim`` that the module reads itself rather than passing them to the optimizer class
#: (:meth:`geo_transfer.models.module.GeoTransferModule.configure_optimizers`).
MODULE_OPTIM_KEYS = ("backbone_lr", "fused")

_CONF_DATA = Path(__file__).resolve().parents[2] / "conf" / "data"


STAGES = ("fit", "test")


@dataclass
class PreparedRun:
    """A run's config after :func:`prepare_config`.

    Attributes:
        cfg: the config the run uses, checked and changed (the same object as given, for ``fit``).
        requested: ``fit``: the resolved config as requested, before the changes: what a later run in this
            directory is compared with (:func:`geo_transfer.run.resume.prepare_run`); ``None`` for ``test``.
        init: ``fit`` with ``init_ckpt``: that checkpoint, read once (its weights initialise the network), after
            :meth:`read_init`.
    """

    cfg: DictConfig
    requested: dict | None = None
    init: dict | None = None
    overrides: Sequence[str] = ()

    def read_init(self) -> None:
        """Read the cross-domain source checkpoint (``init_ckpt``, if any) into :attr:`init` and make ``cfg`` build
        its network (:func:`geo_transfer.run.stored_config.adopt_source_model`, which sets ``source``).

        Raises:
            CheckpointError: ``init_ckpt`` cannot be read; ConfigError: it was trained on another task, or the
                command line sets a key of the network that the checkpoint's value would overrule
                (``backbone=<another>``: :func:`~geo_transfer.run.stored_config.check_model_overrides`).
        """
        from geo_transfer.run.stored_config import (
            CONFIG_KEY,
            adopt_source_model,
            check_model_overrides,
            load_checkpoint,
        )

        if self.init is None and self.cfg.get("init_ckpt"):
            init = load_checkpoint(self.cfg.init_ckpt, key="init_ckpt")
            given = self.cfg.copy()
            adopt_source_model(self.cfg, init[CONFIG_KEY])  # its network, so also its input normalization
            check_model_overrides(given, self.cfg, [str(o).lstrip("+").split("=")[0] for o in self.overrides], "init")
            self.init = init


def prepare_config(cfg: DictConfig, stage: str, overrides: Sequence[str] = (), read_init: bool = True) -> PreparedRun:
    """Check a composed config and make every change a run makes to it, before any data is read.

    ``fit`` (``train.py``): :func:`check_config` (types and ranges, added keys, shared ranges, task and data, input
    size, fine-tuning, training length, the whole budget, writable directories), the experiment's required keys
    (:func:`check_required`) and the DDP launch (:func:`check_ddp_launch`); then the
    one change: a cross-domain run (``init_ckpt``) takes the network of its source checkpoint
    (:func:`geo_transfer.run.stored_config.adopt_source_model`, which sets ``source``). ``cfg`` is changed in place.

    ``test`` (``evaluate.py``): the model from the checkpoint and the data as the command line says
    (:func:`geo_transfer.run.stored_config.evaluation_config`, a new config), then :func:`check_config` without
    the training checks.

    Args:
        cfg: the composed config (``paths.output_dir`` set: the run directory).
        stage: ``fit`` or ``test``.
        overrides: the command-line overrides (``hydra.overrides.task``).
        read_init: ``fit``: read ``init_ckpt`` now (:meth:`PreparedRun.read_init`); ``False`` leaves it to the
            caller, e.g. until a completed run has been skipped, which needs no source checkpoint.

    Raises:
        ConfigError, DataError, CheckpointError: the first check that fails (the message names the key).
    """
    from geo_transfer.run.stored_config import evaluation_config

    if stage not in STAGES:
        raise ValueError(f"stage={stage!r}; expected one of {', '.join(STAGES)}")
    if stage == "test":
        cfg = evaluation_config(cfg, list(overrides))
        check_config(cfg, overrides, training=False)
        return PreparedRun(cfg)
    check_config(cfg, overrides)
    check_required(cfg)
    check_ddp_launch(cfg.trainer)
    prepared = PreparedRun(cfg, OmegaConf.to_container(cfg, resolve=True), overrides=tuple(overrides))
    if read_init:
        prepared.read_init()
    return prepared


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


def check_config(cfg: DictConfig, overrides: Sequence[str] = (), *, training: bool = True) -> None:
    """Refuse a config that cannot give a right result, before anything is read or written.

    Args:
        cfg: the composed run config.
        overrides: the command-line overrides (``hydra.overrides.task``); ``+key=value`` ones are
            checked against the keys that something reads.
        training: also check what only training uses (the training length, the budget).

    Raises:
        ConfigError: a value of the wrong type or out of range (:mod:`geo_transfer.run.schema`), a range that
            data and task disagree on, an added key that nothing reads, a data set that does not provide the
            task's pairs, a crop size that is not the backbone's input size, a training length of zero, or a
            budget value :func:`geo_transfer.run.budget.check_budget` refuses.
        DataError: the run or cache directory cannot be written.
        GeoTransferError: one that a config resolver raised (``${backbone_spec:...}`` of an unknown backbone).
    """
    check_resolvers(cfg)
    check_numbers(cfg, overrides)
    if training:
        check_budget(cfg)
        check_budget_overrides(cfg, overrides)
    check_added_keys(cfg, overrides)
    check_deleted_keys(cfg, overrides)
    check_ranges(cfg)
    check_task_data(cfg)
    if training or cfg.get("ckpt_path"):  # a network is built (not for baseline=... evaluations)
        check_input_size(cfg)
        check_finetune_backbone(cfg)
    if training:
        check_training_length(cfg)
    check_writable(cfg)


def check_resolvers(cfg: DictConfig) -> None:
    """Raise the project error that a resolver of the project raises, which OmegaConf would wrap in an
    ``InterpolationResolutionError`` (a traceback) where the value is first read. Other errors of OmegaConf are
    left to where the value is used."""
    try:
        OmegaConf.to_container(cfg, resolve=True)
    except OmegaConfBaseException as e:
        cause = e.__cause__ or e.__context__  # OmegaConf re-raises the resolver's error wrapped, once or twice
        while isinstance(cause, OmegaConfBaseException):
            cause = cause.__cause__ or cause.__context__
        if isinstance(cause, GeoTransferError):
            raise cause from None


def check_ranges(cfg: DictConfig) -> None:
    """``data.<range>`` and ``task.<range>`` must be equal (see :data:`SHARED_RANGES`)."""
    data, task = cfg.get("data") or {}, cfg.get("task") or {}
    for key in SHARED_RANGES:
        if key in data and key in task and data[key] is not None and float(data[key]) != float(task[key]):
            if cfg.get("ckpt_path"):  # evaluate.py: the task, and so its range, is the checkpoint's
                fix = (f"the task comes from ckpt_path={cfg.ckpt_path}, whose network was trained for "
                       f"task.{key}={task[key]}: drop data.{key}")
            else:
                fix = f"set task.{key}={data[key]} instead (the data configs follow the task's value)"
            raise ConfigError(
                f"data.{key}={data[key]} disagrees with task.{key}={task[key]}: pairs would be drawn from one range "
                f"and targets and metrics scaled by the other; {fix}")


def check_added_keys(cfg: DictConfig, overrides: Sequence[str]) -> None:
    """Every ``+key=value`` override must add a key that something reads (a typo would be ignored)."""
    for override in overrides:
        text = str(override)
        if not text.startswith("+"):
            continue
        key = text.lstrip("+").split("=", 1)[0]
        if any(key == k or key.startswith(k + ".") for k in OPEN_KEYS):
            continue
        parts = key.split(".")
        if parts[0] == "trainer" and len(parts) == 2:
            known = _init_params(cfg.trainer.get("_target_"))
        elif parts[0] == "data" and len(parts) == 2:
            known = _init_params(cfg.data.get("_target_"))
        elif parts[0] == "budget" and len(parts) == 2:
            known = set(BUDGET_KEYS)
        elif parts[0] in ("optim", "scheduler") and len(parts) == 2 and cfg.get(parts[0]) is not None:
            # the class's arguments (the module passes the parameters or the optimizer), and the module's own keys
            known = _init_params(cfg[parts[0]].get("_target_"))
            if known is not None:
                known = (known - {"params", "optimizer"}) | (set(MODULE_OPTIM_KEYS) if parts[0] == "optim" else set())
        else:
            known = set()
        if known is None or parts[-1] in known:
            continue
        parent = ".".join(parts[:-1])
        node = OmegaConf.select(cfg, parent, default=None) if parent else cfg
        siblings = sorted((known or set()) | ({str(k) for k in node.keys()} if OmegaConf.is_dict(node) else set()))
        siblings = [s for s in siblings if s != parts[-1]]
        close = difflib.get_close_matches(parts[-1], siblings, n=1)
        hint = f" (did you mean {parent + '.' if parent else ''}{close[0]}?)" if close else ""
        where = f"{parent} has " if parent else "top-level keys are "
        raise ConfigError(
            f"{text} adds a key that nothing reads{hint}; {where}{', '.join(siblings) or 'no such entries'}")


def check_deleted_keys(cfg: DictConfig, overrides: Sequence[str]) -> None:
    """A ``~key`` override may delete an entry of a free-form group (:data:`OPEN_KEYS`: ``~callbacks.early_stopping``,
    ``~logger.tensorboard``) or a config group choice (``~scheduler``), never a key that code reads: the code would
    take its own default, which neither the config nor the run's record shows (``~data.tile_stride``)."""
    for override in overrides:
        text = str(override)
        if not text.startswith("~"):
            continue
        key = text[1:].split("=", 1)[0]
        if "." not in key or any(key == k or key.startswith(k + ".") for k in OPEN_KEYS):
            continue
        parent, _, leaf = key.rpartition(".")
        default = _default_of(OmegaConf.select(cfg, parent, default=None), leaf)
        taken = f"its own default {leaf}={default!r}" if default is not inspect.Parameter.empty else "a default"
        raise ConfigError(f"{text} cannot take effect as meant: the code that reads {parent} would take {taken}, "
                          f"which no config or record shows; set {key}=<value> instead")


def _default_of(node: Any, name: str) -> Any:
    """The default of argument ``name`` of the class that config ``node`` instantiates (``_target_``), along its
    class hierarchy; ``inspect.Parameter.empty`` when there is none to find."""
    target = node.get("_target_") if OmegaConf.is_dict(node) else None
    if not target:
        return inspect.Parameter.empty
    from hydra.utils import get_class

    for klass in get_class(target).__mro__:
        init = klass.__dict__.get("__init__")
        param = inspect.signature(init).parameters.get(name) if init is not None else None
        if param is not None:
            return param.default
    return inspect.Parameter.empty


def _init_params(target: str | None) -> set[str] | None:
    """Keyword arguments that ``target``'s constructor accepts along its class hierarchy (``None``: any)."""
    if not target:
        return None
    from hydra.utils import get_class

    names: set[str] = set()
    for klass in get_class(target).__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        names |= {p.name for p in params if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) and p.name != "self"}
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            return names
    return None


def check_numbers(cfg: DictConfig, overrides: Sequence[str] = ()) -> None:
    """Every value of the type and in the range its key's entry in :data:`geo_transfer.run.schema.SCHEMA` gives (the
    keys the command line sets first, so the message names them), and ``data.split`` one of the ``data.n_splits``
    disjoint subsets."""
    from geo_transfer.run.schema import check_types

    check_types(cfg, first=[str(o).lstrip("+~").split("=", 1)[0] for o in overrides])
    data = cfg.get("data") or {}
    split, n_splits = data.get("split"), data.get("n_splits")
    if isinstance(split, int) and isinstance(n_splits, int) and split >= n_splits:
        raise ConfigError(f"data.split={split} is not one of the data.n_splits={n_splits} disjoint training subsets; "
                          f"give data.split in [0, {n_splits - 1}] (or raise data.n_splits)")


def data_tasks(target: str) -> tuple[str, ...] | None:
    """The tasks a data module class provides pairs for (``None``: it takes the task as an argument)."""
    from hydra.utils import get_class

    from geo_transfer.data.pairs.fmatrix_pairs import FundamentalDataModule
    from geo_transfer.data.pairs.rigid_pairs import RigidDataModule

    cls = get_class(target)
    if "task" in (_init_params(target) or ()):
        return None
    if issubclass(cls, FundamentalDataModule):
        return ("fmatrix",)
    if issubclass(cls, RigidDataModule):
        return ("rigid",)
    return None


def check_task_data(cfg: DictConfig) -> None:
    """The data module must make pairs of the configured task."""
    target = cfg.data.get("_target_") if "data" in cfg else None
    task = cfg.task.get("name") if "task" in cfg else None
    if not target or not task:
        return
    tasks = data_tasks(target)
    if tasks is None or task in tasks:
        return
    fits = []
    for path in sorted(_CONF_DATA.glob("*.yaml")):
        t = OmegaConf.load(path).get("_target_")
        if t and (data_tasks(t) is None or task in data_tasks(t)):
            fits.append(f"data={path.stem}")
    from hydra.utils import get_class

    name = getattr(get_class(target), "name", target)
    raise ConfigError(f"task={task} cannot use data={name}: it makes {' and '.join(tasks)} pairs only"
                      + (f"; use {', '.join(fits)}" if fits else ""))


def check_finetune_backbone(cfg: DictConfig) -> None:
    """``finetune=lora`` with a backbone setting that freezes blocks is refused
    (:func:`geo_transfer.models.freezing.check_lora_backbone`)."""
    if cfg.get("finetune") == "lora":
        from geo_transfer.models.freezing import check_lora_backbone

        check_lora_backbone(cfg.get("backbone") or {})


def check_input_size(cfg: DictConfig) -> None:
    """``data.crop_size`` (the side of the images a data module hands the network) must be the backbone's
    input size (``backbone.img_size``, the registry's by default), or the run would fail at its first forward
    pass."""
    data, backbone = cfg.get("data") or {}, cfg.get("backbone") or {}
    name, crop = backbone.get("name"), data.get("crop_size")
    if name is None or crop is None:
        return
    from geo_transfer.models.backbones import BACKBONES, input_size

    if name not in BACKBONES:
        return  # the factory names the choices
    size = input_size(name, backbone.get("img_size"))
    if crop != size:
        raise ConfigError(
            f"data.crop_size={crop} is not the input size {size} of backbone={name} (backbone.img_size); set "
            f"data.crop_size={size}, or backbone.img_size={crop} to run the backbone at that size")


def check_training_length(cfg: DictConfig) -> None:
    """Refuse a run that would train zero steps yet write ``metrics.json`` like a trained one."""
    if cfg.get("zero_shot") or (cfg.get("budget") or {}).get("mode") == "epochs":
        return
    trainer = cfg.get("trainer") or {}
    steps, epochs = trainer.get("max_steps", -1), trainer.get("max_epochs", -1)
    if steps == 0 or (steps in (-1, None) and epochs == 0):
        key, value = ("trainer.max_steps", steps) if steps == 0 else ("trainer.max_epochs", epochs)
        raise ConfigError(f"{key}={value} trains nothing, yet the run would write metrics.json like a trained "
                          f"one; give a positive number, or zero_shot=true to test the untrained model")
    if steps is not None and steps < -1:
        raise ConfigError(f"trainer.max_steps={steps}; expected a positive number of steps (or -1: max_epochs decides)")


def writable_dir(path: str | Path, key: str, create: bool = True) -> None:
    """Make sure a file can be created in directory ``path``.

    Args:
        create: create ``path`` if missing; ``False`` probes its nearest existing ancestor instead.

    Raises:
        DataError: naming ``key`` and the directory, when it cannot be created or written.
    """
    path = Path(path).absolute()
    try:
        if create:
            path.mkdir(parents=True, exist_ok=True)
        where = path
        while not where.exists() and where != where.parent:
            where = where.parent
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=where)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise DataError(f"{key}={path} cannot be written ({e.strerror or e}); give a directory you can write "
                        f"to, or fix its permissions") from None


def check_writable(cfg: DictConfig) -> None:
    """The run directory and the data cache directory can be written."""
    out = OmegaConf.select(cfg, "paths.output_dir", default=None)
    if out:
        writable_dir(out, "run directory")
    cache = OmegaConf.select(cfg, "data.cache_dir", default=None)
    if cache:
        writable_dir(cache, "data.cache_dir")
