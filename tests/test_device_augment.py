"""Batched augmentation on the training device against the per-item (OpenCV) path, at the same parameters,
for both tasks: rigid pairs, and F pairs of the planar scenes and of the real KITTI slice."""

import cv2
import numpy as np
import pytest
import torch

from geo_transfer.data.kitti.kitti_datamodule import KittiDataModule
from geo_transfer.data.pairs.base import collate_pairs
from geo_transfer.data.pairs.device_augment import (
    DEVICE_AUGMENT_KEY,
    LAYOUT_KEY,
    PACKED_KEY,
    ViewsFile,
    apply_device_augment,
    gaussian_kernels,
)
from geo_transfer.data.pairs.fmatrix_dataset import FundamentalPairDataset
from geo_transfer.data.pairs.images import Jitter, resize, to_uint8
from geo_transfer.data.pairs.rigid_pairs import RigidPairDataset
from geo_transfer.data.sample.photos import load_photo
from geo_transfer.data.sample.planar_datamodule import PlanarDataModule
from geo_transfer.data.sample.sample_datamodule import SampleDataModule

MEAN, STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
PHOTOS = ("astronaut", "coffee", "rocket", "camera")


@pytest.fixture(scope="module")
def images():
    return np.stack([resize(load_photo(n), 256) for n in PHOTOS])


def _pair(images, augment_on, outside, jitter):
    return RigidPairDataset(images, np.arange(len(images)), train=True, jitter=jitter, mean=MEAN, std=STD,
                            outside=outside, augment_on=augment_on)


def _levels(x):
    return np.stack([to_uint8(im, MEAN, STD) for im in x]).astype(np.int16)


def assert_same_batches(bd, bw, *, exact=(), warped=False):
    """``bd`` (rendered on the device) against ``bw`` (per item): the same keys, every target tensor and ``meta``
    identical, images equal up to rounding (``exact``: these image keys to the level)."""
    assert set(bd) == set(bw)
    for k, v in bw.items():
        if torch.is_tensor(v) and k not in ("img1", "img2"):  # targets: computed in the worker on both paths
            assert torch.equal(bd[k], v), k
    assert bd["meta"] == bw["meta"]
    for k in ("img1", "img2"):
        assert bd[k].shape == bw[k].shape and bd[k].dtype == torch.float32
        d = np.abs(_levels(bd[k]) - _levels(bw[k]))
        if k in exact:
            assert d.max() == 0, k
        elif warped:
            # OpenCV's fixed-point bilinear weights and its uint8 rounding between warp and jitter: a level or
            # two, on few pixels; a wrong crop, angle, shift, border or jitter parameter moves most pixels by far more.
            assert d.mean() < 0.25, (k, d.mean())
            assert np.mean(d > 2) < 2e-3, (k, np.mean(d > 2))
        else:  # crop and jitter only: float rounding before the uint8 truncation flips a level, rarely
            assert d.max() <= 1 and np.mean(d > 0) < 1e-4, (k, d.max(), np.mean(d > 0))


@pytest.mark.parametrize("outside", ["black", "source"])
@pytest.mark.parametrize("jitter", [None, Jitter(), Jitter(0.2, 0.2, 0.5, (0.1, 1.5), None)],
                         ids=["no-jitter", "authors-jitter", "demo-jitter"])
def test_batched_device_path_matches_per_item_path(images, outside, jitter):
    worker, device = _pair(images, "worker", outside, jitter), _pair(images, "device", outside, jitter)
    items_w, items_d = [], []
    for i in range(len(images)):
        for rep in range(2):
            torch.manual_seed(100 * i + rep)  # the item generator's seed: the same for both paths
            items_w.append(worker[i])
            torch.manual_seed(100 * i + rep)
            items_d.append(device[i])
    bw = collate_pairs(items_w)
    bd = apply_device_augment(collate_pairs(items_d))
    assert set(bw) >= {"target", "angle_deg", "shift_px"}
    # no jitter: the crop is the source itself, exactly
    assert_same_batches(bd, bw, exact=("img1",) if jitter is None else (), warped=True)


def test_gaussian_kernels_match_opencv():
    sig = torch.tensor([0.1, 0.35, 1.5, 0.0])
    for size in (3, None):
        kern = gaussian_kernels(sig, size)
        for s, k in zip(sig.tolist(), kern, strict=True):
            if s == 0:
                ref = np.zeros(len(k))
                ref[len(k) // 2] = 1
            else:
                n = size or (int(round(s * 8 + 1)) | 1)
                ref = np.zeros(len(k))
                ref[(len(k) - n) // 2: (len(k) + n) // 2] = cv2.getGaussianKernel(n, s, cv2.CV_64F)[:, 0]
            np.testing.assert_allclose(k.numpy(), ref, atol=1e-7)


def assert_loaders_match(w, d, epochs: int = 2, *, warped: bool, exact=(), sent=None) -> None:
    """The training loaders of two set-up data modules (per item ``w``, device ``d``), epoch by epoch: the device
    path renders what the per-item path loads, through the data module's own batch hook. ``sent``: the tensors a
    device batch carries (packed in one), when the test says which."""
    n = 0
    for epoch in range(epochs):
        lw, ld = w.train_dataloader(), d.train_dataloader()
        lw.sampler.set_epoch(epoch)
        ld.sampler.set_epoch(epoch)
        for bw, bd in zip(lw, ld, strict=True):
            # the worker only reads the sources, and sends every tensor of the batch in one piece
            assert set(bd) == {"meta", DEVICE_AUGMENT_KEY, PACKED_KEY, LAYOUT_KEY}, set(bd)
            keys = {k for k, *_ in bd[LAYOUT_KEY]}
            assert "crop_xy" in keys and "img1" not in keys
            if sent is not None:
                assert keys == sent, keys
            bd = d.on_after_batch_transfer(bd, 0)
            assert_same_batches(bd, bw, warped=warped, exact=exact)
            n += 1
    assert n >= epochs


def test_loader_batches_are_the_same_function_of_seed_epoch_and_item():
    """Rigid pairs through the training loader."""
    def dm(augment_on):
        d = SampleDataModule(train_photos=["astronaut", "camera"], val_photos=["clock"], test_photos=["coffee"],
                             tile_stride=64, n_splits=1, batch_size=4, num_workers=0, augment_on=augment_on,
                             outside="black", jitter=dict(blur_kernel=3))
        d.setup()
        return d

    assert_loaders_match(dm("worker"), dm("device"), warped=True)
    with pytest.raises(ValueError, match="data.augment_on='gpu' is unknown"):
        dm("gpu")


def planar_dm(augment_on: str, cache_dir=None) -> PlanarDataModule:
    dm = PlanarDataModule(train_photos=["astronaut", "camera"], val_photos=["clock"],
                          test_photos=["coffee"], scene=dict(train_scenes=12, val_scenes=2, test_scenes=2), n_splits=1,
                          batch_size=4, num_workers=0, augment_on=augment_on, mean=MEAN, std=STD, cache_dir=cache_dir)
    dm.setup()
    return dm


def test_planar_fmatrix_loader_batches_match_on_both_paths(tmp_path):
    """F pairs of the planar scenes (no jitter there): the same crops to the level, the same F, points, cameras."""
    w, d = planar_dm("worker", tmp_path), planar_dm("device", tmp_path)
    assert d.val_set.augment_on == "device" and "img1" in d.val_set[0]  # evaluation items: rendered in the worker
    # views in the image cache: the batch names their rows, and the renderer reads the crops from the file
    assert d.train_set.device_augment.views is not None
    geometry = {"F", "pts1", "pts2", "pts_mask", "K1", "K2", "R", "t"}
    assert_loaders_match(w, d, warped=False, exact=("img1", "img2"), sent={"views", "crop_xy", "jitter", *geometry})
    # views in memory (no cache folder): the crop windows travel instead, and render the same crops
    w, d = planar_dm("worker"), planar_dm("device")
    assert d.train_set.device_augment.views is None
    assert_loaders_match(w, d, warped=False, exact=("img1", "img2"), sent={"src1", "src2", "crop_xy", "jitter",
                                                                            *geometry})


@pytest.mark.parametrize("jitter", [Jitter(), Jitter(0.2, 0.2, 0.5, (0.1, 1.5), None)], ids=["authors", "sized-blur"])
def test_fmatrix_items_with_jitter_match_on_both_paths(jitter):
    """The F item dataset with colour jitter and blur, at the same item generators on both paths."""
    base = planar_dm("worker").train_set

    def dataset(augment_on):
        return FundamentalPairDataset(base.images, base.records, base.points, train=True, jitter=jitter, mean=MEAN,
                                      std=STD, augment_on=augment_on)

    worker, device = dataset("worker"), dataset("device")
    items_w, items_d = [], []
    for i in range(len(base)):
        torch.manual_seed(i)  # the item generator's seed: the same for both paths
        items_w.append(worker[i])
        torch.manual_seed(i)
        items_d.append(device[i])
    bw, bd = collate_pairs(items_w), apply_device_augment(collate_pairs(items_d))
    assert set(bw) >= {"F", "pts1", "pts2", "pts_mask", "K1", "K2", "R", "t"}
    assert_same_batches(bd, bw, warped=False)
    # the jitter did change the images (the comparison above is not of two unjittered crops)
    plain = dataset("worker")
    plain.jitter = None
    torch.manual_seed(0)
    assert np.abs(_levels(plain[0]["img1"][None]) - _levels(bw["img1"][:1])).mean() > 1


@pytest.mark.realdata
def test_kitti_loader_batches_match_on_both_paths(shared_data, tmp_path):
    """The real KITTI slice (sequence 01, with the authors' jitter): both paths through the training loader."""
    def dm(augment_on):
        d = KittiDataModule(root=str(shared_data / "kitti_odometry"), train_sequences=["01"], val_sequences=["01"],
                            test_sequences=["01"], frame_range=[0, 12], n_splits=1, val_size=2, test_size=2,
                            batch_size=4, num_workers=0, cache_dir=str(tmp_path), mean=MEAN, std=STD,
                            jitter=dict(brightness=0.3, contrast=0.3, blur_prob=1.0, blur_sigma=[0.1, 0.35],
                                        blur_kernel=3), augment_on=augment_on)
        d.setup()
        return d

    w, d = dm("worker"), dm("device")
    assert d.train_set.images.shape[1:] == (256, 256, 3)  # the 1241x376 views resized, as every F dataset's
    assert_loaders_match(w, d, epochs=1, warped=False)


def test_fmatrix_training_on_the_device_path_follows_the_per_item_path(tmp_path):
    """Through Lightning: the data module's hook renders F batches, and training sees what the per-item path gives."""
    from geo_transfer.run.training import train

    from conftest import FAST_COMMON, compose

    short = ["task=fmatrix", "data=sample", *FAST_COMMON, "+data.scene.train_scenes=8", "+data.scene.val_scenes=4",
             "+data.scene.test_scenes=4", "trainer.max_steps=2", "trainer.val_check_interval=2",
             "+trainer.limit_val_batches=1", "seed=5"]
    runs = {on: train(compose([*short, f"data.augment_on={on}"], tmp_path / on))["test"] for on in ("worker", "device")}
    assert runs["device"]["sed"] > 0
    # the same pairs up to float rounding of the normalization: the same two steps, the same test numbers
    assert runs["device"] == pytest.approx(runs["worker"], rel=1e-3)



def test_training_on_the_device_path_is_reproducible(tmp_path):
    """Through Lightning: the batch is rendered in on_after_batch_transfer, and a seed fixes the run."""
    from geo_transfer.run.training import train

    from conftest import FAST_RIGID, compose

    short = ["trainer.max_steps=3", "trainer.val_check_interval=3", "+trainer.limit_val_batches=2",
             "data.augment_on=device", "data.num_workers=1"]
    runs = [train(compose([*FAST_RIGID, *short, "seed=3"], tmp_path / str(i)))["test"] for i in range(2)]
    assert runs[0] == runs[1]
    assert runs[0]["shift_l2_px"] > 0


@pytest.mark.slow
def test_fmatrix_device_path_trains_on_two_ddp_ranks(tmp_path):
    """Under DDP every rank's data module renders its own batches (Lightning calls its hook on each rank)."""
    import json

    from test_ddp import _run

    from conftest import FAST_COMMON

    run = tmp_path / "ddp"
    _run("train.py", ["task=fmatrix", "data=sample", *FAST_COMMON, "+data.scene.train_scenes=8",
                      "+data.scene.val_scenes=4", "+data.scene.test_scenes=4", "trainer.max_steps=2",
                      "trainer.val_check_interval=2", "trainer=ddp_cpu", "data.augment_on=device",
                      f"paths.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={run}"])
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["test"]["sed"] > 0
    assert (run / "train_ddp_process_1.log").is_file()  # the second rank trained too


def test_a_worker_sends_a_device_batch_in_one_shared_piece_that_renders_as_in_process(tmp_path):
    """Through a loader worker: the batch's tensors travel as one flat tensor in shared memory, and unpacked and
    rendered in this process (the views read from the image cache here) they are the in-process loader's."""
    d0 = planar_dm("device", tmp_path)
    d1 = planar_dm("device", tmp_path)
    d1.num_workers = 1
    b0, b1 = next(iter(d0.train_dataloader())), next(iter(d1.train_dataloader()))
    assert b1[PACKED_KEY].is_shared() and b1[PACKED_KEY].dtype == torch.uint8
    assert [k for k, *_ in b1[LAYOUT_KEY]] == [k for k, *_ in b0[LAYOUT_KEY]]
    r0, r1 = apply_device_augment(b0), apply_device_augment(b1)
    assert set(r0) == set(r1) and r1["img1"].shape == (4, 3, 224, 224)
    for k, v in r0.items():
        if torch.is_tensor(v):
            assert v.dtype == r1[k].dtype and torch.equal(v, r1[k]), k
    assert r1["pts_mask"].dtype == torch.bool and r1["F"].dtype == torch.float32


def test_pack_and_unpack_give_back_every_tensor_exactly():
    from geo_transfer.data.pairs.device_augment import pack_tensors, unpack_tensors

    batch = {"a": torch.arange(5, dtype=torch.int64), "m": torch.tensor([True, False, True]),
             "x": torch.randn(2, 3, dtype=torch.float32), "h": torch.randn(3, dtype=torch.float64),
             "u": torch.arange(7, dtype=torch.uint8).view(7, 1), "meta": [{"i": 0}]}
    want = {k: v.clone() if torch.is_tensor(v) else v for k, v in batch.items()}
    packed = pack_tensors(dict(batch))
    assert set(packed) == {"meta", PACKED_KEY, LAYOUT_KEY} and packed[PACKED_KEY].dim() == 1
    out = unpack_tensors(packed)
    assert set(out) == set(want) and out["meta"] == want["meta"]
    for k, v in want.items():
        if torch.is_tensor(v):
            assert out[k].dtype == v.dtype and out[k].shape == v.shape and torch.equal(out[k], v), k


def test_a_views_file_is_only_a_whole_memory_mapped_file_and_refuses_a_changed_one(tmp_path):
    views = np.random.default_rng(0).integers(0, 255, (3, 8, 8, 3), dtype=np.uint8)
    path = tmp_path / "views.npy"
    np.save(path, views)
    mapped = np.load(path, mmap_mode="r")
    vf = ViewsFile.of(mapped)
    assert vf is not None and ViewsFile.of(views) is None and ViewsFile.of(mapped[1:]) is None
    a, b = vf.windows(torch.tensor([[2, 0]]), torch.tensor([[3, 1]]), 4)
    assert torch.equal(a[0], torch.from_numpy(views[2, 1:5, 3:7])) and torch.equal(b[0], torch.from_numpy(views[0, 1:5, 3:7]))
    import pickle

    assert len(pickle.dumps(vf)) < 1000  # as a loader worker sends it with every batch: the path, never the array
    moved = pickle.loads(pickle.dumps(vf))
    np.save(path, views[::-1].copy())  # replaced after the data set was built
    ViewsFile._open.clear()  # as in a process that maps it for the first time now
    with pytest.raises(RuntimeError, match="views.npy changed after its data set was built"):
        moved.rows()
