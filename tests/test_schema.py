"""Every config key has a type (geo_transfer/run/schema.py), every shipped config fits it, and a value of the wrong
type stops a run before any data is read, with one line naming the key."""

from __future__ import annotations

import re

import pytest

from geo_transfer.errors import ConfigError
from geo_transfer.run import prepare
from geo_transfer.run.schema import check_types, entry, untyped_keys, wrong_value

from conftest import CONF_DIR, ROOT

GROUPS = {g.name: sorted(p.stem for p in g.glob("*.yaml") if not p.stem.startswith("_"))
          for g in sorted(CONF_DIR.iterdir()) if g.is_dir() and g.name != "hydra"}
#: Compositions in which every key of the shipped configs appears (the F data sets' keys need task=fmatrix).
BASES = [("train", ()), ("train", ("task=fmatrix",)), ("train", ("task=fmatrix", "data=flyingthings")),
         ("train", ("data=sample",)), ("train", ("data=sample", "task=fmatrix")), ("train", ("experiment=cross_domain",)),
         ("eval", ())]


@pytest.fixture(scope="module")
def composed(tmp_path_factory):
    """``composed(config_name, overrides)``: a composed config as ``conftest.compose`` makes it, cached
    (composing is what these tests spend their time on)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from omegaconf import open_dict

    tmp = tmp_path_factory.mktemp("schema")
    cache = {}

    def get(name: str, overrides=()):
        key = (name, tuple(overrides))
        if key not in cache:
            with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
                cfg = hydra_compose(config_name=name, overrides=list(overrides))
            with open_dict(cfg):
                for sub in ("output_dir", "cache_dir", "weights_dir", "log_dir"):
                    cfg.paths[sub] = str(tmp / sub)
            cache[key] = cfg
        return cache[key]

    return get


def test_every_key_of_every_config_group_option_has_a_type_and_fits_it(composed):
    missing: dict[str, list[str]] = {}
    for name in ("train", "eval"):
        for group, options in GROUPS.items():
            for option in options:
                # f_head is chosen inside conf/task/fmatrix.yaml: it exists only for the F task
                cfg = composed(name, [*(["task=fmatrix"] if group == "f_head" else []), f"{group}={option}"])
                for key in untyped_keys(cfg):
                    missing.setdefault(key, []).append(f"{name}: {group}={option}")
                check_types(cfg)  # the shipped values fit their own types
    assert not missing, ("keys without a type: add one line each to SCHEMA in geo_transfer/run/schema.py: "
                         + "; ".join(f"{k} ({v[0]})" for k, v in missing.items()))


def test_a_key_without_a_type_is_found(composed):
    from omegaconf import open_dict

    cfg = composed("train", ["data=sample"]).copy()
    with open_dict(cfg):
        cfg.data.new_knob = 3
        cfg.task.head.param = "svd"
    assert untyped_keys(cfg) == ["data.new_knob", "task.head.param"]


def _readme_keys() -> list[str]:
    """The config keys the README and ``docs/`` set or name: ``key=value`` and `` `data.num_workers` `` (a group
    choice such as ``data=kitti`` and Hydra's own keys left out)."""
    text = "\n".join(p.read_text() for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))])
    found = re.findall(r"(?<![\w.+/-])([a-z_]+(?:\.[a-z_0-9@]+)*)=", text)
    found += re.findall(r"`([a-z_]+(?:\.[a-z_0-9@]+)+)`", text)
    return sorted({k for k in found if k not in GROUPS and not k.startswith("hydra.")})


def test_every_key_the_readme_sets_refuses_a_value_of_the_wrong_type(composed):
    from omegaconf import OmegaConf, open_dict

    def base_of(key):  # the first composition in which the key is a config value (None: a file or record key)
        return next(((name, base) for name, base in BASES
                     if OmegaConf.select(composed(name, base), key, default="<absent>") != "<absent>"), None)

    keys = {k: b for k in _readme_keys() if (b := base_of(k)) is not None}
    assert {"data.n", "data.split", "optim.lr", "backbone.freeze_blocks", "backbone.img_size", "encoder.inputs",
            "trainer.max_steps", "data.subset_seed", "force", "zero_shot", "finetune"} <= set(keys)  # found them
    untyped = [key for key in keys if entry(key) is None]
    assert not untyped, f"README keys without a type in geo_transfer/run/schema.py: {untyped}"
    for key, (name, base) in keys.items():
        cfg = composed(name, base).copy()
        with open_dict(cfg):
            OmegaConf.update(cfg, key, wrong_value(key), merge=False, force_add=True)
        with pytest.raises(ConfigError, match=rf"^{re.escape(key)}=.*: expected ") as refused:
            prepare.check_numbers(cfg, [f"{key}=..."])
        assert "\n" not in str(refused.value)


# --- the command line: exit 2, one error line, before any data is read ---------------------------------------

TINY = ["task=rigid", "data=sample", "backbone=tiny_resnet", "trainer=cpu", "logger=none", "data.num_workers=0"]


@pytest.mark.parametrize("override, pattern", [
    ("data.batch_size=abc", r"data\.batch_size='abc': expected a positive integer$"),
    ("data.batch_size=0", r"data\.batch_size=0: expected a positive integer$"),
    ("seed=abc", r"seed='abc': expected an integer in \[0, 4294967295\]$"),
    ("trainer.max_steps=abc", r"trainer\.max_steps='abc': expected an integer >= -1 \(-1: trainer\.max_epochs"),
    ("data.split=7", r"data\.split=7 is not one of the data\.n_splits=2 disjoint training subsets"),
    ("optim.lr=1e6", r"optim\.lr=1000000\.0: expected a number in \(0, 1\]$"),
    ("task.loss.alpha=1e39", r"task\.loss\.alpha=1e\+39: expected a number in \[0, 10000\]$"),
    ("backbone.frozen=maybe", r"backbone\.frozen='maybe': expected true or false$"),
    ("test.ckpt=best_one", r"test\.ckpt='best_one': expected one of best, last$"),
    ("encoder.conv_channels=[16,x]", r"encoder\.conv_channels=\[16, 'x'\]: expected a list of items, each a positive"),
])
def test_a_wrong_value_exits_2_with_one_line_before_any_data_is_read(tmp_path, monkeypatch, capsys, override,
                                                                      pattern):
    from test_bad_input import _refused

    from conftest import run_main as _main

    run = tmp_path / "run"
    line = _refused(_main("train.py", [*TINY, override], run, monkeypatch, capsys), pattern, run)
    assert line.startswith("error: ")
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())  # nothing was read


def test_the_message_names_the_key_the_command_line_set(composed):
    # data.max_angle_deg follows task.max_angle_deg: the error names the key that was typed, not its copy
    cfg = composed("train", ["task=rigid", "task.max_angle_deg=wide"])
    with pytest.raises(ConfigError, match=r"^task\.max_angle_deg='wide': expected a number in \(0, 180\]$"):
        prepare.check_numbers(cfg, ["task.max_angle_deg=wide"])
