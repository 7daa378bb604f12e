"""What every pair data module shares: few-shot selection, loaders, batching, crop windows.

A data module builds three datasets in :meth:`PairDataModule.setup`; each item is a dict with
``img1``, ``img2`` (``(3, crop, crop)`` float, normalized for the backbone), the task target and
``meta`` (where the pair came from). Subclasses implement :meth:`build_datasets`. Constructors
only store arguments; nothing is read, downloaded or decoded before ``setup``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from contextvars import ContextVar
from typing import Any

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler, default_collate

from geo_transfer.data.pairs.device_augment import DEVICE_AUGMENT_KEY, apply_device_augment, pack_tensors
from geo_transfer.data.pairs.subsets import Window, subset_windows
from geo_transfer.errors import ConfigError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
EVAL_CROPS = ("center", "random")
#: ``data.jitter_views``: the two views of a rigid pair jittered with a draw each, or with one (the authors').
JITTER_VIEWS = ("independent", "shared")
#: ``data.eval_redraw``: what a new evaluation crop seed (a new test pass) draws again: the crop alone (ours), or
#: the crop, the jitter and the rigid transform (the authors': every pass re-runs the random transform).
EVAL_REDRAWS = ("crop", "all")
#: Seed offset of the fixed random crops of evaluation items (``data.eval_crop=random``).
EVAL_CROP_SEED = 500
IMAGENET_STD = (0.229, 0.224, 0.225)


def crop_origin(size: int, crop: int, rng: np.random.Generator | None) -> tuple[int, int]:
    """Top-left ``(x0, y0)`` of a ``crop`` window in a ``size`` image: random if ``rng`` is given, else centred."""
    if crop > size:
        raise ConfigError(f"crop_size={crop} is larger than image_size={size}")
    if rng is None:
        c = (size - crop) // 2
        return c, c
    x0, y0 = rng.integers(0, size - crop + 1, size=2)
    return int(x0), int(y0)


def eval_crop_rng(crop_seed: int | None, index: int) -> np.random.Generator | None:
    """Crop generator of an evaluation item: ``None`` (centre crop) unless test-time crop passes set a seed."""
    return None if crop_seed is None else np.random.default_rng([crop_seed, index])


# --- resumable training order (begin) ---------------------------------------------------------
# (seed, epoch) of the training item being loaded, set by EpochItems around each item in this process
# (a loader worker or the main process), read by item_rng.
_TRAIN_EPOCH: ContextVar[tuple[int, int] | None] = ContextVar("geo_transfer_train_epoch", default=None)


def item_rng(train: bool, eval_seed: int, index: int, pass_seed: int | None = None) -> np.random.Generator:
    """Random generator of one item.

    Evaluation items are seeded by ``(eval_seed, index)``, so every run of a grid sees the same
    val/test pairs; with a ``pass_seed`` (the evaluation set's crop seed under ``data.eval_redraw=all``) by
    ``(eval_seed, pass_seed, index)``, so each test pass draws the item's jitter and transform again. Training items loaded through :meth:`PairDataModule.train_dataloader` are seeded
    by ``(seed, epoch, index)``: the same crop, transform and jitter whatever the worker, and again
    the same after a run resumes from a checkpoint. A training item read directly (``ds[i]``, outside
    that loader) draws its seed from torch's generator instead.
    """
    if train:
        key = _TRAIN_EPOCH.get()
        if key is None:
            return np.random.default_rng(int(torch.randint(0, 2**62, (1,)).item()))
        return np.random.default_rng([key[0], key[1], index])
    return np.random.default_rng([eval_seed, index] if pass_seed is None else [eval_seed, pass_seed, index])


def pass_seed(eval_redraw: str, crop_seed: int | None) -> int | None:
    """The ``pass_seed`` of :func:`item_rng` for an evaluation set: its crop seed under ``data.eval_redraw=all``."""
    return crop_seed if eval_redraw == "all" else None


def check_choice(key: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ConfigError(f"data.{key}={value!r}: expected one of {tuple(choices)}")
    return value


def training_seed() -> int:
    """The run's seed as Lightning's ``seed_everything`` recorded it (``PL_GLOBAL_SEED``), as
    Lightning's own distributed samplers read it; 0 when nothing was seeded."""
    return int(os.environ.get("PL_GLOBAL_SEED", 0))


class TrainSampler(DistributedSampler):
    """Shuffled training order that is a pure function of ``(seed, epoch)``, sharded over ranks.

    Each epoch is the permutation ``default_rng([seed, epoch]).permutation(n)``, padded by wrapping
    around to a multiple of ``num_replicas`` and dealt out ``rank::num_replicas`` (as torch's
    :class:`~torch.utils.data.DistributedSampler` does). It yields ``epoch * n + i`` for item ``i``,
    which :class:`EpochItems` splits back into the epoch and the item. Lightning calls
    :meth:`set_epoch` every epoch and, being a ``DistributedSampler``, leaves it in place under DDP.

    ``start`` skips the first items of the current epoch once (mid-epoch resume, see :class:`TrainLoader`).
    """

    def __init__(self, n: int, seed: int, num_replicas: int = 1, rank: int = 0) -> None:
        # DistributedSampler.__init__ is not called: it needs a dataset and a process group, and
        # this sampler needs neither (num_replicas and rank are given).
        if n < 1:
            raise ConfigError(f"the training set is empty (n={n}); check data.n and the data split")
        if not 0 <= rank < num_replicas:
            raise ValueError(f"rank={rank} is outside [0, num_replicas={num_replicas})")
        self.n, self.seed, self.num_replicas, self.rank = n, seed, num_replicas, rank
        self.num_samples = math.ceil(n / num_replicas)
        self.total_size = self.num_samples * num_replicas
        self.shuffle, self.drop_last = True, False
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int) -> None:
        if epoch != self.epoch:
            self.start = 0  # a skip restored for another epoch does not apply to this one
        self.epoch = epoch

    def epoch_indices(self, epoch: int) -> np.ndarray:
        """``(num_samples,)`` int64: this rank's item indices of ``epoch``, in order."""
        perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)
        perm = np.resize(perm, self.total_size)  # wraps around, like DistributedSampler's padding
        return perm[self.rank :: self.num_replicas]

    def __iter__(self) -> Iterator[int]:
        indices = self.epoch_indices(self.epoch)[self.start :]
        self.start = 0
        return iter((self.epoch * self.n + indices).tolist())

    def __len__(self) -> int:
        return self.num_samples


class EpochItems(Dataset):
    """A training set indexed by ``epoch * len(dataset) + i`` (:class:`TrainSampler`'s indices).

    Loads item ``i`` with ``(seed, epoch)`` set for :func:`item_rng`, so the item's randomness is
    fixed by ``(seed, epoch, i)`` rather than by the state of a worker's generator.
    """

    def __init__(self, dataset: Dataset, seed: int) -> None:
        self.dataset, self.seed = dataset, seed

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, k: int) -> Any:
        epoch, i = divmod(int(k), len(self.dataset))
        token = _TRAIN_EPOCH.set((self.seed, epoch))
        try:
            return self.dataset[i]
        finally:
            _TRAIN_EPOCH.reset(token)

    def __getitems__(self, ks: list[int]) -> list[Any]:
        """A loader's batch: through the dataset's own ``__getitems__`` where it has one, with the batch's epoch
        set; item by item otherwise, and for a batch that spans the end of an epoch."""
        many, n = getattr(self.dataset, "__getitems__", None), len(self.dataset)
        epochs = {int(k) // n for k in ks}
        if many is None or len(epochs) != 1:
            return [self[k] for k in ks]
        token = _TRAIN_EPOCH.set((self.seed, epochs.pop()))
        try:
            return many([int(k) % n for k in ks])
        finally:
            _TRAIN_EPOCH.reset(token)


class TrainLoader(DataLoader):
    """The training loader, with the state Lightning stores in checkpoints (``state_dict``).

    The state is the epoch and the number of batches of it already yielded; on resume Lightning
    loads it before iterating, and the loader then yields the rest of that epoch, so training from
    a mid-epoch checkpoint sees exactly the batches an uninterrupted run would have seen.
    """

    sampler: TrainSampler

    def __iter__(self) -> Iterator[Any]:
        # A generator: the sampler (and the workers' prefetching) starts at the first batch, after
        # Lightning has called set_epoch, also on the first epoch after a resume.
        done = self.sampler.start // self.batch_size
        self._position = (self.sampler.epoch, done)
        for batch in super().__iter__():
            done += 1
            self._position = (self.sampler.epoch, done)
            yield batch

    def state_dict(self) -> dict[str, int]:
        epoch, done = getattr(self, "_position", (self.sampler.epoch, 0))
        return {"epoch": epoch, "batches": done}

    def load_state_dict(self, state: dict[str, int]) -> None:
        self.sampler.epoch = int(state["epoch"])
        self.sampler.start = int(state["batches"]) * self.batch_size
        self._position = (self.sampler.epoch, int(state["batches"]))


class ShardSampler(DistributedSampler):
    """Evaluation items ``rank::num_replicas`` without padding, so each test item counts once.

    Lightning's default ``DistributedSampler`` repeats items to even out the ranks, which would
    count them twice in the summed metric states. Used for the test loader only: validation during
    ``fit`` runs through the DDP wrapper, whose per-step buffer broadcast needs equal batch counts.
    """

    def __init__(self, n: int, num_replicas: int, rank: int) -> None:
        self.n, self.num_replicas, self.rank = n, num_replicas, rank
        self.num_samples = len(range(rank, n, num_replicas))
        self.total_size, self.shuffle, self.drop_last, self.epoch, self.seed = n, False, False, 0, 0

    def __iter__(self) -> Iterator[int]:
        return iter(range(self.rank, self.n, self.num_replicas))

    def __len__(self) -> int:
        return self.num_samples
# --- resumable training order (end) -----------------------------------------------------------


def collate_pairs(items: list[dict[str, Any]]) -> dict[str, Any]:
    """Batch pair items; variable-length point sets ``pts1``/``pts2`` are zero-padded with a ``pts_mask``.

    ``meta`` stays a list of dicts (one per item) so any number can be traced back to its files.
    """
    meta = [it.get("meta", {}) for it in items]
    ragged = {k for k in ("pts1", "pts2") if k in items[0]}
    passed = {"meta", DEVICE_AUGMENT_KEY}  # not collated: per-item records, and the renderer of the batch
    dense = [{k: v for k, v in it.items() if k not in ragged and k not in passed} for it in items]
    if DEVICE_AUGMENT_KEY in items[0]:  # packed below: stacked here in plain memory, not a shared segment a key
        batch = {k: torch.stack([d[k] for d in dense]) if torch.is_tensor(v) else default_collate([d[k] for d in dense])
                 for k, v in dense[0].items()}
    else:
        batch = default_collate(dense)
    if ragged:
        n_max = max(1, max(len(it["pts1"]) for it in items))
        mask = torch.zeros(len(items), n_max, dtype=torch.bool)
        for k in ragged:
            out = torch.zeros(len(items), n_max, 2, dtype=torch.float32)
            for i, it in enumerate(items):
                pts = torch.as_tensor(it[k], dtype=torch.float32)
                out[i, : len(pts)] = pts
                mask[i, : len(pts)] = True
            batch[k] = out
        batch["pts_mask"] = mask
    batch["meta"] = meta
    if DEVICE_AUGMENT_KEY in items[0]:  # rendered on the training device (data.augment_on=device)
        batch[DEVICE_AUGMENT_KEY] = items[0][DEVICE_AUGMENT_KEY]
        pack_tensors(batch)  # its tensors in one piece: rendering (apply_device_augment) unpacks them
    return batch


class PairDataModule(L.LightningDataModule):
    """Base of every data module: few-shot subset arguments, loaders and normalization.

    Args:
        n: number of training pairs (``None`` = all available in the split).
        split: which disjoint few-shot split (``0 <= split < n_splits``).
        n_splits: number of disjoint parts the training pool is divided into.
        subset_seed: seed of the subset permutation (kept separate from the training seed).
        eval_seed: seed of the deterministic val/test pairs.
        batch_size, num_workers, pin_memory: loader settings (``pin_memory=None``: pinned when CUDA is available).
        image_size: side every image is resized to before cropping (paper: 256).
        crop_size: network input side (paper: 224).
        mean, std: the backbone's input normalization.
        cache_dir: where decoded images and correspondence caches are kept (``None`` = memory only).
        grayscale: every image as gray in three channels before anything else (the authors' ``get_transform``).
        eval_crop: ``center`` (ours: deterministic) or ``random`` (the authors'): one seeded random crop per
            val/test item, the same in every validation.
        eval_jitter: the training items' photometric jitter also on val/test items, seeded per item (the authors'
            one transform for every stage); modules without a jitter ignore it.
        val_window: validate on the windows of the training ratio (the authors'; F modules with ``ratio``,
            :class:`~geo_transfer.data.pairs.fmatrix_pairs.FundamentalDataModule`); the others ignore it.
        jitter_views: ``independent`` (a jitter draw per view) or ``shared`` (one draw for both views, the
            authors' rigid pairs: they jitter the crop, then warp it); rigid modules only, the others ignore it
            (the two views of an F pair are two frames, jittered independently by the authors too).
        eval_redraw: ``crop`` or ``all``: see :data:`EVAL_REDRAWS` (modules without jitter or transform redraw
            the crop alone either way).
    """

    name = "pairs"
    #: How :meth:`train_subset` takes the ``n`` items from the split's part: a seeded random sample here; the
    #: F modules of real sequences set it from ``data.subset_mode`` (contiguous windows by default).
    subset_mode = "random"

    def __init__(
        self,
        *,
        n: int | None = None,
        split: int = 0,
        n_splits: int = 3,
        subset_seed: int = 0,
        eval_seed: int = 1234,
        batch_size: int = 32,
        num_workers: int = 2,
        pin_memory: bool | None = None,
        image_size: int = 256,
        crop_size: int = 224,
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
        cache_dir: str | None = None,
        grayscale: bool = False,
        eval_crop: str = "center",
        eval_jitter: bool = False,
        val_window: bool = False,
        jitter_views: str = "independent",
        eval_redraw: str = "crop",
    ) -> None:
        super().__init__()
        self.val_window = bool(val_window)
        self.jitter_views = check_choice("jitter_views", jitter_views, JITTER_VIEWS)
        self.eval_redraw = check_choice("eval_redraw", eval_redraw, EVAL_REDRAWS)
        self.grayscale, self.eval_jitter = bool(grayscale), bool(eval_jitter)
        self.eval_crop = check_choice("eval_crop", eval_crop, EVAL_CROPS)
        self.n, self.split, self.n_splits, self.subset_seed = n, split, n_splits, subset_seed
        self.eval_seed = eval_seed
        self.batch_size, self.num_workers, self.pin_memory = batch_size, num_workers, pin_memory
        self.image_size, self.crop_size = image_size, crop_size
        self.mean, self.std = tuple(mean), tuple(std)
        self.cache_dir = cache_dir
        self.train_set: Dataset | None = None
        self.val_set: Dataset | None = None
        self.test_set: Dataset | None = None

    def build_datasets(self) -> tuple[Dataset, Dataset, Dataset]:
        raise NotImplementedError

    def eval_crop_seed(self, stage: str) -> int | None:
        """The ``crop_seed`` an evaluation set starts with: ``None`` (centre crops) or a fixed seed (random crops)."""
        if self.eval_crop == "center":
            return None
        return self.eval_seed + EVAL_CROP_SEED + (0 if stage == "val" else 1)

    def train_subset(self, parts: Sequence[np.ndarray], sequence_of: Sequence | None = None) -> list[Window]:
        """The training subset that ``data.n``, ``data.split`` and :attr:`subset_mode` select from the pool.

        The one place where every data module turns those keys into its training items: the first ``quota``
        items of each returned window (:func:`~geo_transfer.data.pairs.subsets.subset_indices`), later items of a
        window replacing unusable ones where a module finds some. Nested across ``n``, disjoint across splits.

        Args:
            parts: the ``n_splits`` disjoint parts of the training pool, item indices of the pool.
            sequence_of: ``sequence_of[i]``: the sequence of pool item ``i`` (``subset_mode=window`` only).

        Raises:
            ValueError: a ``data.n`` or ``data.split`` that the pool cannot give (the message says which).
        """
        return subset_windows(parts, self.n, self.split, self.subset_seed, self.subset_mode, sequence_of)

    def setup(self, stage: str | None = None) -> None:
        if self.train_set is None:
            self.train_set, self.val_set, self.test_set = self.build_datasets()

    @property
    def n_train(self) -> int:
        if self.train_set is None:
            raise RuntimeError("call setup() first")
        return len(self.train_set)

    def describe(self) -> dict[str, Any]:
        """Fields of ``metrics.json`` that identify the data: name, pairing, sizes."""
        return {"data": self.name, "pairing": None, "n_train": self.n_train, "split": self.split}

    def _loader(self, ds: Dataset, train: bool, sampler=None, cls: type[DataLoader] = DataLoader) -> DataLoader:
        return cls(
            ds,
            batch_size=self.batch_size,
            sampler=sampler,
            drop_last=train and len(ds) > self.batch_size,
            num_workers=self.num_workers,
            pin_memory=torch.cuda.is_available() if self.pin_memory is None else self.pin_memory,
            persistent_workers=self.num_workers > 0,
            collate_fn=collate_pairs,
        )

    def _ranks(self) -> tuple[int, int]:
        """``(world_size, global_rank)`` of the attached trainer; ``(1, 0)`` without one."""
        trainer = getattr(self, "trainer", None)
        return (trainer.world_size, trainer.global_rank) if trainer is not None else (1, 0)

    def on_after_batch_transfer(self, batch: Any, dataloader_idx: int) -> Any:
        # data.augment_on=device: a training batch holds uint8 sources and per-item parameters; render it here, on
        # the device Lightning has just moved it to (in fit, validate and test, on every DDP rank). Other batches pass.
        return apply_device_augment(batch)

    def train_dataloader(self) -> DataLoader:
        world, rank = self._ranks()
        seed = training_seed()
        sampler = TrainSampler(len(self.train_set), seed, num_replicas=world, rank=rank)
        return self._loader(EpochItems(self.train_set, seed), True, sampler, cls=TrainLoader)

    def val_dataloader(self) -> DataLoader:
        return self._loader(self.val_set, train=False)

    def test_dataloader(self) -> DataLoader:
        world, rank = self._ranks()
        # Sharded inside trainer.test only: outside it (the baselines) every process reads the whole set.
        testing = world > 1 and self.trainer.testing
        sampler = ShardSampler(len(self.test_set), world, rank) if testing else None
        return self._loader(self.test_set, False, sampler)
