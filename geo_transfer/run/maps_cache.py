"""``model.cache_maps``: train, validate and test on a fixed backbone's feature maps, computed once and stored.

With the backbone fixed (``finetune=head_conv`` or ``head``) and every item the same at every epoch (centre
crops, no jitter), the backbone computes the same maps at every step; computing them once and training the
encoder's convolutions and the head on them is the same optimization, many times faster on a CPU
(``docs/f_learning.md``: 0.3 s a step on stored maps against 2-3 s through a fixed EfficientNet-Lite0). A run
that does not meet those conditions is refused before anything is computed, with what to change: training on
maps of one random crop or jitter would silently train on other data than the config says.

The maps are kept under ``{data.cache_dir}/maps/<stage>-<key>.npy``, one ``(N, 2, D, h, w)`` array per stage
(the maps of the two views of each pair; any ``D``, ``h``, ``w``: a CNN's 7 x 7 or a ViT's 16 x 16 grid), in
``model.maps_dtype`` (``float16`` by default: half the memory, the same metrics, docs/performance.md). The key
(:func:`maps_identity`) is everything the maps depend on and nothing else: the sha256 of the backbone's weights
as loaded, its config (name, input size, which layer), the storage dtype and the device type, and, for the
training maps, the data config without the keys that change nothing the backbone sees (:data:`NOT_SEEN`); the
validation and test maps are keyed by the bytes of their images instead (:func:`images_sha256`: the evaluation
sets are small, and so every size and split of a grid, whose evaluation pairs are the same, reads the maps the
first job computed; rendering a training set of thousands of pairs to hash it would cost much of what its stored
maps save). So every seed, head, loss, learning rate and sweep job over the same backbone and pairs reads the
maps the first one computed, and ``python -m geo_transfer.data prepare experiment=<grid>`` computes them for a
whole grid. They are written through
the image cache's writer and read through its reader (:class:`~geo_transfer.data.pairs.images.AtomicNpyWriter`,
as they are computed,
``_load_cached``: atomic, checked on read; stored as the bytes of the maps), built under a
:class:`~geo_transfer.data.pairs.build_lock.BuildLock` (a second job waits for the first and reads its maps), and
memory-mapped: a run holds its maps once, in the page cache. ``model.maps_engine`` says what runs the backbone
while the maps are computed: ``torch`` (the module itself) or ``onnxruntime`` (the same module exported to ONNX in
memory and run by ONNX Runtime's CPU kernels: EfficientNet-Lite0's depthwise convolutions 3x faster on a CPU,
a ViT-S/14 1.1x, maps within 4e-5 of the module's; it enters the key). Before stored maps are used, the backbone's maps
of the first training, validation and test pair are computed again and compared with them: maps stored under a
key that misses something the maps depend on are computed again, with a warning, never trained on.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf
from torch.utils.data import DataLoader, Dataset

from geo_transfer.baselines.sift_ransac import MATCHING_BASELINES
from geo_transfer.data.pairs.base import EpochItems
from geo_transfer.data.pairs.build_lock import BuildLock
from geo_transfer.data.pairs.device_augment import DEVICE_AUGMENT_KEY
from geo_transfer.data.pairs.images import AtomicNpyWriter, _load_cached, available_cpus
from geo_transfer.errors import ConfigError
from geo_transfer.progress import progress

log = logging.getLogger(__name__)

#: Pairs per backbone call while the maps are computed.
ENCODE_BATCH = 16
#: Changes when what a stored file holds changes (its key then changes too).
MAPS_FORMAT = 1
#: ``model.maps_dtype``: how the maps are stored and held.
MAPS_DTYPES = {"float16": np.float16, "float32": np.float32}
#: ``model.maps_engine``: what runs the fixed backbone while its maps are computed.
MAPS_ENGINES = ("torch", "onnxruntime")
#: ``data`` keys that change nothing the backbone sees, for the items :func:`cache_problems` accepts (loader
#: settings; the jitter, which an accepted run never applies; where the cache lies).
NOT_SEEN = ("batch_size", "num_workers", "pin_memory", "augment_on", "jitter", "eval_jitter", "cache_dir")
#: ``data.correspondences`` keys without an effect on the pairs (the same as on the stored matches).
NOT_MATCHED = ("threads", "lock_timeout")
#: ``backbone`` keys whose effect on the maps is all in the weights (which enter the key by their sha256) or none
#: (what trains: the backbone is fixed).
NOT_MAPPED = ("pretrained", "weights", "weights_dir", "freeze_blocks", "freeze_stem", "frozen")
IMAGE_KEYS = ("img1", "img2")


class PairMaps(Dataset):
    """The items of a pair dataset with the two images replaced by the fixed backbone's maps ``map1``, ``map2``
    (``(D, h, w)`` float32 each, from ``maps`` ``(N, 2, D, h, w)`` of any float dtype, possibly memory-mapped)
    and the side of the square images, ``input_side`` (the loss's normalized frame depends on it); every other
    key (targets, points, intrinsics, ``meta``) as the dataset gives it. Any other attribute is the source
    dataset's (``fundamental_matrices`` for the constant F, ``records``, ...)."""

    def __init__(self, source: Dataset, maps: np.ndarray, items: list[dict[str, Any]], side: int) -> None:
        self.source, self.maps, self.items, self.side = source, maps, items, int(side)

    def __getattr__(self, name: str) -> Any:
        if name == "source":  # not set yet (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.source, name)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, Any]:
        m = torch.from_numpy(np.array(self.maps[i])).float()
        return {"map1": m[0], "map2": m[1], "input_side": self.side, **self.items[i]}

    def __getitems__(self, indices: list[int]) -> list[dict[str, Any]]:
        """The items ``indices`` (a loader's batch), their maps read from the stored array in one indexing and
        converted to float32 in one operation: the same items as :meth:`__getitem__`."""
        # torch's float16 -> float32 conversion is vectorized, numpy's is not (12 ms against ~1 for a batch of 32
        # Lite0 pairs); both are exact
        m = torch.from_numpy(self.maps[np.asarray(indices, dtype=np.int64)]).float()
        return [{"map1": m[k, 0], "map2": m[k, 1], "input_side": self.side, **self.items[i]}
                for k, i in enumerate(indices)]

    def views(self, view: int) -> torch.Tensor:
        """``(N, D, h, w)`` float32: the maps of view ``view`` (0 or 1) of every pair, in memory."""
        return torch.from_numpy(np.array(self.maps[:, view])).float()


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
        if not all(torch.equal(epochs[0][k], epochs[1][k]) for k in IMAGE_KEYS):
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


def weights_sha256(module: torch.nn.Module) -> str:
    """sha256 of a module's weights and buffers as loaded (names, dtypes, shapes and bytes): the weights the maps
    come from, whether from a file, a package, an ``init_ckpt`` or a seeded random init."""
    h = hashlib.sha256()
    for name, t in sorted(module.state_dict().items()):
        t = t.detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy())
    return h.hexdigest()


def maps_identity(cfg, backbone: torch.nn.Module, device: str) -> dict[str, Any]:
    """Everything the maps of ``cfg``'s pairs depend on, and nothing else (module docstring)."""
    data = {k: v for k, v in OmegaConf.to_container(cfg.data, resolve=True).items() if k not in NOT_SEEN}
    if isinstance(data.get("correspondences"), dict):
        data["correspondences"] = {k: v for k, v in data["correspondences"].items() if k not in NOT_MATCHED}
    spec = {k: v for k, v in OmegaConf.to_container(cfg.backbone, resolve=True).items() if k not in NOT_MAPPED}
    identity = {"format": MAPS_FORMAT, "dtype": maps_dtype(cfg), "device": device, "data": data,
                "backbone": {**spec, "class": type(backbone).__name__, "weights_sha256": weights_sha256(backbone)}}
    if maps_engine(cfg) != "torch":  # the module's own maps keep the keys they had before the option
        identity["engine"] = maps_engine(cfg)
    return identity


def images_sha256(dataset: Dataset, workers: int = 0) -> str:
    """sha256 of the images of every pair of ``dataset``, in order (dtype, shape and bytes of ``img1``, ``img2``):
    what a fixed backbone's maps of the pairs are a function of, with the backbone."""
    h = hashlib.sha256()
    loader = DataLoader(dataset, batch_size=ENCODE_BATCH, num_workers=workers, collate_fn=_image_batch)
    for x, _ in loader:
        x = x.contiguous()
        h.update(f"{x.dtype}|{tuple(x.shape)}".encode())
        h.update(x.reshape(-1).view(torch.uint8).numpy())
    return h.hexdigest()


def eval_identity(identity: dict[str, Any], dataset: Dataset, workers: int = 0) -> dict[str, Any]:
    """The key of a validation or test set's maps: ``identity`` (:func:`maps_identity`) with the data config
    replaced by the sha256 of the set's images (module docstring)."""
    return {**{k: v for k, v in identity.items() if k != "data"}, "images_sha256": images_sha256(dataset, workers)}


def maps_key(identity: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True, default=str).encode()).hexdigest()[:20]


def maps_dtype(cfg) -> str:
    name = str(cfg.get("model", {}).get("maps_dtype", "float16"))
    if name not in MAPS_DTYPES:
        raise ConfigError(f"model.maps_dtype={name!r}: expected one of {sorted(MAPS_DTYPES)}")
    return name


def maps_engine(cfg) -> str:
    name = str(cfg.get("model", {}).get("maps_engine", "torch"))
    if name not in MAPS_ENGINES:
        raise ConfigError(f"model.maps_engine={name!r}: expected one of {list(MAPS_ENGINES)}")
    return name


def _onnxruntime():
    try:
        import onnxruntime
    except ImportError as e:
        raise ConfigError("model.maps_engine=onnxruntime needs the package onnxruntime, which is not installed: "
                          "pip install onnxruntime (make install does), or model.maps_engine=torch") from e
    return onnxruntime


class _MapOf(torch.nn.Module):
    """The backbone's map alone (what ONNX exports)."""

    def __init__(self, backbone: torch.nn.Module) -> None:
        super().__init__()
        self.backbone = backbone

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.backbone(x).map


class OnnxRuntimeBackbone:
    """A fixed backbone exported to ONNX (in memory, dynamic batch) and run by ONNX Runtime on the CPU; called
    like the module, it returns what ``backbone(x).map`` would (``model.maps_engine=onnxruntime``).

    Raises:
        ConfigError: onnxruntime is not installed, or the model does not export.
    """

    def __init__(self, backbone: torch.nn.Module, side: int) -> None:
        ort = _onnxruntime()
        import io
        import warnings

        buf = io.BytesIO()
        example = torch.zeros(2, 3, side, side)
        try:
            with warnings.catch_warnings(), torch.no_grad():
                warnings.simplefilter("ignore")
                torch.onnx.export(_MapOf(backbone).eval(), (example,), buf, input_names=["x"], output_names=["map"],
                                  dynamic_axes={"x": {0: "batch"}, "map": {0: "batch"}}, opset_version=17,
                                  dynamo=False)
        except Exception as e:  # noqa: BLE001 - any exporter failure means: this backbone cannot use the engine
            raise ConfigError(f"model.maps_engine=onnxruntime: {type(backbone).__name__} does not export to ONNX "
                              f"({type(e).__name__}: {e}); model.maps_engine=torch") from e
        options = ort.SessionOptions()
        options.intra_op_num_threads = torch.get_num_threads()
        self.session = ort.InferenceSession(buf.getvalue(), options, providers=["CPUExecutionProvider"])

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return torch.from_numpy(self.session.run(None, {"x": x.float().contiguous().numpy()})[0])


def without_images(dataset: Dataset, i: int) -> dict[str, Any]:
    """Item ``i`` of ``dataset`` without its images (the dataset's ``item(i, images=False)`` where it has one: no
    image is read)."""
    if hasattr(dataset, "item"):
        return dataset.item(i, images=False)
    return {k: v for k, v in dataset[i].items() if k not in IMAGE_KEYS}


def _image_batch(items: list[dict[str, Any]]) -> tuple[torch.Tensor, list[dict[str, Any]]]:
    """Collate: the ``2B`` images of ``B`` pairs (first views, then second views) and the rest of each item."""
    x = torch.cat([torch.stack([it["img1"] for it in items]), torch.stack([it["img2"] for it in items])])
    return x, [{k: v for k, v in it.items() if k not in IMAGE_KEYS} for it in items]


def _owned(obj: Any) -> Any:
    """``obj`` with every tensor copied out of the shared memory a loader worker sent it in: each such tensor holds
    a file descriptor for as long as it lives, and the items of a few thousand pairs exhaust the process's limit
    ("received 0 items of ancdata")."""
    if isinstance(obj, torch.Tensor):
        return obj.clone() if obj.is_shared() else obj
    if isinstance(obj, dict):
        return {k: _owned(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_owned(v) for v in obj)
    return obj


def encode(backbone, x: torch.Tensor, device: torch.device) -> torch.Tensor:
    """``(B, 2, D, h, w)`` float32 maps of the ``2B`` images ``x`` (:func:`_image_batch`), as training gives them
    (``backbone``: the module, or an :class:`OnnxRuntimeBackbone` of it)."""
    if isinstance(backbone, OnnxRuntimeBackbone):
        a, b = backbone(x).chunk(2)
        return torch.stack([a, b], dim=1)
    x = x.to(device)
    if backbone.family == "cnn":  # as Encoder.forward gives them to the backbone
        x = x.contiguous(memory_format=torch.channels_last)
    a, b = backbone(x).map.float().chunk(2)
    return torch.stack([a, b], dim=1).cpu()


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    """glibc's ``malloc_trim`` (``None`` elsewhere)."""
    import ctypes
    import ctypes.util

    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


def release_freed_memory() -> None:
    """Give the memory this process has freed back to the system, where the C library can (glibc).

    A batch of maps passes through buffers of megabytes (the engine's output, its float16 copy); glibc serves
    them from its heap once the first such buffer has been freed (its mmap threshold rises to their size) and
    keeps what they leave: without this, an f_sanity run's maps stage grew by about 0.5 MB a pair (0.8 GB over
    1,536 pairs, 4.3 GB peak for the whole run), with it stays flat."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def compute_maps(backbone, dataset, device: torch.device, dtype: str, what: str, lock: BuildLock | None = None,
                 workers: int = 0, path: Path | None = None) -> tuple[np.ndarray | None, list[dict[str, Any]], int]:
    """The maps ``(N, 2, D, h, w)`` of every pair of ``dataset`` (``dtype``), the items without their images and
    the images' side; items made by ``workers`` loader processes while the backbone runs here. With ``path`` the
    maps are stored there as they come (:class:`AtomicNpyWriter`, as their bytes: :func:`_read`) instead of
    returned (``None``): a run never holds them whole in memory."""
    loader = DataLoader(dataset, batch_size=ENCODE_BATCH, num_workers=workers, collate_fn=_image_batch)
    maps, writer, items, side, start = None, None, [], 0, 0
    sizes = [min(ENCODE_BATCH, len(dataset) - s) for s in range(0, len(dataset), ENCODE_BATCH)]
    with contextlib.ExitStack() as stack:
        for x, rest in progress(loader, len(dataset), what, "pairs", log, sizes):
            m = np.ascontiguousarray(encode(backbone, x, device).numpy(), dtype=MAPS_DTYPES[dtype])
            if path is not None:
                if writer is None:
                    item = m.dtype.itemsize
                    shape = (len(dataset), *m.shape[1:-1], m.shape[-1] * item)
                    writer = stack.enter_context(AtomicNpyWriter(path, shape, np.uint8))
                writer.write(m.view(np.uint8))
            else:
                if maps is None:
                    maps = np.empty((len(dataset), *m.shape[1:]), dtype=MAPS_DTYPES[dtype])
                maps[start : start + len(m)] = m
            start += len(m)
            items += _owned(rest)
            side = int(x.shape[-1])
            del x, m
            release_freed_memory()
            if lock is not None:
                lock.beat()
    return maps, items, side


def _read(path: Path, n: int, shape: tuple[int, ...], dtype: str) -> np.ndarray | None:
    """The stored ``(n, *shape)`` maps at ``path`` (memory-mapped), or ``None`` (missing or not readable: the image
    cache's reader, so its checks apply); stored as their bytes, ``(n, 2, D, h, w * itemsize)`` uint8."""
    item = np.dtype(MAPS_DTYPES[dtype]).itemsize
    stored = _load_cached(path, (n, *shape[:-1], shape[-1] * item))
    return None if stored is None else stored.view(MAPS_DTYPES[dtype])


def stage_maps(backbone, dataset, device: torch.device, dtype: str, path: Path | None, stage: str,
               workers: int, engine: Callable[[], Any] | None = None) -> tuple[PairMaps, bool]:
    """:class:`PairMaps` of ``dataset`` read from ``path`` or computed (and stored there) by ``engine()`` (the
    backbone itself by default; called only when maps are computed); ``True`` if read. Stored maps are checked
    against the module's own maps."""
    engine = engine or (lambda: backbone)
    what = f"the fixed backbone's maps of the {stage} pairs"
    x, _ = _image_batch([dataset[0]])
    probe = encode(backbone, x, device)[0].numpy().astype(MAPS_DTYPES[dtype])
    side = int(x.shape[-1])

    def stored() -> np.ndarray | None:
        maps = _read(path, len(dataset), probe.shape, dtype)
        if maps is None:
            return None
        scale = float(np.abs(probe).max()) or 1.0
        if np.allclose(maps[0].astype(np.float32), probe.astype(np.float32), rtol=1e-2, atol=1e-2 * scale):
            return maps
        log.warning("the stored maps %s differ from the backbone's maps of %s pair 0: computing them again", path,
                    stage)
        return None

    def read(maps: np.ndarray) -> tuple[PairMaps, bool]:
        return PairMaps(dataset, maps, [without_images(dataset, i) for i in range(len(dataset))], side), True

    if path is not None and (maps := stored()) is not None:
        return read(maps)
    if path is None:
        return PairMaps(dataset, *compute_maps(engine(), dataset, device, dtype, what, workers=workers)), False
    with BuildLock(path.with_name(f".{path.name}.lock"), what=what + f" ({path})") as lock:
        if (maps := stored()) is not None:  # stored while this run waited
            return read(maps)
        _, items, side = compute_maps(engine(), dataset, device, dtype, what, lock, workers, path=path)
    return PairMaps(dataset, _read(path, len(dataset), probe.shape, dtype), items, side), False


def stored_maps(cfg, model, dm) -> tuple[dict[str, PairMaps], dict[str, Any]]:
    """:class:`PairMaps` of ``dm``'s training, validation and test sets, read or computed (module docstring), and
    what was done (``key``: the training maps', ``keys``: each stage's, ``read``: the stages read, ``computed``,
    ``seconds``)."""
    t0 = time.time()
    on_gpu = torch.cuda.is_available() and cfg.trainer.get("accelerator") in ("gpu", "cuda", "auto")
    device = torch.device("cuda" if on_gpu else "cpu")
    dtype = maps_dtype(cfg)
    backbone = model.backbone
    identity = maps_identity(cfg, backbone, device.type)
    folder = Path(cfg.data.cache_dir) / "maps" if cfg.data.get("cache_dir") else None
    # Items are cheap beside the backbone (cropped from the image cache): one process makes them while the backbone
    # uses the other cores; a GPU needs more. (In-process on two cores the stage was 10-15 % faster, but the
    # images' buffers, freed and allocated again 8,768 times, raised glibc's mmap threshold and the heap kept
    # them: 9.3 GB peak for f_sanity's maps against 2.9 with the worker, whose images arrive in shared memory.)
    workers = min(8, available_cpus() - 1) if on_gpu else min(1, available_cpus() - 1)
    out, done = {}, {"key": maps_key(identity), "keys": {}, "read": [], "computed": []}
    if maps_engine(cfg) == "onnxruntime":  # refused before anything is computed
        if device.type != "cpu":
            raise ConfigError("model.maps_engine=onnxruntime runs the backbone on the CPU; this run's is on the "
                              "GPU: model.maps_engine=torch")
        _onnxruntime()
    was_training = backbone.training
    backbone.to(device).eval()
    # built once, when the first maps are computed (exporting takes seconds)
    engine = functools.cache(lambda: OnnxRuntimeBackbone(backbone, int(cfg.backbone.img_size))
                             if maps_engine(cfg) == "onnxruntime" else backbone)

    try:
        with torch.no_grad():
            for stage, ds in (("train", dm.train_set), ("val", dm.val_set), ("test", dm.test_set)):
                stage_workers = workers if len(ds) > 4 * ENCODE_BATCH else 0
                key = done["key"] if stage == "train" or folder is None else \
                    maps_key(eval_identity(identity, ds, stage_workers))
                path = None if folder is None else folder / f"{stage}-{key}.npy"
                out[stage], read = stage_maps(backbone, ds, device, dtype, path, stage, stage_workers, engine)
                done["keys"][stage] = key
                done["read" if read else "computed"].append(stage)
    finally:
        backbone.train(was_training)
        model.backbone.to("cpu")
    done["seconds"] = time.time() - t0
    return out, done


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
    maps, done = stored_maps(cfg, model, dm)
    dm.train_set, dm.val_set, dm.test_set = maps["train"], maps["val"], maps["test"]
    pairs = {stage: len(m) for stage, m in maps.items()}
    how = ", ".join(f"{what} {'+'.join(done[what])}" for what in ("read", "computed") if done[what])
    keys = " ".join(f"{stage} {key}" for stage, key in done["keys"].items())
    where = f" ({Path(cfg.data.cache_dir) / 'maps'}, keys {keys})" if cfg.data.get("cache_dir") else ""
    log.info("model.cache_maps: the fixed backbone's maps %s of %s pairs (%s) in %.1f s%s",
             tuple(maps["train"].maps.shape[2:]), pairs, how, done["seconds"], where)
