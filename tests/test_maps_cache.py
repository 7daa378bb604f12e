"""``model.cache_maps``: training on a fixed backbone's stored maps is training on the images; the maps are stored
once, read by a later run (the same test metrics), and computed again when anything they depend on changes; a run
whose items are not the same at every epoch is refused before anything is computed."""

from __future__ import annotations

import logging
import shutil
import sys

import lightning as L
import numpy as np
import pytest
from hydra.utils import instantiate

from geo_transfer.errors import ConfigError
from geo_transfer.run.maps_cache import stored_maps
from geo_transfer.run.training import build_module, train

from conftest import FAST_COMMON, compose

# tiny_resnet fixed (the encoder's convolutions and the head train), centre crops, no jitter, small pools
CACHEABLE = ["task=fmatrix", "model.maps_dtype=float32", "data=sample", *FAST_COMMON, "f_head=orthonormal", "finetune=head_conv",
             "++data.scene.crop=center", "data.jitter=null", "panel_pairs=0", "++data.scene.train_scenes=12",
             "++data.scene.val_scenes=4", "++data.scene.test_scenes=6", "trainer.max_steps=6",
             "trainer.val_check_interval=3", "data.batch_size=4",
             "task.head.hidden=[32,32]"]  # a small head: the maps are what is tested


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


def with_cache(cfg, cache):
    cfg.paths.cache_dir = str(cache)  # data.cache_dir follows it
    return cfg


def test_a_run_on_stored_maps_has_the_test_metrics_of_the_run_that_computed_them(tmp_path, caplog):
    run = [*CACHEABLE, "model.cache_maps=true", "model.maps_dtype=float16"]
    first = train(with_cache(compose(run, tmp_path / "first"), tmp_path / "cache"))
    files = {p: p.stat().st_mtime_ns for p in (tmp_path / "cache" / "maps").glob("*.npy")}
    assert len(files) == 3  # train, val, test
    with caplog.at_level(logging.INFO, logger="geo_transfer.run.maps_cache"):
        second = train(with_cache(compose([*run, "optim.lr=3e-4"], tmp_path / "second"), tmp_path / "cache"))
    assert "read train+val+test" in caplog.text
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "cache" / "maps").glob("*.npy")} == files
    again = train(with_cache(compose(run, tmp_path / "again"), tmp_path / "cache"))
    assert again["test"] == first["test"]
    assert again["baselines"] == first["baselines"]
    assert second["test"] != first["test"]  # another learning rate, the same maps


def maps_of(overrides, tmp_path, cache):
    """What :func:`stored_maps` does for the config ``CACHEABLE + overrides`` with the cache ``cache``."""
    cfg = with_cache(compose([*CACHEABLE, *overrides], tmp_path), cache)
    L.seed_everything(cfg.seed)
    dm = instantiate(cfg.data)
    dm.setup("fit")
    return stored_maps(cfg, build_module(cfg), dm)


@pytest.fixture(scope="module")
def base_maps(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("maps")
    return tmp / "cache", maps_of([], tmp, tmp / "cache")


@pytest.mark.parametrize("overrides, computed", [
    (["seed=1"], ["train", "val", "test"]),  # tiny_resnet's random init: other weights
    (["backbone=tiny_vit"], ["train", "val", "test"]),  # another backbone, its (D, h, w) a ViT's grid
    (["data.crop_size=192", "backbone.img_size=192"], ["train", "val", "test"]),  # input size
    (["data.mean=[0.4,0.5,0.6]"], ["train", "val", "test"]),  # normalization (tiny_resnet's: 0.5)
    (["model.maps_dtype=float16"], ["train", "val", "test"]),
    (["++data.scene.seed=1"], ["train", "val", "test"]),  # other scenes
    (["++data.scene.train_scenes=10"], ["train"]),  # another training pool; the evaluation scenes are the same
    (["data.n=6"], ["train"]),  # a training size: the evaluation maps are the grid's, keyed by their images
    (["data.split=1"], ["train"]),
    (["++data.scene.test_scenes=5"], ["train", "test"]),  # the config of the training maps holds every data key
    (["optim.lr=0.01", "f_head=pose", "task.loss.rotation=10", "data.batch_size=2", "trainer.max_steps=3",
      "data.num_workers=1"], []),  # nothing the maps depend on
], ids=["weights", "backbone", "input-size", "normalization", "dtype", "scene-seed", "pool", "size", "split",
        "test-scenes", "head-lr"])
def test_a_change_of_what_the_maps_depend_on_computes_new_ones(tmp_path, base_maps, overrides, computed):
    cache, (base, done) = base_maps
    maps, now = maps_of(overrides, tmp_path, cache)
    assert now["computed"] == computed
    assert [s for s in ("train", "val", "test") if now["keys"][s] != done["keys"][s]] == computed
    for stage in {"train", "val", "test"} - set(computed):  # read: the maps the base run computed
        np.testing.assert_array_equal(maps[stage].maps, base[stage].maps)
    if "backbone=tiny_vit" in overrides:
        assert maps["train"].maps.shape[2:] != base["train"].maps.shape[2:]


def test_stored_maps_that_are_not_the_backbones_are_computed_again(tmp_path, base_maps, caplog):
    cache, (base, done) = base_maps
    shutil.copytree(cache, tmp_path / "cache")
    _, other = maps_of(["data.mean=[0.4,0.5,0.6]"], tmp_path, tmp_path / "cache")
    for stage in ("train", "val", "test"):  # the maps of other inputs under the base key, digest and all
        for suffix in (".npy", ".npy.sha256"):
            shutil.copy(tmp_path / "cache" / "maps" / f"{stage}-{other['keys'][stage]}{suffix}",
                        tmp_path / "cache" / "maps" / f"{stage}-{done['keys'][stage]}{suffix}")
    with caplog.at_level(logging.WARNING, logger="geo_transfer.run.maps_cache"):
        maps, now = maps_of([], tmp_path, tmp_path / "cache")
    assert now["computed"] == ["train", "val", "test"]
    assert "differ from the backbone's maps" in caplog.text
    np.testing.assert_array_equal(maps["train"].maps, base["train"].maps)


def test_prepare_stores_the_maps_a_grid_job_reads(tmp_path):
    from geo_transfer.data.commands.prepare import prepare

    totals = prepare([*CACHEABLE, "model.cache_maps=true", f"paths.cache_dir={tmp_path / 'cache'}"], workers=1)
    assert totals["maps_computed"] == 3
    _, done = maps_of(["optim.lr=0.01"], tmp_path, tmp_path / "cache")
    assert done["read"] == ["train", "val", "test"]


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


def test_the_items_kept_beside_the_maps_hold_no_worker_memory():
    # A tensor a loader worker sends lives in shared memory and keeps a file descriptor open while it lives; the
    # items of f_sanity's 4,096 pairs, kept beside their maps, ran the process out of descriptors ("received 0
    # items of ancdata") until compute_maps copied them out.
    import torch
    from torch.utils.data import Dataset

    from geo_transfer.run.maps_cache import compute_maps

    class Pairs(Dataset):
        def __len__(self):
            return 20

        def __getitem__(self, i):
            return {"img1": torch.rand(3, 8, 8), "img2": torch.rand(3, 8, 8), "target": torch.full((3,), float(i)),
                    "meta": {"xy": torch.tensor([i, i])}}

    class Backbone(torch.nn.Module):
        family = "vit"

        def forward(self, x):
            return type("Out", (), {"map": x[:, :2, ::2, ::2]})()

    maps, items, side = compute_maps(Backbone(), Pairs(), torch.device("cpu"), "float32", "test pairs", workers=1)
    assert maps.shape == (20, 2, 2, 4, 4) and side == 8
    assert [float(it["target"][0]) for it in items] == list(range(20))
    assert not any(it["target"].is_shared() or it["meta"]["xy"].is_shared() for it in items)


def test_onnxruntime_computes_the_modules_maps_under_its_own_key(tmp_path, base_maps, caplog):
    cache, (base, done) = base_maps
    maps, now = maps_of(["model.maps_engine=onnxruntime"], tmp_path, cache)
    assert now["computed"] == ["train", "val", "test"]
    assert all(now["keys"][s] != done["keys"][s] for s in ("train", "val", "test"))  # never mixed with the module's
    for stage in ("train", "val", "test"):  # the module's maps (float32, stored by the base run) to rounding
        scale = float(np.abs(base[stage].maps).max())
        np.testing.assert_allclose(maps[stage].maps, base[stage].maps, rtol=0, atol=1e-5 * scale)
    with caplog.at_level(logging.WARNING, logger="geo_transfer.run.maps_cache"):
        _, again = maps_of(["model.maps_engine=onnxruntime", "optim.lr=0.01"], tmp_path, cache)
    assert again["read"] == ["train", "val", "test"] and "differ" not in caplog.text  # checked against the module


def test_onnxruntime_missing_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime raises ImportError
    with pytest.raises(ConfigError, match="pip install onnxruntime"):
        maps_of(["model.maps_engine=onnxruntime"], tmp_path, tmp_path / "cache")
    assert not list((tmp_path / "cache" / "maps").glob("*"))  # refused before any maps were computed


def test_a_batch_of_stored_maps_is_its_items_read_one_by_one():
    """``PairMaps.__getitems__`` (what a loader calls for a batch) against ``__getitem__``, through the training
    order's ``EpochItems``: the same maps (float16 widened exactly), keys and order, in one call."""
    import torch

    from geo_transfer.data.pairs.base import EpochItems
    from geo_transfer.run.maps_cache import PairMaps

    rng = np.random.default_rng(0)
    maps = rng.normal(size=(5, 2, 4, 3, 3)).astype(np.float16)
    items = [{"F": torch.full((3, 3), float(i)), "meta": {"index": i}} for i in range(5)]
    pm = PairMaps(None, maps, items, side=224)
    ks = [7, 9, 5, 8]  # items 2, 4, 0, 3 of epoch 1 of a 5-item set
    many, one = EpochItems(pm, 0).__getitems__(ks), [EpochItems(pm, 0)[k] for k in ks]
    assert [it["meta"]["index"] for it in EpochItems(pm, 0).__getitems__([4, 5])] == [4, 0]  # across an epoch's end
    assert [it["meta"]["index"] for it in many] == [k % 5 for k in ks]
    for a, b in zip(many, one, strict=True):
        assert set(a) == set(b) and a["input_side"] == b["input_side"] == 224
        for k in ("map1", "map2", "F"):
            assert a[k].dtype == b[k].dtype == torch.float32 and torch.equal(a[k], b[k]), k
    assert torch.equal(many[0]["map2"], torch.from_numpy(maps[2, 1].astype(np.float32)))
    called = []
    pm.__getitems__ = lambda idx: called.append(idx) or PairMaps.__getitems__(pm, idx)
    EpochItems(pm, 0).__getitems__(ks)
    assert called == [[2, 4, 0, 3]]  # one call for the batch


def test_the_maps_writer_stores_what_np_save_would_or_nothing(tmp_path):
    """``AtomicNpyWriter`` (the maps written as computed, never held whole): the bytes of ``np.save`` of the whole
    array and a digest the cache's reader accepts; a failure or a short write leaves no file."""
    from geo_transfer.data.pairs.images import AtomicNpyWriter, _load_cached, atomic_save_npy, digest_path

    a = np.random.default_rng(1).integers(0, 255, (7, 2, 3, 4), dtype=np.uint8)
    with AtomicNpyWriter(tmp_path / "parts.npy", a.shape, np.uint8) as w:
        for s in range(0, 7, 3):
            w.write(a[s : s + 3])
    atomic_save_npy(tmp_path / "whole.npy", a)
    assert (tmp_path / "parts.npy").read_bytes() == (tmp_path / "whole.npy").read_bytes()
    assert digest_path(tmp_path / "parts.npy").read_text() == digest_path(tmp_path / "whole.npy").read_text()
    assert np.array_equal(_load_cached(tmp_path / "parts.npy", a.shape), a)
    with pytest.raises(ValueError, match="5 rows written of 7"):
        with AtomicNpyWriter(tmp_path / "short.npy", a.shape, np.uint8) as w:
            w.write(a[:5])
    with pytest.raises(RuntimeError, match="stopped"):
        with AtomicNpyWriter(tmp_path / "failed.npy", a.shape, np.uint8) as w:
            w.write(a[:3])
            raise RuntimeError("stopped")
    with pytest.raises(ValueError, match="does not fit"):
        with AtomicNpyWriter(tmp_path / "wide.npy", a.shape, np.uint8) as w:
            w.write(np.zeros((1, 2, 3, 5), np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["parts.npy", "parts.npy.sha256", "whole.npy",
                                                          "whole.npy.sha256"]
