"""Checks of a composed config that run before any data is read, model built or file written.

:func:`check_config` is called at the start of :func:`geo_transfer.training.train` and
:func:`geo_transfer.training.evaluate`. Each check stops a run that could not give a right result
with a :class:`~geo_transfer.errors.ConfigError` (or :class:`~geo_transfer.errors.DataError` for a
directory that cannot be written) naming the key, its value and what is expected.
"""

from __future__ import annotations

import difflib
import inspect
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from geo_transfer.errors import ConfigError, DataError, GeoTransferError

#: Ranges that the data module draws from and the task normalizes by: they must agree, or targets are
#: scaled by one and metrics by the other. The task's key is the one to set; the data configs follow it.
SHARED_RANGES = ("max_angle_deg", "max_shift_px")

#: Keys under which ``+key=value`` may add entries that no config file lists: free-form groups whose
#: receivers check their own arguments (callbacks, loggers) or take arbitrary keyword arguments
#: (``data.scene``: the planar-scene settings of ``data=sample task=fmatrix``).
OPEN_KEYS = ("callbacks", "logger", "data.scene", "hydra")

#: ``+budget.*``: the training-budget block of the experiment configs (geo_transfer.budget.apply_budget).
BUDGET_KEYS = ("mode", "study", "tables", "stopping", "epochs", "val_every_n_epochs", "patience_epochs", "size_axis",
               "min_share", "min_share_by_backbone", "max_factor", "not_learning")

_CONF_DATA = Path(__file__).resolve().parents[1] / "conf" / "data"


def check_config(cfg: DictConfig, overrides: Sequence[str] = (), *, training: bool = True) -> None:
    """Refuse a config that cannot give a right result, before anything is read or written.

    Args:
        cfg: the composed run config.
        overrides: the command-line overrides (``hydra.overrides.task``); ``+key=value`` ones are
            checked against the keys that something reads.
        training: also check what only training uses (the training length).

    Raises:
        ConfigError: a value of the wrong type or out of range (:mod:`geo_transfer.schema`), a range that
            data and task disagree on, an added key that nothing reads, a data set that does not provide the
            task's pairs, a crop size that is not the backbone's input size, or a training length of zero.
        DataError: the run or cache directory cannot be written.
        GeoTransferError: one that a config resolver raised (``${backbone_spec:...}`` of an unknown backbone).
    """
    check_resolvers(cfg)
    check_numbers(cfg, overrides)
    check_added_keys(cfg, overrides)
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
    """Every value of the type and in the range its key's entry in :data:`geo_transfer.schema.SCHEMA` gives (the
    keys the command line sets first, so the message names them), and ``data.split`` one of the ``data.n_splits``
    disjoint subsets."""
    from geo_transfer.schema import check_types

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
