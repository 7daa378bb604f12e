"""``model.cache_maps``: training on a fixed backbone's stored maps is training on the images, and a run whose
items are not the same at every epoch is refused before anything is computed."""

from __future__ import annotations

import pytest

from geo_transfer.errors import ConfigError
from geo_transfer.run.training import train

from conftest import FAST_COMMON, compose

# tiny_resnet fixed (the encoder's convolutions and the head train), centre crops, no jitter, small pools
CACHEABLE = ["task=fmatrix", "data=sample", *FAST_COMMON, "f_head=orthonormal", "finetune=head_conv",
             "++data.scene.crop=center", "data.jitter=null", "panel_pairs=0", "++data.scene.train_scenes=12",
             "++data.scene.val_scenes=4", "++data.scene.test_scenes=6", "trainer.max_steps=6",
             "trainer.val_check_interval=3", "data.batch_size=4"]


@pytest.mark.parametrize("head", [["f_head=orthonormal"],
                                  ["f_head=pose", "task.loss.rotation=100", "task.loss.translation=1"]],
                         ids=["orthonormal", "pose-with-pose-terms"])
def test_a_run_on_stored_maps_is_the_run_on_the_images(tmp_path, head):
    on_images = train(compose([*CACHEABLE, *head, "model.cache_maps=false"], tmp_path / "images"))
    on_maps = train(compose([*CACHEABLE, *head, "model.cache_maps=true"], tmp_path / "maps"))
    keys = ["loss", "sed", "rot_err_deg", "t_err_deg"]
    assert on_images["test"]["sed"] > 0
    for k in keys:
        assert on_maps["test"][k] == pytest.approx(on_images["test"][k], rel=1e-4, abs=1e-6), k
    assert on_maps["baselines"]["constant"] == pytest.approx(on_images["baselines"]["constant"], rel=1e-6)
    assert on_maps["val_best"] == pytest.approx(on_images["val_best"], rel=1e-4)


RIGID = ["task=rigid", "data=sample", *FAST_COMMON, "data.tile_stride=128", "data.test_pairs_per_image=1",
         "finetune=head_conv", "panel_pairs=0", "trainer.max_steps=2"]


@pytest.mark.parametrize("overrides, says", [
    ([*CACHEABLE, "finetune=full"], "finetune=head_conv or finetune=head"),
    ([*CACHEABLE, "++data.scene.crop=random"], "data.crop=center"),
    ([*CACHEABLE, "panel_pairs=2"], "panel_pairs=0"),
    ([*CACHEABLE, "test.passes=3"], "test.passes=1"),
    ([*CACHEABLE, "test.baseline_names=[constant,sift_ransac]"], "test.baseline_names"),
    (RIGID, "data.jitter=null"),  # rigid pairs: jittered, and a new transform of every tile at every epoch
    ([*RIGID, "data.jitter=null"], "differs between epochs 0 and 1"),
], ids=["full", "random-crop", "panels", "passes", "sift", "rigid-jitter", "rigid-transform"])
def test_a_run_whose_maps_would_differ_between_steps_is_refused(tmp_path, overrides, says):
    cfg = compose([*overrides, "model.cache_maps=true"], tmp_path)
    with pytest.raises(ConfigError, match="model.cache_maps=true") as e:
        train(cfg)
    assert says in str(e.value)
    assert not (tmp_path / "run" / "metrics.json").exists()
