"""``model.cache_maps``: train, validate and test on a fixed backbone's feature maps, computed once.

With the backbone fixed (``finetune=head_conv`` or ``head``) and every item the same at every epoch (centre
crops, no jitter), the backbone computes the same maps at every step; computing them once and training the
encoder's convolutions and the head on them is the same optimization, many times faster on a CPU
(``docs/f_learning.md``: 0.3 s a step on stored maps against 2-3 s through a fixed EfficientNet-Lite0). A run
that does not meet those conditions is refused before anything is computed, with what to change: training on
maps of one random crop or jitter would silently train on other data than the config says.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import torch
from torch.utils.data import Dataset

from geo_transfer.baselines.sift_ransac import MATCHING_BASELINES
from geo_transfer.data.pairs.base import EpochItems
from geo_transfer.data.pairs.device_augment import DEVICE_AUGMENT_KEY
from geo_transfer.errors import ConfigError

log = logging.getLogger(__name__)

#: Pairs per backbone call while the maps are computed.
ENCODE_BATCH = 16


class PairMaps(Dataset):
    """The items of a pair dataset with the two images replaced by the fixed backbone's maps ``map1``, ``map2``
    (``(D, h, w)`` each) and the side of the square images, ``input_side`` (the loss's normalized frame depends on
    it); every other key (targets, points, intrinsics, ``meta``) as the dataset gives it. Any other attribute is
    the source dataset's (``fundamental_matrices`` for the constant F, ``records``, ...)."""

    def __init__(self, source: Dataset, maps1: torch.Tensor, maps2: torch.Tensor, items: list[dict[str, Any]],
                 side: int) -> None:
        self.source, self.maps1, self.maps2, self.items, self.side = source, maps1, maps2, items, int(side)

    def __getattr__(self, name: str) -> Any:
        if name == "source":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.source, name)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return {"map1": self.maps1[i], "map2": self.maps2[i], "input_side": self.side, **self.items[i]}


def cache_problems(cfg, model, dm) -> list[str]:
    """What keeps ``model.cache_maps`` from training on the same data as the images would (empty: nothing)."""
    problems = []
    trained = [n for n, p in model.backbone.named_parameters() if p.requires_grad]
    if trained:
        problems.append(f"finetune={cfg.finetune} trains {len(trained)} backbone tensors (e.g. {trained[0]}); "
                        "the maps of a fixed backbone only: finetune=head_conv or finetune=head")
    for stage, ds in (("train", dm.train_set), ("val", dm.val_set), ("test", dm.test_set)):
        item = ds[0]
        if DEVICE_AUGMENT_KEY in item:
            problems.append("data.augment_on=device renders the images on the device: data.augment_on=worker")
            break
        if stage == "train" and getattr(ds, "random_crop", False):
            problems.append("the training items are random crops: centre crops (data.crop=center; the planar "
                            "scenes: ++data.scene.crop=center)")
        if getattr(ds, "jitter", None) is not None and (stage == "train" or getattr(ds, "eval_jitter", False)):
            problems.append(f"the {stage} items are jittered: data.jitter=null" if stage == "train" else
                            f"the {stage} items are jittered: data.eval_jitter=false")
        if stage != "train" and getattr(ds, "crop_seed", None) is not None:
            problems.append(f"the {stage} items are seeded random crops: data.eval_crop=center")
    if not problems:  # any other randomness of a training item: the same item at two epochs must be equal
        epochs = [EpochItems(dm.train_set, 0)[e * len(dm.train_set)] for e in (0, 1)]
        if not all(torch.equal(epochs[0][k], epochs[1][k]) for k in ("img1", "img2")):
            problems.append("training item 0 differs between epochs 0 and 1 (a random transform of every item)")
    if int(cfg.test.get("passes", 1)) > 1:
        problems.append(f"test.passes={cfg.test.passes} averages over random test crops: test.passes=1")
    needs_images = [n for n in (cfg.test.get("baseline_names") or []) if n in MATCHING_BASELINES]
    if cfg.test.baselines and needs_images:
        problems.append(f"the baselines {needs_images} match the images: leave them out of test.baseline_names "
                        "(evaluate.py scores them from the checkpoint)")
    if int(cfg.get("panel_pairs", 0)) > 0:
        problems.append(f"panel_pairs={cfg.panel_pairs} draws the val images: panel_pairs=0")
    return problems


@torch.no_grad()
def dataset_maps(backbone, dataset, device: torch.device) -> PairMaps:
    """:class:`PairMaps` of every item of ``dataset``, the backbone in eval mode (as a fixed backbone trains)."""
    maps1, maps2, items = [], [], []
    was_training = backbone.training
    backbone.eval()
    try:
        for start in range(0, len(dataset), ENCODE_BATCH):
            chunk = [dataset[i] for i in range(start, min(start + ENCODE_BATCH, len(dataset)))]
            x = torch.cat([torch.stack([it["img1"] for it in chunk]), torch.stack([it["img2"] for it in chunk])])
            x = x.to(device)
            if backbone.family == "cnn":  # as Encoder.forward gives them to the backbone
                x = x.contiguous(memory_format=torch.channels_last)
            a, b = backbone(x).map.float().chunk(2)
            maps1.append(a.cpu())
            maps2.append(b.cpu())
            items += [{k: v for k, v in it.items() if k not in ("img1", "img2")} for it in chunk]
    finally:
        backbone.train(was_training)
    return PairMaps(dataset, torch.cat(maps1).contiguous(), torch.cat(maps2).contiguous(), items, int(x.shape[-1]))


def cache_maps(cfg, model, dm) -> None:
    """Replace ``dm``'s training, validation and test sets by :class:`PairMaps` of the model's fixed backbone.

    Raises:
        ConfigError: the run is not one whose maps are the same at every step (:func:`cache_problems`, every
            reason and what to set).
    """
    problems = cache_problems(cfg, model, dm)
    if problems:
        raise ConfigError("model.cache_maps=true needs a fixed backbone on items that are the same at every "
                          "epoch:\n  - " + "\n  - ".join(problems))
    t0 = time.time()
    on_gpu = torch.cuda.is_available() and cfg.trainer.get("accelerator") in ("gpu", "cuda", "auto")
    device = torch.device("cuda" if on_gpu else "cpu")
    backbone = model.backbone.to(device)
    try:
        dm.train_set, dm.val_set, dm.test_set = (dataset_maps(backbone, ds, device)
                                                 for ds in (dm.train_set, dm.val_set, dm.test_set))
    finally:
        model.backbone.to("cpu")
    pairs = {"train": len(dm.train_set), "val": len(dm.val_set), "test": len(dm.test_set)}
    log.info("model.cache_maps: the fixed backbone's maps %s of %s pairs computed in %.1f s",
             tuple(dm.train_set.maps1.shape[1:]), pairs, time.time() - t0)
