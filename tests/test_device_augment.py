"""Batched augmentation on the training device against the per-item (OpenCV) path, at the same parameters."""

import cv2
import numpy as np
import pytest
import torch

from geo_transfer.data.base import collate_pairs
from geo_transfer.data.device_augment import apply_device_augment, gaussian_kernels
from geo_transfer.data.images import Jitter, resize, to_uint8
from geo_transfer.data.photos import load_photo
from geo_transfer.data.planar_datamodule import PlanarDataModule
from geo_transfer.data.rigid_pairs import RigidPairDataset
from geo_transfer.data.sample_datamodule import SampleDataModule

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
    assert set(bd) == set(bw)
    for k in ("target", "angle_deg", "shift_px"):  # identical targets: drawn in the worker on both paths
        assert torch.equal(bd[k], bw[k])
    assert [m["crop_xy"] for m in bd["meta"]] == [m["crop_xy"] for m in bw["meta"]]
    for k in ("img1", "img2"):
        assert bd[k].shape == bw[k].shape and bd[k].dtype == torch.float32
        d = np.abs(_levels(bd[k]) - _levels(bw[k]))
        # OpenCV's fixed-point bilinear weights and its uint8 rounding between warp and jitter: a level or two,
        # on few pixels; a wrong crop, angle, shift, border or jitter parameter moves most pixels by far more.
        assert d.mean() < 0.25, (k, d.mean())
        assert np.mean(d > 2) < 2e-3, (k, np.mean(d > 2))
    if jitter is None:  # no jitter: the crop is the source itself, exactly
        assert np.array_equal(_levels(bd["img1"]), _levels(bw["img1"]))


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


def test_loader_batches_are_the_same_function_of_seed_epoch_and_item():
    """Through the training loader: the device path renders what the per-item path loads, epoch by epoch."""
    def dm(augment_on):
        d = SampleDataModule(train_photos=["astronaut", "camera"], val_photos=["clock"], test_photos=["coffee"],
                             tile_stride=64, n_splits=1, batch_size=4, num_workers=0, augment_on=augment_on,
                             outside="black", jitter=dict(blur_kernel=3))
        d.setup()
        return d

    w, d = dm("worker"), dm("device")
    for epoch in range(2):
        lw, ld = w.train_dataloader(), d.train_dataloader()
        lw.sampler.set_epoch(epoch)
        ld.sampler.set_epoch(epoch)
        for bw, bd in zip(lw, ld, strict=True):
            assert "src" in bd and "img1" not in bd  # the worker only reads the source
            bd = apply_device_augment(bd)
            assert torch.equal(bd["target"], bw["target"])
            assert np.abs(_levels(bd["img2"]) - _levels(bw["img2"])).mean() < 0.25
    with pytest.raises(ValueError, match="data.augment_on='gpu' is unknown"):
        dm("gpu")


def test_fmatrix_sample_data_refuses_the_device_path():
    with pytest.raises(ValueError, match="task=fmatrix needs data.augment_on=worker"):
        PlanarDataModule(train_photos=["astronaut"], val_photos=["clock"], test_photos=["coffee"], augment_on="device")



def test_training_on_the_device_path_is_reproducible(tmp_path):
    """Through Lightning: the batch is rendered in on_after_batch_transfer, and a seed fixes the run."""
    from geo_transfer.training import train

    from conftest import FAST_RIGID, compose

    short = ["trainer.max_steps=3", "trainer.val_check_interval=3", "+trainer.limit_val_batches=2",
             "data.augment_on=device", "data.num_workers=1"]
    runs = [train(compose([*FAST_RIGID, *short, "seed=3"], tmp_path / str(i)))["test"] for i in range(2)]
    assert runs[0] == runs[1]
    assert runs[0]["shift_l2_px"] > 0
