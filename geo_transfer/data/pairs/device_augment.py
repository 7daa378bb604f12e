"""Batched augmentation of training pairs on the training device (``data.augment_on=device``).

With ``augment_on=worker`` (the per-item path) a loader worker crops, warps, jitters and normalizes
every pair. With ``augment_on=device`` the worker only reads the decoded ``uint8`` source images from
the memory-mapped cache (an F pair's views not even that: it names their rows in the cache file and the
crop's corner, and the renderer reads the two windows from the file, :class:`ViewsFile`) and draws the
item's random parameters from the item's generator, in the
same order as the per-item path (so training stays a pure function of (seed, epoch, item), and
resume stays bit-identical); a batch's tensors travel from the worker in one piece (:func:`pack_tensors`);
the item's renderer (:class:`RigidDeviceAugment` or
:class:`FundamentalDeviceAugment`) then renders the whole batch in a few tensor operations on the
device where the batch lands (the data module's ``on_after_batch_transfer``,
:meth:`geo_transfer.data.pairs.base.PairDataModule.on_after_batch_transfer`): crop by indexing, the rigid
warp by ``affine_grid``/``grid_sample`` (bilinear, zeros outside, as ``cv2.warpAffine``), contrast
and brightness as per-image factors, and the Gaussian blur as one grouped separable convolution with
per-image kernels (reflect-101 border, as ``cv2.GaussianBlur``). Both renderers share the crop,
jitter and normalization of :class:`DeviceAugment`; only the rigid one warps.

Results match the per-item path up to interpolation rounding (OpenCV's fixed-point bilinear weights
and its intermediate ``uint8`` rounding): the test compares the two at the same parameters. Crops
without jitter are exact. Every target is computed in the worker and is identical on both paths:
the rigid (angle, shift), and for the F task the crop's F, points and cameras.
"""

from __future__ import annotations

import math
import mmap
import os
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from geo_transfer.errors import ConfigError
from geo_transfer.geometry.rigid import image_center, rigid_matrix

AUGMENT_ON = ("worker", "device")
DEVICE_AUGMENT_KEY = "device_augment"  # the batch entry carrying the renderer of a device-rendered batch
BATCH_KEY = DEVICE_AUGMENT_KEY


def check_augment_on(value: str) -> str:
    if value not in AUGMENT_ON:
        raise ConfigError(f"data.augment_on={value!r} is unknown; choose one of {', '.join(AUGMENT_ON)}")
    return value


def gaussian_kernels(sigma: Tensor, size: int | None) -> Tensor:
    """``(N,)`` sigmas (pixels; 0 = no blur) -> ``(N, K)`` normalized 1-D Gaussian kernels.

    ``size`` is the odd kernel side; ``None`` sizes each kernel from its sigma as OpenCV does for
    float images (``round(8 sigma + 1) | 1``) and zero-pads all to the largest, which leaves each
    kernel's result unchanged. A sigma of 0 gives the identity kernel.
    """
    s = sigma.to(torch.float64)
    if size is None:
        sizes = (torch.round(s * 8 + 1).to(torch.int64) | 1).clamp(min=1)
        k = int(sizes.max().item()) if len(s) else 1
    else:
        sizes = torch.full_like(s, size, dtype=torch.int64)
        k = size
    x = torch.arange(k, dtype=torch.float64, device=s.device) - k // 2
    w = torch.exp(-(x[None] ** 2) / (2 * s.clamp(min=1e-12)[:, None] ** 2))
    w = torch.where(x[None].abs() <= (sizes[:, None] // 2), w, torch.zeros_like(w))
    w = w / w.sum(1, keepdim=True)
    identity = (x == 0).to(torch.float64).expand_as(w)
    return torch.where((s > 0)[:, None], w, identity)


def blur(x: Tensor, sigma: Tensor, size: int | None) -> Tensor:
    """Per-image separable Gaussian blur: ``(N, C, H, W)`` float, ``(N,)`` sigmas -> ``(N, C, H, W)``."""
    n, c, h, w = x.shape
    kern = gaussian_kernels(sigma, size).to(x.dtype)  # (N, K)
    k = kern.shape[1]
    if k == 1:
        return x
    weight = kern.repeat_interleave(c, 0)  # one kernel per (image, channel) group
    y = F.pad(x.reshape(1, n * c, h, w), (k // 2, k // 2, k // 2, k // 2), mode="reflect")
    y = F.conv2d(y, weight.view(n * c, 1, 1, k), groups=n * c)
    y = F.conv2d(y, weight.view(n * c, 1, k, 1), groups=n * c)
    return y.view(n, c, h, w)


def jitter(x: Tensor, params: Tensor, blur_kernel: int | None) -> Tensor:
    """Contrast, brightness and blur of ``(N, 3, H, W)`` float images in [0, 255].

    ``params`` ``(N, 3)``: (contrast factor, brightness factor, blur sigma; 0 = none), as drawn by
    :meth:`geo_transfer.data.pairs.images.Jitter.draw`. Returns the images clipped to [0, 255] and truncated
    to integer levels, as the per-item path's ``uint8`` conversion does.
    """
    c, b, sigma = params[:, 0].view(-1, 1, 1, 1), params[:, 1].view(-1, 1, 1, 1), params[:, 2]
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - mean) * c.to(x.dtype) + mean) * b.to(x.dtype)
    if bool((sigma > 0).any()):
        x = blur(x, sigma, blur_kernel)
    return x.clamp(0, 255).floor()


def warp(img: Tensor, matrices: Tensor, out: int) -> Tensor:
    """``cv2.warpAffine`` of a batch: ``(N, C, H, W)`` float, ``(N, 3, 3)`` pixel maps source -> output.

    Bilinear, zeros outside the source; pixel centres at integer coordinates (OpenCV's convention).
    Returns ``(N, C, out, out)``.
    """
    n, _, h, w = img.shape
    inv = torch.linalg.inv(matrices.to(torch.float64))
    ys, xs = torch.meshgrid(torch.arange(out, device=img.device, dtype=torch.float64),
                            torch.arange(out, device=img.device, dtype=torch.float64), indexing="ij")
    pts = torch.stack([xs, ys, torch.ones_like(xs)], -1).view(1, -1, 3)  # (1, out*out, 3)
    src = pts @ inv.transpose(1, 2)  # (N, out*out, 3) source pixel coordinates
    gx = (2 * src[..., 0] + 1) / w - 1  # align_corners=False: pixel i covers [i - 0.5, i + 0.5]
    gy = (2 * src[..., 1] + 1) / h - 1
    grid = torch.stack([gx, gy], -1).view(n, out, out, 2).to(img.dtype)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def crop(src: Tensor, crop_xy: Tensor, size: int) -> Tensor:
    """Crop by indexing: ``(B, S, S, 3)`` uint8 sources, ``(B, 2)`` int top-left ``(x0, y0)`` (pixels)
    -> ``(B, 3, size, size)`` float32 levels in [0, 255], exactly the source pixels."""
    dev, b = src.device, src.shape[0]
    rows = crop_xy[:, 1, None].long() + torch.arange(size, device=dev)  # (B, size)
    cols = crop_xy[:, 0, None].long() + torch.arange(size, device=dev)
    bi = torch.arange(b, device=dev)[:, None, None]
    return src[bi, rows[:, :, None], cols[:, None, :]].permute(0, 3, 1, 2).float()


def jitter_params(jitter, rng: np.random.Generator) -> Tensor:
    """``(2, 3)`` float32 (contrast, brightness, blur sigma) of the two images of a pair, drawn from ``rng`` in
    the order the per-item path draws them (image 1, then image 2); no draw and the identity when ``jitter``
    (a :class:`geo_transfer.data.pairs.images.Jitter`) is ``None``."""
    if jitter is None:
        return _NO_JITTER.clone()
    params = [jitter.draw(rng) for _ in range(2)]
    return torch.from_numpy(np.array(params, dtype=np.float64).astype(np.float32))


_NO_JITTER = torch.tensor([(1.0, 1.0, 0.0)] * 2, dtype=torch.float32)  # jitter_params without a jitter


class DeviceAugment:
    """What every batched renderer shares: jitter of both images and the backbone normalization.

    Args:
        crop_size: network input side (224).
        mean, std: backbone normalization.
        blur_kernel: odd blur kernel side, or ``None`` (sized from sigma); see :class:`Jitter`.
        jitter: whether the items carry jitter parameters to apply.

    Subclasses implement :meth:`geometry`. Input batch (collated worker items): the subclass's sources,
    ``crop_xy`` ``(B, 2)`` int (top-left of the crop, pixels) and ``jitter`` ``(B, 2, 3)`` (per image of the
    pair: contrast, brightness, sigma). Output: the same batch with ``img1``, ``img2`` ``(B, 3, crop, crop)``
    float32 normalized, and without the sources, ``crop_xy`` and ``jitter``.
    """

    # A plain class, not a dataclass: Lightning's batch transfer would try to rebuild a dataclass field by field.
    def __init__(self, crop_size: int, mean: Sequence[float], std: Sequence[float],
                 blur_kernel: int | None, jitter: bool) -> None:
        self.crop_size, self.mean, self.std = crop_size, tuple(mean), tuple(std)
        self.blur_kernel, self.jitter = blur_kernel, jitter

    def geometry(self, batch: dict) -> tuple[Tensor, Tensor]:
        """Pop the sources and ``crop_xy`` from ``batch``; unjittered ``(img1, img2)``, each ``(B, 3, crop, crop)``
        float32 levels in [0, 255]."""
        raise NotImplementedError

    def render(self, batch: dict) -> tuple[Tensor, Tensor]:
        """Unnormalized ``(img1, img2)``, each ``(B, 3, crop, crop)`` float32 in [0, 255]; pops the inputs."""
        img1, img2 = self.geometry(batch)
        jitter_params = batch.pop("jitter", None)
        if self.jitter and jitter_params is not None:
            b = img1.shape[0]
            pair = jitter(torch.cat([img1, img2]), torch.cat([jitter_params[:, 0], jitter_params[:, 1]]),
                          self.blur_kernel)
            img1, img2 = pair[:b], pair[b:]
        return img1, img2

    def __call__(self, batch: dict) -> dict:
        img1, img2 = self.render(batch)
        m = torch.tensor(self.mean, dtype=torch.float32, device=img1.device).view(1, 3, 1, 1) * 255
        s = torch.tensor(self.std, dtype=torch.float32, device=img1.device).view(1, 3, 1, 1) * 255
        batch["img1"], batch["img2"] = (img1 - m) / s, (img2 - m) / s
        return batch


class RigidDeviceAugment(DeviceAugment):
    """Render a batch of rigid training pairs from sources and per-item parameters, on the batch's device.

    Args:
        crop_size, mean, std, blur_kernel, jitter: see :class:`DeviceAugment`.
        outside: ``source`` or ``black``, as :class:`geo_transfer.data.pairs.rigid_pairs.RigidPairDataset`.

    Input batch, beyond :class:`DeviceAugment`'s: ``src`` ``(B, S, S, 3)`` uint8; ``angle_deg`` ``(B,)``;
    ``shift_px`` ``(B, 2)`` (kept in the batch).
    """

    def __init__(self, crop_size: int, outside: str, mean: Sequence[float], std: Sequence[float],
                 blur_kernel: int | None, jitter: bool) -> None:
        super().__init__(crop_size, mean, std, blur_kernel, jitter)
        self.outside = outside

    def geometry(self, batch: dict) -> tuple[Tensor, Tensor]:
        src, crop_xy = batch.pop("src"), batch.pop("crop_xy")
        c, dev = self.crop_size, src.device
        b = src.shape[0]
        img1 = crop(src, crop_xy, c)  # (B, 3, c, c)
        M = rigid_matrix(batch["angle_deg"].double(), batch["shift_px"].double(), image_center(c))  # (B, 3, 3)
        if self.outside == "source":
            to_crop = torch.eye(3, dtype=torch.float64, device=dev).repeat(b, 1, 1)
            to_crop[:, 0, 2], to_crop[:, 1, 2] = -crop_xy[:, 0].double(), -crop_xy[:, 1].double()
            img2 = warp(src.permute(0, 3, 1, 2).float(), M @ to_crop, c)
        else:
            img2 = warp(img1, M, c)
        return img1, img2.round()  # the per-item path's warp writes uint8


class ViewsFile:
    """The views of an F dataset as a file: its ``(M, S, S, 3)`` uint8 rows memory-mapped from the image cache's
    ``.npy`` file, named by path, offset, shape and the file's stamp. A renderer holding one is pickled with every
    batch; the array never is: each process (the main one, each DDP rank) maps the file itself, once.

    :meth:`of` gives one only for an array that is a whole memory-mapped file (as the image cache's reader returns
    it), ``None`` for anything else (an array in memory, a view of part of a file): such a dataset sends its crop
    windows instead.
    """

    _open: dict[tuple, np.ndarray] = {}  # per process: (path, offset, shape, stamp) -> the mapped rows

    def __init__(self, path: str, offset: int, shape: tuple[int, ...], stamp: tuple[int, int, int]) -> None:
        self.path, self.offset, self.shape, self.stamp = path, int(offset), tuple(shape), tuple(stamp)

    @classmethod
    def of(cls, images: np.ndarray) -> ViewsFile | None:
        if not (isinstance(images, np.memmap) and images.filename and isinstance(images.base, mmap.mmap)):
            return None  # not a file, or a view of part of one (whose offset numpy does not track)
        if images.dtype != np.uint8 or not images.flags.c_contiguous:
            return None
        return cls(str(images.filename), images.offset, images.shape, _stamp(images.filename))

    def rows(self) -> np.ndarray:
        """The mapped ``(M, S, S, 3)`` rows, in this process.

        Raises:
            RuntimeError: the file is not the one the dataset was built on (replaced or changed since).
        """
        key = (self.path, self.offset, self.shape, self.stamp)
        rows = self._open.get(key)
        if rows is None:
            now = _stamp(self.path) if os.path.exists(self.path) else None
            if now != self.stamp:
                raise RuntimeError(f"the views file {self.path} changed after its data set was built (stamp {now}, "
                                   f"expected {self.stamp}): its crops would not be the items' crops; rerun the job")
            rows = self._open[key] = np.memmap(self.path, np.uint8, "r", self.offset, self.shape)
        return rows

    def windows(self, views: Tensor, crop_xy: Tensor, size: int) -> tuple[Tensor, Tensor]:
        """``(B, size, size, 3)`` uint8 crop windows of each item's two views: rows ``views`` ``(B, 2)`` at the
        top-left corners ``crop_xy`` ``(B, 2)`` ``(x0, y0)``; on ``crop_xy``'s device."""
        rows, idx, xy = self.rows(), views.cpu().numpy(), crop_xy.cpu().numpy()
        out = np.empty((2, len(idx), size, size, 3), np.uint8)
        for b, ((i1, i2), (x0, y0)) in enumerate(zip(idx, xy, strict=True)):
            out[0, b] = rows[i1, y0 : y0 + size, x0 : x0 + size]
            out[1, b] = rows[i2, y0 : y0 + size, x0 : x0 + size]
        out = torch.from_numpy(out).to(crop_xy.device)
        return out[0], out[1]


def _stamp(path: str) -> tuple[int, int, int]:
    st = os.stat(path)
    return st.st_ino, st.st_size, st.st_mtime_ns


class FundamentalDeviceAugment(DeviceAugment):
    """Render a batch of F training pairs (:class:`geo_transfer.data.pairs.fmatrix_dataset.FundamentalPairDataset`):
    the same crop window in both views, then each view's jitter; the F, points and cameras of the crop come
    from the worker unchanged.

    Input batch, beyond :class:`DeviceAugment`'s, one of:

    - ``views`` ``(B, 2)`` int64, the rows of the two views in the dataset's views file (``views``, a
      :class:`ViewsFile`), and ``crop_xy`` the crop's corner in them: the windows are read here, where the batch is
      rendered, so no pixel travels through the loader (what a dataset on the image cache sends);
    - ``src1``, ``src2`` ``(B, S, S, 3)`` uint8, the two views at ``image_size`` (one ``S`` for every item of a
      dataset: its views are rows of one image array), or just their crop windows (``S`` = crop, ``crop_xy``
      zero; what a dataset on views in memory sends).
    """

    def __init__(self, crop_size: int, mean: Sequence[float], std: Sequence[float], blur_kernel: int | None,
                 jitter: bool, views: ViewsFile | None = None) -> None:
        super().__init__(crop_size, mean, std, blur_kernel, jitter)
        self.views = views

    def geometry(self, batch: dict) -> tuple[Tensor, Tensor]:
        crop_xy, c = batch.pop("crop_xy"), self.crop_size
        if "views" in batch:
            if self.views is None:
                raise ValueError("an F batch of view rows ('views') needs the renderer's views file; it has none")
            # the windows are the crops: exactly crop() of the whole views at crop_xy
            return tuple(w.permute(0, 3, 1, 2).float() for w in self.views.windows(batch.pop("views"), crop_xy, c))
        return crop(batch.pop("src1"), crop_xy, c), crop(batch.pop("src2"), crop_xy, c)


#: A device batch's tensors as one flat ``uint8`` tensor (:func:`pack_tensors`), and where each lies in it.
PACKED_KEY, LAYOUT_KEY = "packed", "packed_layout"


def pack_tensors(batch: dict) -> dict:
    """``batch`` with its tensors moved into one flat ``uint8`` tensor (``PACKED_KEY``) and their keys, dtypes, shapes
    and byte offsets (``LAYOUT_KEY``); :func:`unpack_tensors` gives them back, as views of it.

    A loader worker sends every tensor of a batch as a shared-memory segment of its own, and each costs both
    processes a file-descriptor exchange (about 0.75 ms a tensor for a batch of 32 on these CPUs): one segment
    instead of a dozen made the F device batches' loader 1.4x faster; one copy to the GPU instead of a dozen, too.
    In a worker the flat tensor is made in shared memory, as ``default_collate`` makes its batches.
    """
    from torch.utils.data import get_worker_info

    layout, size = [], 0
    for k, v in batch.items():
        if torch.is_tensor(v):
            size = -(-size // 8) * 8  # every piece 8-byte aligned, so it views as its dtype
            layout.append((k, v.dtype, tuple(v.shape), size))
            size += v.numel() * v.element_size()
    flat = torch.empty(0, dtype=torch.uint8)
    if get_worker_info() is not None:
        flat = flat.new(flat._typed_storage()._new_shared(size))
    else:
        flat = torch.empty(size, dtype=torch.uint8)
    for k, dtype, shape, at in layout:
        v = batch.pop(k)
        flat[at : at + v.numel() * v.element_size()].view(dtype).view(shape).copy_(v)
    batch[PACKED_KEY], batch[LAYOUT_KEY] = flat, layout
    return batch


def unpack_tensors(batch: dict) -> dict:
    """:func:`pack_tensors` undone, on whatever device the flat tensor now lies; a batch without one is returned
    as it is."""
    if PACKED_KEY not in batch:
        return batch
    flat = batch.pop(PACKED_KEY)
    for k, dtype, shape, at in batch.pop(LAYOUT_KEY):
        n = math.prod(shape) * torch.empty(0, dtype=dtype).element_size()
        batch[k] = flat[at : at + n].view(dtype).view(shape)
    return batch


def apply_device_augment(batch):
    """Render the batch if its items were left to the device (a no-op for any other batch)."""
    if isinstance(batch, dict) and BATCH_KEY in batch:
        return batch.pop(BATCH_KEY)(unpack_tensors(batch))
    return batch


def source_tensor(src: np.ndarray) -> Tensor:
    """``(S, S, 3)`` uint8 (possibly a read-only memory map) -> a ``uint8`` tensor the loader can collate."""
    return torch.from_numpy(np.array(src, dtype=np.uint8, copy=True))
