"""The type of every config key, in one table: :data:`SCHEMA`, checked before any data is read.

:func:`check_types` walks a composed, resolved config and refuses a value of the wrong type or out of its range
with one :class:`~geo_transfer.errors.ConfigError`: ``data.batch_size='abc': expected a positive integer``. It is
the first check of :func:`geo_transfer.run.prepare.check_config`, so no data module, model or trainer ever sees such a
value. A test composes every option of every config group and fails on a key without an entry here, so a new key
cannot be added without its type.
The module is over 400 lines because the table is one concern: every key of every config group, in one place.

Adding a key is one line in :data:`SCHEMA`, e.g.::

    "task.head.param": choice("svd", "direct"),        # a choice
    "budget.max_hours": nullable(number(gt=0)),         # a positive number or null
    "data.fetch.retries": integer(min=0),               # an integer >= 0

A key is a dotted path; ``*`` stands for one level (``callbacks.*.monitor``). An entry whose type is a mapping
(:func:`mapping`) covers everything under its key (``data.scene``: the planar-scene settings, which
:class:`~geo_transfer.data.planar.planar_scenes.PlanarSceneConfig` checks itself). Keys under ``hydra`` are Hydra's.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from geo_transfer.data.kitti.kitti_io import is_sequence
from geo_transfer.data.pairs.base import EVAL_REDRAWS, JITTER_VIEWS
from geo_transfer.data.pairs.correspondences import SED_RESOLUTIONS
from geo_transfer.data.pairs.device_augment import AUGMENT_ON
from geo_transfer.data.pairs.fmatrix_pairs import CROPS, PAIRINGS
from geo_transfer.data.pairs.rigid_pairs import OUTSIDE
from geo_transfer.data.pairs.subsets import SUBSET_MODES
from geo_transfer.errors import ConfigError
from geo_transfer.models.backbones import BACKBONES
from geo_transfer.models.encoder import FEATURES, FUSIONS
from geo_transfer.models.freezing import FINETUNE_MODES
from geo_transfer.models.tasks import TASKS

MISSING = "???"


@dataclass(frozen=True)
class Type:
    """What a key accepts: ``accepts(value)``, said in words (``expected``), and a value it refuses (``wrong``,
    for the tests). A mapping type (``node=True``) takes the whole subtree of its key."""

    expected: str
    accepts: Callable[[Any], bool]
    wrong: Any = "abc"
    node: bool = False

    def check(self, key: str, value: Any) -> None:
        """Raise :class:`ConfigError` naming ``key``, ``value`` and what is expected, unless ``value`` fits."""
        if not self.accepts(value):
            raise ConfigError(f"{key}={value!r}: expected {self.expected}")


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x: Any) -> bool:
    return (isinstance(x, int | float) and not isinstance(x, bool)) and math.isfinite(x)


def integer(min: int | None = None, max: int | None = None, note: str = "") -> Type:
    """An integer in ``[min, max]`` (either bound optional)."""
    if min == 1 and max is None:
        words = "a positive integer"
    elif min is not None and max is not None:
        words = f"an integer in [{min}, {max}]"
    elif min is not None:
        words = f"an integer >= {min}"
    else:
        words = "an integer" if max is None else f"an integer <= {max}"
    return Type(words + note, lambda x: _is_int(x) and (min is None or x >= min) and (max is None or x <= max))


def number(min: float | None = None, max: float | None = None, gt: float | None = None,
           lt: float | None = None, note: str = "") -> Type:
    """A finite number (an integer too) with optional bounds: ``min <= x``, ``gt < x``, ``x <= max``, ``x < lt``."""
    lo = f"({gt:g}" if gt is not None else f"[{min:g}" if min is not None else None
    hi = f"{lt:g})" if lt is not None else f"{max:g}]" if max is not None else None
    if lo and hi:
        words = f"a number in {lo}, {hi}"
    elif lo:
        words = "a positive number" if gt == 0 else f"a number {'>' if gt is not None else '>='} {lo[1:]}"
    elif hi:
        words = f"a number {'<' if lt is not None else '<='} {hi[:-1]}"
    else:
        words = "a finite number"

    def accepts(x: Any) -> bool:
        return (_is_number(x) and (min is None or x >= min) and (gt is None or x > gt)
                and (max is None or x <= max) and (lt is None or x < lt))

    return Type(words + note, accepts)


def boolean() -> Type:
    """``true`` or ``false``."""
    return Type("true or false", lambda x: isinstance(x, bool), wrong="maybe")


def text() -> Type:
    """Any string (a path, a name)."""
    return Type("a string", lambda x: isinstance(x, str), wrong=[1, 2])


def choice(*values: Any) -> Type:
    """One of ``values``."""
    return Type(f"one of {', '.join(map(str, values))}", lambda x: isinstance(x, str | bool | int) and x in values,
                wrong="nonesuch")


def nullable(t: Type, note: str = "") -> Type:
    """``t`` or ``null``."""
    return Type(f"{t.expected} or null{note}", lambda x: x is None or t.accepts(x), wrong=t.wrong, node=t.node)


def list_of(t: Type, length: int | None = None) -> Type:
    """A list whose every item is a ``t`` (of ``length`` items when given)."""
    words = f"a list of {length} " if length else "a list of "
    return Type(words + f"items, each {t.expected}",
                lambda x: isinstance(x, list | tuple) and (length is None or len(x) == length)
                and all(t.accepts(v) for v in x), wrong=[t.wrong] if length != 1 else "abc")


def either(*types: Type) -> Type:
    """Any one of ``types``."""
    wrong = next((w for w in (t.wrong for t in types) if not any(t.accepts(w) for t in types)), {"a": 1})
    return Type(", or ".join(t.expected for t in types), lambda x: any(t.accepts(x) for t in types), wrong=wrong,
                node=any(t.node for t in types))


def mapping(note: str = "") -> Type:
    """A mapping whose content its reader checks (covers the whole subtree)."""
    return Type("a mapping" + note, lambda x: isinstance(x, Mapping), wrong="abc", node=True)


def table(key: Type, value: Type) -> Type:
    """A ``{key: value}`` table (e.g. ``{training pairs: epochs}``); the whole subtree."""
    return Type(f"a {{key: value}} table, keys {key.expected} and values {value.expected}",
                lambda x: isinstance(x, Mapping) and bool(x) and all(key.accepts(_int_key(k)) and value.accepts(v)
                                                                     for k, v in x.items()),
                wrong="abc", node=True)


def _int_key(k: Any) -> Any:
    """A table key as a number where it reads as one (``"64"`` -> 64, ``"0.2"`` -> 0.2); other keys as they are."""
    if isinstance(k, str):
        for conv in (int, float):
            try:
                return conv(k)
            except ValueError:
                pass
    return k


POSITIVE = integer(min=1)
COUNT = integer(min=0)
SEED = integer(min=0, max=2**32 - 1)
LEARNING_RATE = number(gt=0, max=1)
#: Loss weights: non-negative and far below where float32 losses overflow (alpha=1e39 made every loss inf).
LOSS_WEIGHT = number(min=0, max=1e4)
FRACTION_OR_COUNT = either(integer(min=0), number(min=0, max=1))
PER_SIZE = either(POSITIVE, table(POSITIVE, POSITIVE))  # one number, or a {training pairs: value} table
RATIO = number(gt=0, max=1)
#: One number, or a table keyed by training pairs or by data ratios (the authors' KITTI epochs).
PER_SIZE_OR_RATIO = either(POSITIVE, table(POSITIVE, POSITIVE), table(RATIO, POSITIVE))
SHARE = number(gt=0, max=1)
NAMES = list_of(text())
#: KITTI sequences, as numbers or two-digit strings alike ([6] or ["06"]: an unquoted 06 reads as the number 6).
SEQUENCES = list_of(Type("a number in 0..99 or a two-digit string such as '06'", is_sequence))
#: A callback (a logger) config or null; its keys are typed one by one below.
CALLBACK_OR_NULL = Type("a mapping (a callback's config), or null to leave it out",
                        lambda x: x is None or isinstance(x, Mapping), wrong="abc")
LOGGERS = Type("a mapping (one entry per logger), or null", lambda x: x is None or isinstance(x, Mapping), wrong="abc")

#: The type of every config key (see the module docstring). Keep it sorted by group.
SCHEMA: dict[str, Type] = {
    # --- the run ---
    "seed": SEED,
    "finetune": choice(*FINETUNE_MODES),
    "lora.rank": integer(min=1),
    "lora.alpha": number(gt=0),
    "lora.dropout": number(min=0, max=0.999),
    "lora.target_modules": nullable(NAMES, " (null: the backbone's default, geo_transfer/models/lora.py)"),
    "init_ckpt": nullable(text()),
    "ckpt_path": nullable(text()),
    "baseline": nullable(text()),
    "resume": boolean(),
    "force": boolean(),
    "zero_shot": boolean(),
    "sweep_name": nullable(text()),
    "required": NAMES,
    "source": nullable(text()),
    "panel_pairs": COUNT,
    "model.compile": boolean(),
    "model.cache_maps": boolean(),
    "model.maps_dtype": choice("float16", "float32"),
    "model.maps_engine": choice("torch", "onnxruntime"),
    "pool_kernel_by_backbone": table(choice(*BACKBONES), POSITIVE),  # read by an experiment's encoder.pool_kernel
    "optim._target_": text(),
    "optim._partial_": boolean(),
    "optim.lr": LEARNING_RATE,
    "optim.backbone_lr": nullable(LEARNING_RATE, " (null: optim.lr)"),
    "optim.weight_decay": number(min=0, max=1),
    "optim.fused": nullable(boolean()),
    "scheduler._target_": text(),
    "scheduler._partial_": boolean(),
    "test.ckpt": choice("best", "last"),
    "test.baselines": boolean(),
    "test.baseline_names": nullable(NAMES),
    "test.passes": POSITIVE,
    "budget.mode": choice("steps", "epochs"),
    "budget.study": nullable(choice("rigid", "kitti", "flyingthings"), " (null: no study table)"),
    "budget.stopping": nullable(choice("authors", "early_stopping", "none")),
    "budget.epochs": nullable(PER_SIZE_OR_RATIO, " (null: the study's table)"),
    "budget.val_every_n_epochs": nullable(PER_SIZE, " (null: the study's table)"),
    "budget.patience_epochs": nullable(PER_SIZE),
    "budget.tables.*.size_axis": choice("n", "ratio"),
    "budget.tables.*.epochs": PER_SIZE_OR_RATIO,
    "budget.tables.*.val_every_n_epochs": PER_SIZE,
    "budget.tables.*.patience_epochs": nullable(PER_SIZE),
    "budget.tables.*.stopping": choice("authors", "early_stopping", "none"),
    "budget.tables.*.min_share": SHARE,
    "budget.tables.*.min_share_by_backbone": table(choice(*BACKBONES), SHARE),
    "budget.tables.*.max_factor": POSITIVE,
    "budget.tables.*.not_learning": nullable(mapping(" ({metric, at_share, window, threshold})")),
    # --- the protocol (conf/protocol/) ---
    "protocol": choice("authors", "ours"),
    "retry.not_learning": boolean(),
    "retry.seeds": list_of(SEED),
    "retry_of": nullable(text()),
    "paths.*": text(),
    # --- backbone ---
    "backbone.name": choice(*BACKBONES),
    "backbone.pretrained": boolean(),
    "backbone.weights": nullable(text()),
    "backbone.weights_dir": text(),
    "backbone.freeze_blocks": COUNT,
    "backbone.freeze_stem": boolean(),
    "backbone.frozen": boolean(),
    "backbone.ln_post": boolean(),
    "backbone.img_size": POSITIVE,
    "backbone.family": text(),                # restated registry facts in records written before the registry
    "backbone.mean": list_of(number(), 3),
    "backbone.std": list_of(number(gt=0), 3),
    # --- encoder ---
    "encoder.inputs": choice(*FUSIONS),
    "encoder.features": choice(*FEATURES),
    "encoder.conv_channels": list_of(POSITIVE),
    "encoder.pool_kernel": nullable(POSITIVE, " (null: global)"),
    # --- task ---
    "task.name": choice(*TASKS),
    "task.max_angle_deg": number(gt=0, max=180),
    "task.max_shift_px": number(gt=0),
    "task.head.hidden": list_of(POSITIVE),
    "task.head.dropout": number(min=0, lt=1),
    "task.loss.alpha": LOSS_WEIGHT,
    "task.loss.beta": LOSS_WEIGHT,
    "task.loss.delta": number(gt=0, max=1e4),
    "task.head.parametrization": choice("authors", "orthonormal", "pose"),   # conf/f_head/
    "task.head.frame": choice("pixel", "normalized"),
    "task.head.focal": number(gt=0, max=1e3),
    "task.loss.frame": choice("pixel", "normalized"),
    "task.loss.sign": choice("fixed", "align"),
    "task.loss.rotation": LOSS_WEIGHT,      # the pose head's terms (f_head=pose)
    "task.loss.translation": LOSS_WEIGHT,
    "task.pose_metrics": boolean(),
    "task.monitor": text(),
    # --- data ---
    "data._target_": text(),
    "data.root": text(),
    "data.cache_dir": nullable(text()),
    "data.download": boolean(),
    "data.n": nullable(POSITIVE, " (null: the whole split)"),
    "data.ratio": nullable(RATIO, " (null: data.n decides)"),
    "data.grayscale": boolean(),
    "data.eval_crop": choice("center", "random"),
    "data.eval_jitter": boolean(),
    "data.val_window": boolean(),
    "data.jitter_views": choice(*JITTER_VIEWS),
    "data.eval_redraw": choice(*EVAL_REDRAWS),
    "data.split": COUNT,
    "data.n_splits": POSITIVE,
    "data.subset_seed": SEED,
    "data.subset_mode": choice(*SUBSET_MODES),
    "data.eval_seed": SEED,
    "data.batch_size": POSITIVE,
    "data.num_workers": COUNT,
    "data.pin_memory": nullable(boolean()),
    "data.augment_on": choice(*AUGMENT_ON),
    "data.image_size": POSITIVE,
    "data.crop_size": POSITIVE,
    "data.crop": choice(*CROPS),
    "data.mean": list_of(number(), 3),
    "data.std": list_of(number(gt=0), 3),
    "data.max_angle_deg": number(gt=0, max=180),
    "data.max_shift_px": number(gt=0),
    "data.outside": choice(*OUTSIDE),
    "data.fixed_train_pairs": boolean(),
    "data.jitter": Type("null (no jitter) or the mapping of data.jitter.*", lambda x: x is None or isinstance(x, Mapping)),
    "data.jitter.brightness": number(min=0, max=1),
    "data.jitter.contrast": number(min=0, max=1),
    "data.jitter.blur_prob": number(min=0, max=1),
    "data.jitter.blur_sigma": list_of(number(min=0), 2),
    "data.jitter.blur_kernel": nullable(POSITIVE),
    "data.photo_size": POSITIVE,
    "data.tile_stride": POSITIVE,
    "data.train_photos": NAMES,
    "data.val_photos": NAMES,
    "data.test_photos": NAMES,
    "data.val_pairs_per_image": POSITIVE,
    "data.test_pairs_per_image": POSITIVE,
    "data.scene": mapping(),
    "data.val_size": nullable(POSITIVE),
    "data.test_size": nullable(POSITIVE),
    "data.pairing": choice(*PAIRINGS),
    "data.frame_gap": either(POSITIVE, list_of(POSITIVE)),
    "data.frame_range": nullable(list_of(COUNT, 2), " ([start, stop) of the frames used)"),
    "data.min_baseline": number(min=0),
    "data.train_sequences": SEQUENCES,
    "data.val_sequences": SEQUENCES,
    "data.test_sequences": SEQUENCES,
    "data.render_pass": choice("cleanpass", "finalpass"),
    "data.letters": NAMES,
    "data.val_scenes": either(POSITIVE, NAMES),
    "data.focal_px": number(gt=0),
    "data.principal_point": list_of(number(), 2),
    "data.intrinsics_size": list_of(POSITIVE, 2),
    "data.stereo_baseline": number(gt=0),
    "data.correspondences.cache": boolean(),
    "data.correspondences.n_features": COUNT,
    "data.correspondences.ratio": number(gt=0, max=1),
    "data.correspondences.ratio_decay_every": nullable(POSITIVE),
    "data.correspondences.min_points": POSITIVE,
    "data.correspondences.max_points": nullable(POSITIVE),
    "data.correspondences.sed_threshold": number(gt=0),
    "data.correspondences.sed_resolution": choice(*SED_RESOLUTIONS),
    "data.correspondences.threads": nullable(POSITIVE),
    "data.correspondences.lock_timeout": number(gt=0, note=" (seconds)"),
    # --- trainer (Lightning's Trainer arguments) ---
    "trainer._target_": text(),
    "trainer.accelerator": text(),
    "trainer.devices": either(integer(min=-1), text(), list_of(COUNT)),
    "trainer.num_nodes": POSITIVE,
    "trainer.strategy": text(),
    "trainer.precision": either(text(), integer()),
    "trainer.max_steps": integer(min=-1, note=" (-1: trainer.max_epochs decides)"),
    "trainer.max_epochs": integer(min=-1, note=" (-1: trainer.max_steps decides)"),
    "trainer.val_check_interval": either(POSITIVE, number(gt=0, max=1)),
    "trainer.check_val_every_n_epoch": nullable(POSITIVE),
    "trainer.log_every_n_steps": POSITIVE,
    "trainer.num_sanity_val_steps": integer(min=-1),
    "trainer.fast_dev_run": either(boolean(), COUNT),
    "trainer.deterministic": either(boolean(), choice("warn")),
    "trainer.gradient_clip_val": nullable(number(min=0)),
    "trainer.accumulate_grad_batches": POSITIVE,
    "trainer.limit_train_batches": FRACTION_OR_COUNT,
    "trainer.limit_val_batches": FRACTION_OR_COUNT,
    "trainer.limit_test_batches": FRACTION_OR_COUNT,
    "trainer.enable_model_summary": boolean(),
    "trainer.enable_progress_bar": boolean(),
    "trainer.sync_batchnorm": boolean(),
    # --- callbacks and loggers (their constructors' arguments) ---
    "callbacks.*": CALLBACK_OR_NULL,
    "callbacks.*._target_": text(),
    "callbacks.*.dirpath": nullable(text()),
    "callbacks.*.filename": nullable(text()),
    "callbacks.*.monitor": nullable(text()),
    "callbacks.*.mode": choice("min", "max"),
    "callbacks.*.save_last": either(boolean(), choice("link")),
    "callbacks.*.save_top_k": integer(min=-1),
    "callbacks.*.auto_insert_metric_name": boolean(),
    "callbacks.*.save_on_train_epoch_end": nullable(boolean()),
    "callbacks.*.enable_version_counter": boolean(),
    "callbacks.*.logging_interval": nullable(choice("step", "epoch")),
    "callbacks.*.patience": COUNT,
    "callbacks.*.min_delta": number(),
    "logger": LOGGERS,
    "logger.*": CALLBACK_OR_NULL,
    "logger.*._target_": text(),
    "logger.*.save_dir": text(),
    "logger.*.name": nullable(text()),
    "logger.*.version": nullable(either(text(), COUNT)),
    "logger.*.default_hp_metric": boolean(),
}

#: Subtrees that are not ours to type: Hydra's own config.
UNTYPED = ("hydra",)


def entry(key: str, schema: Mapping[str, Type] = SCHEMA) -> Type | None:
    """The type of ``key``: its own entry, else the first pattern (``callbacks.*.monitor``) that matches."""
    if key in schema:
        return schema[key]
    depth = key.count(".")
    return next((t for pattern, t in schema.items()
                 if "*" in pattern and pattern.count(".") == depth and fnmatch.fnmatchcase(key, pattern)), None)


def walk(cfg: DictConfig | Mapping[str, Any], schema: Mapping[str, Type] = SCHEMA):
    """``(key, value, type or None)`` of every value of a config, resolved, depth first; a key whose type is a
    mapping, or whose value is a mapping with an entry that takes it, is not descended into. A value whose
    interpolation cannot be resolved here (``${hydra:...}`` outside a Hydra run) is left out: resolving is
    :func:`geo_transfer.run.prepare.check_resolvers`' part."""

    def plain(v: Any) -> Any:
        return OmegaConf.to_container(v, resolve=True) if OmegaConf.is_config(v) else v

    def visit(node: Any, prefix: str):
        for k in list(node.keys()):
            key = f"{prefix}.{k}" if prefix else str(k)
            if key.split(".")[0] in UNTYPED:
                continue
            try:
                v = node[k]
                is_map = OmegaConf.is_dict(v) or isinstance(v, Mapping)
                value = v if is_map else plain(v)
            except OmegaConfBaseException:
                continue
            t = entry(key, schema)
            if is_map and len(v) and not (t is not None and t.node):
                if t is not None:  # a node entry that does not take the subtree (callbacks.*): check the node
                    yield key, {}, t
                yield from visit(v, key)
            else:
                try:
                    yield key, plain(value), t
                except OmegaConfBaseException:
                    continue

    yield from visit(cfg, "")


def check_types(cfg: DictConfig | Mapping[str, Any], first: Sequence[str] = (),
                schema: Mapping[str, Type] = SCHEMA) -> None:
    """Refuse the first value of ``cfg`` whose key has a type in ``schema`` that it does not fit.

    A key without an entry is not checked here (a test keeps the shipped configs covered; an added ``+key=value``
    is checked by :func:`geo_transfer.run.prepare.check_added_keys`). ``???`` (a value an experiment requires) is
    left to :func:`geo_transfer.run.sweeps.check_required`.

    Args:
        first: keys checked before the others (the command line's overrides), so the message names the key the
            user typed rather than one that interpolates it (``data.max_angle_deg: ${task.max_angle_deg}``).

    Raises:
        ConfigError: ``<key>=<value>: expected <what>``.
    """
    checks = [(key, value, t) for key, value, t in walk(cfg, schema) if t is not None and value != MISSING]
    wanted = {k: i for i, k in enumerate(first)}
    checks.sort(key=lambda c: wanted.get(c[0], len(wanted)))  # stable: the others keep the config's order
    for key, value, t in checks:
        t.check(key, value)


def untyped_keys(cfg: DictConfig | Mapping[str, Any], schema: Mapping[str, Type] = SCHEMA) -> list[str]:
    """The keys of ``cfg`` that have no entry in ``schema`` (the test of the shipped configs)."""
    return [key for key, _, t in walk(cfg, schema) if t is None]


def wrong_value(key: str, schema: Mapping[str, Type] = SCHEMA) -> Any:
    """A value that ``key``'s type refuses (for the tests)."""
    t = entry(key, schema)
    if t is None:
        raise KeyError(key)
    return t.wrong

