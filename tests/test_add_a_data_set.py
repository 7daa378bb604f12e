"""Adding a data set is one folder plus one config file: the recipe of ``docs/extending.md``, followed step by step.

1. A folder with the data module (and its reader): here a rigid data set of PNG files under
   ``<root>/{train,val,test}/``, built on :class:`~geo_transfer.data.pairs.rigid_pairs.RigidDataModule`, whose
   only duty is :meth:`~geo_transfer.data.pairs.rigid_pairs.RigidDataModule.sources`. In the project the folder
   is ``geo_transfer/data/<name>/``; the test makes it as a package on a temporary import path, since a test
   does not write into the source tree.
2. ``conf/data/<name>.yaml``: the shared blocks (``_input``, ``_jitter@jitter``) in its defaults, the
   ``_target_`` and the data set's own keys. Here a copy of ``conf/`` in a temporary folder.
3. ``python train.py data=<name> task=rigid``: composed as ``train.py`` does and trained for two steps.
"""

from __future__ import annotations

import json
import shutil
import textwrap

import cv2
import numpy as np
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf, open_dict

from geo_transfer.run.training import train

from conftest import CONF_DIR, FAST_COMMON

MODULE = '''
"""Toy rigid pairs: the PNG files of ``<root>/{train,val,test}/``."""

from functools import partial
from pathlib import Path

from geo_transfer.data.pairs.images import list_images, read_image
from geo_transfer.data.pairs.rigid_pairs import RigidDataModule
from geo_transfer.errors import DataNotFoundError


class ToyDataModule(RigidDataModule):
    """Rigid pairs from the images of one folder per stage.

    Args (beyond :class:`RigidDataModule`):
        root: holds ``train/``, ``val/`` and ``test/``.
    """

    name = "toy"

    def __init__(self, *, root: str, **kwargs) -> None:
        super().__init__(**kwargs)
        self.root = Path(root)

    def sources(self):
        out = {}
        for stage in ("train", "val", "test"):
            folder = self.root / stage
            if not folder.is_dir():
                raise DataNotFoundError(f"data.root={self.root} has no {stage}/ folder")
            files = list_images(folder)
            out[stage] = ([partial(read_image, f) for f in files], [str(f) for f in files])
        return out
'''

CONFIG = '''
# Toy rigid pairs (toy/toy_datamodule.py): <root>/{train,val,test}/*.png.
defaults:
  - _input
  - _jitter@jitter
  - _self_
_target_: toy.toy_datamodule.ToyDataModule
root: ???
n: null
split: 0
n_splits: 2
subset_seed: 0
eval_seed: 1234
val_pairs_per_image: 1
test_pairs_per_image: 1
max_angle_deg: ${oc.select:task.max_angle_deg,30}
max_shift_px: ${oc.select:task.max_shift_px,32}
outside: black
augment_on: worker
batch_size: 4
num_workers: 0
pin_memory: false
'''


def write_images(root, counts=(("train", 8), ("val", 2), ("test", 2))):
    rng = np.random.default_rng(0)
    for stage, n in counts:
        (root / stage).mkdir(parents=True)
        for i in range(n):
            noise = rng.uniform(0, 255, (40, 40, 3)).astype(np.float32)
            img = cv2.GaussianBlur(cv2.resize(noise, (300, 280), interpolation=cv2.INTER_CUBIC), (0, 0), 2)
            cv2.imwrite(str(root / stage / f"{i:03d}.png"), np.clip(img, 0, 255).astype(np.uint8))


def test_a_new_data_set_is_one_folder_and_one_config(tmp_path, monkeypatch):
    # 1. the folder: the data module beside its reader, importable by its dotted path
    package = tmp_path / "src" / "toy"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "toy_datamodule.py").write_text(textwrap.dedent(MODULE))
    monkeypatch.syspath_prepend(str(tmp_path / "src"))
    # 2. the config file, beside the shipped ones
    conf = tmp_path / "conf"
    shutil.copytree(CONF_DIR, conf)
    (conf / "data" / "toy.yaml").write_text(CONFIG.lstrip())
    images = tmp_path / "images"
    write_images(images)
    # 3. compose as train.py does, and train
    overrides = ["data=toy", "task=rigid", f"data.root={images}", *FAST_COMMON, "trainer.max_steps=2",
                 "trainer.val_check_interval=2", "+trainer.limit_val_batches=1"]
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        cfg = compose(config_name="train", overrides=overrides)
    with open_dict(cfg):
        for key in ("output_dir", "cache_dir", "weights_dir", "log_dir"):
            cfg.paths[key] = str(tmp_path / key)
    # the shared blocks arrive whole: the same jitter and input keys as a shipped data set
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        shipped = compose(config_name="train", overrides=["data=imagenette", "task=rigid", *FAST_COMMON])
    assert OmegaConf.to_container(cfg.data.jitter) == OmegaConf.to_container(shipped.data.jitter)
    for key in ("image_size", "crop_size", "mean", "std"):
        assert cfg.data[key] == shipped.data[key], key

    metrics = train(cfg)

    assert metrics["data"] == "toy" and metrics["task"] == "rigid"
    assert metrics["n_train"] == 8 // 2  # split 0 of n_splits=2 over the 8 training images
    stored = json.loads((tmp_path / "output_dir" / "metrics.json").read_text())
    assert all(np.isfinite(stored["test"][k]) for k in ("shift_l2_px", "angle_mae_deg")), stored["test"]
