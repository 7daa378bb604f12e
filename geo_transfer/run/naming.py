"""Run names and the config resolvers that place a run: the directory name of a sweep job (:func:`run_name`) and
of a whole sweep (:func:`sweep_dir_name`), and ``${if_gpu:...}``.

A sweep job's name depends on its identifying overrides only, so running the same sweep again finds the same
directories (:mod:`geo_transfer.run.resume` then skips or resumes each job).
"""

from __future__ import annotations

import fnmatch
import hashlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from geo_transfer.errors import ConfigError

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
    "retry.*",
)
#: Config keys that do not change a run's result, for comparing a run's stored config with a new one
#: (resume, skip: :func:`geo_transfer.run.resume.config_differences`) and the runs of a sweep with each other
#: (:func:`geo_transfer.results.collect.config_columns`): :data:`NON_IDENTIFYING`, plus keys that follow from where the run lives or only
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
def flat_config(node: Any, prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{dotted key: value}`` (an empty mapping is a value)."""
    if isinstance(node, Mapping) and node:
        out: dict[str, Any] = {}
        for k, v in node.items():
            out.update(flat_config(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: node}


def in_result(key: str, exclude: Sequence[str] = ()) -> bool:
    """Whether the flat config key ``key`` can change a run's result (:data:`NOT_IN_RESULT`, and ``exclude``)."""
    return not any(fnmatch.fnmatchcase(key, pattern) for pattern in (*NOT_IN_RESULT, *exclude))


_MAX_NAME = 200  # bytes; file systems allow 255 per path component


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
        ConfigError: an override that is neither ``key=value`` nor ``~key``.
    """
    items = []
    for override in overrides:
        text = str(override).lstrip("+")
        key, sep, value = text.lstrip("~").partition("=")
        if not sep and not text.startswith("~"):
            raise ConfigError(f"override {override!r} is not of the form key=value or ~key")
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
    same command again finds the same job directories.

    Raises:
        ConfigError: a ``sweep_name`` that is not one directory name.
    """
    if sweep_name not in (None, ""):
        name = str(sweep_name)
        if "/" in name or os.sep in name or name in (".", ".."):
            raise ConfigError(f"sweep_name={name!r} must be one directory name, without '/'")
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
# geo_transfer.run.training) before Hydra resolves the job directory, in the launching process and in
# every launcher worker.
# ``sweep_dir_name`` is cached like Hydra's ``now``: a job's config takes over the launching config's
# cache (``load_sweep_config``), so every job gets the sweep's directory, not one named by its own overrides.
for _name, _fn, _cache in (("run_name", _run_name_resolver, False), ("sweep_dir_name", sweep_dir_name, True),
                           ("if_gpu", _if_gpu, False)):
    if not OmegaConf.has_resolver(_name):
        OmegaConf.register_new_resolver(_name, _fn, use_cache=_cache)
