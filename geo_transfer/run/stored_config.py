"""The config stored in every checkpoint: its writer (:class:`ConfigInCheckpoint`) beside its readers (:func:`load_checkpoint`,
:func:`model_config` for evaluating a checkpoint or starting a run from one, :func:`evaluation_config`), and the
mapping of configs written by earlier versions (:func:`upgrade`, :data:`MOVED_TARGETS`).

A checkpoint carries two configs: ``geo_transfer_config`` (:data:`CONFIG_KEY`), the resolved config the network was
built from (what ``evaluate.py`` rebuilds), and ``geo_transfer_requested_config`` (:data:`REQUESTED_KEY`), the config
as composed from the command line before the run adapted it (budget, cross-domain source), which resuming compares
with the new command line (:func:`geo_transfer.run.resume.config_differences`). Every reader sees both in today's
layout: dotted paths that moved are mapped, and so is the optimizer block of configs written before the optimizer
came from ``_target_`` (:func:`upgrade`); the config of a ``metrics.json`` is read the same way.
"""

from __future__ import annotations

import copy
import logging
import pickle
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf, open_dict

from geo_transfer.errors import CheckpointError, ConfigError
from geo_transfer.models.freezing import FREEZING_KEYS

log = logging.getLogger(__name__)

CONFIG_KEY = "geo_transfer_config"
REQUESTED_KEY = "geo_transfer_requested_config"

#: Dotted paths that configs written by earlier versions name, ``{old: new}``: every ``_target_`` of a stored
#: config (a checkpoint's, a ``metrics.json``'s) is mapped when it is read, so a checkpoint trained before a module
#: moved still evaluates. An entry maps the class itself; a moved module is listed once per class it holds.
MOVED_TARGETS: dict[str, str] = {
    "geo_transfer.cli.CheckRunDirectory": "geo_transfer.run.cli.CheckRunDirectory",
    **{f"geo_transfer.data.{old}": f"geo_transfer.data.{new}" for old, new in (
        ("kitti_datamodule.KittiDataModule", "kitti.kitti_datamodule.KittiDataModule"),
        ("flyingthings_datamodule.FlyingThingsDataModule", "flyingthings.flyingthings_datamodule.FlyingThingsDataModule"),
        ("imagenette_datamodule.ImagenetteDataModule", "imagenette.imagenette_datamodule.ImagenetteDataModule"),
        ("sample_datamodule.SampleDataModule", "sample.sample_datamodule.SampleDataModule"),
        ("sample_datamodule.SampleData.rigid", "sample.sample_datamodule.SampleData.rigid"),
        ("sample_datamodule.SampleData.fmatrix", "sample.sample_datamodule.SampleData.fmatrix"),
        ("sample_datamodule.SampleData.${oc.select:task.name,rigid}",  # the requested (unresolved) config
         "sample.sample_datamodule.SampleData.${oc.select:task.name,rigid}"),
        ("planar_datamodule.PlanarDataModule", "sample.planar_datamodule.PlanarDataModule"),
    )},
}

#: The optimizer of configs written before ``optim`` named its class (``_target_``): the paper's Adam.
OLD_OPTIMIZER = {"_target_": "torch.optim.Adam", "_partial_": True}
#: ``optim.scheduler: cosine`` of those configs, as today's ``scheduler=cosine`` (conf/scheduler/cosine.yaml).
OLD_SCHEDULERS = {"cosine": {"_target_": "torch.optim.lr_scheduler.CosineAnnealingLR", "_partial_": True}}


def upgrade(config: Mapping[str, Any]) -> dict[str, Any]:
    """A stored config (plain containers) in today's layout; ``config`` itself is left as it is.

    - every ``_target_`` that :data:`MOVED_TARGETS` lists names its new path;
    - an ``optim`` block without ``_target_`` (``{lr, backbone_lr, weight_decay, scheduler, fused}``, the layout
      before the optimizer came from the config) gets the class it was built with, :data:`OLD_OPTIMIZER`, and its
      ``scheduler`` becomes the top-level ``scheduler`` block (:data:`OLD_SCHEDULERS`; absent when it was null).

    A config already in today's layout comes back equal.
    """
    out = _moved(copy.deepcopy(dict(config)))
    optim = out.get("optim")
    if isinstance(optim, Mapping) and "_target_" not in optim:
        optim = dict(optim)
        schedule = optim.pop("scheduler", None)
        out["optim"] = {**OLD_OPTIMIZER, **optim}
        if schedule is not None:
            if schedule not in OLD_SCHEDULERS:
                raise ConfigError(f"optim.scheduler={schedule!r} of a stored config is unknown; expected null or "
                                  f"{', '.join(OLD_SCHEDULERS)}")
            out["scheduler"] = dict(OLD_SCHEDULERS[schedule])
    return out


def _moved(node: Any) -> Any:
    if isinstance(node, Mapping):
        return {k: (MOVED_TARGETS.get(v, v) if k == "_target_" and isinstance(v, str) else _moved(v))
                for k, v in node.items()}
    if isinstance(node, list):
        return [_moved(v) for v in node]
    return node


# --- the writer --------------------------------------------------------------------------------


class ConfigInCheckpoint(L.Callback):
    """Store the resolved run config in every checkpoint, so ``evaluate.py`` rebuilds exactly this model,
    and the config as requested (before the run adapted it), which a resume is checked against."""

    def __init__(self, cfg: DictConfig, requested: dict | None = None) -> None:
        self.config = OmegaConf.to_container(cfg, resolve=True)
        self.requested = requested

    def on_save_checkpoint(self, trainer, pl_module, checkpoint: dict) -> None:
        checkpoint[CONFIG_KEY] = self.config
        if self.requested is not None:
            checkpoint[REQUESTED_KEY] = self.requested


# --- the readers -------------------------------------------------------------------------------


def load_checkpoint(path: str | Path, key: str = "ckpt_path") -> dict:
    """Load a checkpoint safely (``weights_only=True``: tensors and plain containers only).

    Args:
        path: the checkpoint file.
        key: the config key or role that named the file, for the message (``ckpt_path``, ``init_ckpt``).

    Raises:
        CheckpointError: the file is missing, empty, truncated or otherwise unreadable, holds pickled Python
            objects, or was not written by geo_transfer's ``train.py``. The message names the file.

    Both stored configs come back in today's layout (:func:`upgrade`).
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise CheckpointError(f"{key}={path}: checkpoint not found")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{key}={path}: the checkpoint file is empty (an interrupted copy or write?)")
    if not zipfile.is_zipfile(path):  # torch.save writes a zip archive, whose directory is at the end
        raise CheckpointError(f"{key}={path}: cannot be read, the file is truncated or damaged (not a complete "
                              f"torch.save archive)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if "weights only" in first.lower() or "weights_only" in first.lower():
            raise CheckpointError(
                f"{key}={path}: refused, the file holds pickled Python objects besides tensors and plain "
                f"containers, and geo_transfer loads only those (code inside a checkpoint could run on load); "
                f"use a checkpoint written by train.py") from None
        raise CheckpointError(f"{key}={path}: cannot be read as a checkpoint ({first})") from None
    except (RuntimeError, EOFError, OSError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"{key}={path}: cannot be read, the file is truncated or damaged ({first})") from None
    if not isinstance(ckpt, dict) or CONFIG_KEY not in ckpt or "state_dict" not in ckpt:
        raise CheckpointError(f"{key}={path} carries no {CONFIG_KEY!r}: it was not written by geo_transfer's train.py")
    for stored in (CONFIG_KEY, REQUESTED_KEY):
        if isinstance(ckpt.get(stored), Mapping):
            ckpt[stored] = upgrade(ckpt[stored])
    return ckpt


#: Which keys :func:`model_config` takes from a stored config, per use. Evaluating (``ckpt_path``) rebuilds
#: the trained model as it was: its whole network and task, how it was fine-tuned, its optimizer and seed.
#: Initialising a new run (``init_ckpt``, cross-domain) takes the network only (backbone, pair encoder, head):
#: the new run keeps its own task settings, fine-tuning and optimizer.
FROM_STORED = {
    "evaluate": ("backbone", "encoder", "task", "finetune", "lora", "optim", "scheduler", "seed"),
    "init": ("backbone", "encoder", "task.head"),
}
#: Keys inside those that the new run still chooses: what trains (``backbone.freeze_blocks``, ``backbone.frozen``,
#: ``backbone.freeze_stem``: :data:`geo_transfer.models.freezing.FREEZING_KEYS`) is the target run's own; ``backbone.pretrained`` is off since
#: the weights come from the checkpoint.
KEEP_FROM_RUN = {"evaluate": (), "init": tuple(f"backbone.{key}" for key in FREEZING_KEYS)}
SET_FOR_USE = {"evaluate": {}, "init": {"backbone.pretrained": False}}


def model_config(stored: Mapping[str, Any], cfg: DictConfig, use: str) -> DictConfig:
    """Make ``cfg`` (in place, and returned) build the network of a stored config: the one set of rules
    for evaluating a checkpoint and for starting a run from one (see :data:`FROM_STORED`,
    :data:`KEEP_FROM_RUN`, :data:`SET_FOR_USE`). Resuming takes nothing from the checkpoint's config
    (:func:`geo_transfer.run.resume.prepare_run` has checked that it equals the run's own).

    For evaluation ``backbone.pretrained`` stays as stored (``metrics.json`` records how the weights were
    made); the module is then built with ``pretrained=False`` since the weights come from the checkpoint.

    Args:
        stored: the config stored in the checkpoint (``geo_transfer_config``).
        cfg: the new run's config.
        use: ``evaluate`` or ``init``.

    Raises:
        ConfigError: ``init`` from a checkpoint trained on another task.
    """
    if use not in FROM_STORED:
        raise ValueError(f"use={use!r}; expected one of {', '.join(FROM_STORED)}")
    stored = stored if OmegaConf.is_config(stored) else OmegaConf.create(dict(stored))
    if use == "init":
        src_task = OmegaConf.select(stored, "task.name", default=None)
        if src_task != cfg.task.name:
            raise ConfigError(
                f"init_ckpt={cfg.get('init_ckpt')} was trained on task {src_task!r}, but this run is task={cfg.task.name}")
    missing = object()
    kept = {key: OmegaConf.select(cfg, key, default=missing) for key in KEEP_FROM_RUN[use]}
    with open_dict(cfg):
        for key in FROM_STORED[use]:
            value = OmegaConf.select(stored, key, default=missing)
            if value is not missing:
                OmegaConf.update(cfg, key, value, merge=False, force_add=True)
        for key, value in kept.items():
            if value is not missing:
                OmegaConf.update(cfg, key, value, merge=False, force_add=True)
        for key, value in SET_FOR_USE[use].items():
            OmegaConf.update(cfg, key, value, merge=False, force_add=True)
    return cfg


def adopt_source_model(cfg: DictConfig, source: Mapping[str, Any]) -> str:
    """Make ``cfg`` build the network of a source checkpoint's config, and return the source dataset.

    Cross-domain runs start from a checkpoint trained on another dataset (``init_ckpt``):
    :func:`model_config` with ``use="init"`` (the network from the checkpoint, freezing and everything
    else as ``cfg`` says). Sets ``cfg.source``.

    Args:
        cfg: the run's config (modified in place).
        source: the config stored in the checkpoint.

    Returns:
        The source dataset's name, e.g. ``kitti`` (the ``name`` of its data module class).

    Raises:
        ConfigError: the checkpoint was trained on another task.
    """
    from hydra.utils import get_class

    model_config(source, cfg, "init")
    target = source.get("data", {}).get("_target_")
    name = getattr(get_class(target), "name", None) if target else None
    with open_dict(cfg):
        cfg.source = name
    return name


def evaluation_config(cfg: DictConfig, overrides: list[str]) -> DictConfig:
    """The config to evaluate: the model from the checkpoint, data from the checkpoint with the command
    line's data overrides on top.

    The model is :func:`model_config` with ``use="evaluate"`` (``backbone``, ``encoder``,
    ``task``, ``finetune``, ``optim``, ``scheduler`` and ``seed`` from the checkpoint), so the network is exactly the
    trained one. ``data`` is the checkpoint's, unless the command line picks
    another data config (``data=kitti``: that config as composed); overrides of single data keys
    (``data.n=...``, ``data.num_workers=0``) apply on top of the checkpoint's data settings.
    ``protocol`` and ``test.passes`` are the checkpoint's unless the command line names them, so a plain
    ``evaluate.py ckpt_path=...`` tests the way the run did. Everything else (paths, trainer, test) comes
    from ``cfg``.

    Raises:
        ConfigError: an override of the model (``task.max_angle_deg=45``, ``backbone=...``) that the
            checkpoint's value would silently overrule.
    """
    if not cfg.get("ckpt_path"):
        return cfg
    trained = OmegaConf.create(load_checkpoint(cfg.ckpt_path)[CONFIG_KEY])
    out = model_config(trained, cfg.copy(), "evaluate")
    keys = [o.lstrip("+").split("=")[0] for o in overrides]
    check_model_overrides(cfg, out, keys, "evaluate")
    with open_dict(out):
        if "protocol" not in keys and "protocol" in trained:
            # the checkpoint's protocol decides how it is tested (test.passes), unless the command line says
            out.protocol = trained.protocol
            if "test.passes" not in keys and "passes" in trained.get("test", {}):
                out.test.passes = trained.test.passes
        if "data" not in keys:
            out.data = trained.data
            for key in keys:
                if key.startswith("~data."):
                    parent, _, leaf = key[1:].rpartition(".")
                    node = OmegaConf.select(out, parent)
                    if OmegaConf.is_dict(node) and leaf in node:
                        del node[leaf]
                elif key.startswith("data."):
                    OmegaConf.update(out, key, OmegaConf.select(cfg, key), merge=False, force_add=True)
    return out


def check_model_overrides(cfg: DictConfig, out: DictConfig, keys: list[str], use: str) -> None:
    """Refuse a command-line override of a key that :func:`model_config` takes from a stored config for ``use``
    (:data:`FROM_STORED`, less :data:`KEEP_FROM_RUN`), where the stored value differs (an equal value, e.g.
    ``task=fmatrix`` for an F checkpoint, is harmless): the checkpoint's value would silently win.

    Args:
        cfg: the config as the command line composed it; out: the same after :func:`model_config`.
        keys: the keys the command line sets (``backbone``, ``task.head.hidden``).
        use: ``evaluate`` (``ckpt_path``) or ``init`` (``init_ckpt``).
    """
    taken, kept = FROM_STORED[use], KEEP_FROM_RUN[use]
    under = lambda key, roots: any(key == k or key.startswith(f"{k}.") for k in roots)  # noqa: E731
    for key in keys:
        if key.startswith("~") or not under(key, taken) or under(key, kept):
            continue
        # a group choice (``backbone=tiny_vit``, ``task=fmatrix``) is compared by the name it selects
        path = f"{key}.name" if OmegaConf.is_dict(OmegaConf.select(cfg, key)) else key
        given, stored = OmegaConf.select(cfg, path, default=None), OmegaConf.select(out, path, default=None)
        if given != stored:
            what = (f"evaluating ckpt_path={cfg.ckpt_path} rebuilds the trained model" if use == "evaluate" else
                    f"init_ckpt={cfg.init_ckpt} starts from the source run's network")
            raise ConfigError(f"{path}={given} cannot apply: {what}, whose {path} is {stored} ({', '.join(taken)} "
                              f"come from the checkpoint); drop {key}")
