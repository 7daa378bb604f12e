"""Siamese pair encoder: one backbone for both images, a fusion of the two feature maps, and a
feature extractor that turns the fused map into the vector the regression head reads.

Fusion (``inputs``): ``both`` concatenates the two maps on channels (paper default),
``transformed`` keeps the second image's map only, ``both_hadamard`` adds their element-wise
product to the concatenation, ``hadamard`` keeps the product only. ``correlation`` (not in the paper; Rocco,
Arandjelović & Sivic, "Convolutional neural network architecture for geometric matching", CVPR 2017) replaces
them by the correlation of every position of the second map with every position of the first: what a
geometric regression needs to read is where each part of one view lies in the other.

Features (``features``): ``conv`` (paper default) applies two 3x3 convolutions (256 and 512
channels, each followed by BatchNorm and ReLU: the paper names both without fixing their order; ours is
Conv, BN, ReLU) and a location-aware max-pool; ``spatial`` flattens the
fused map; ``gap`` averages it over space; ``cls`` uses the CLS tokens of a ViT (fused the same way).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from geo_transfer.errors import ConfigError
from geo_transfer.models.backbones import Backbone

FUSIONS = ("both", "transformed", "both_hadamard", "hadamard", "correlation")
FEATURES = ("conv", "spatial", "gap", "cls")


def fuse(a: Tensor, b: Tensor, mode: str) -> Tensor:
    """Fuse the features of image 1 (``a``) and image 2 (``b``), both ``(B, D, ...)``, along dim 1."""
    if mode == "both":
        return torch.cat([a, b], dim=1)
    if mode == "transformed":
        return b
    if mode == "both_hadamard":
        return torch.cat([a, b, a * b], dim=1)
    if mode == "hadamard":
        return a * b
    if mode == "correlation":
        return correlation(a, b)
    raise ConfigError(f"encoder.inputs={mode!r} is unknown; choose one of {', '.join(FUSIONS)}")


def correlation(a: Tensor, b: Tensor) -> Tensor:
    """The global correlation of two maps ``(B, D, H, W)`` (Rocco et al. 2017, eq. 1 and their normalization):
    ``(B, H * W, H, W)`` whose channel ``k = i * W + j`` at position ``(y, x)`` is the cosine similarity of ``a`` at
    ``(i, j)`` and ``b`` at ``(y, x)``, then ReLU and L2 normalization over the channels at each position (a
    position of ``b`` that matches one of ``a`` well gets one strong channel whatever the texture's contrast)."""
    bsz, d, h, w = a.shape
    a = F.normalize(a.flatten(2), dim=1)  # (B, D, HW)
    b = F.normalize(b.flatten(2), dim=1)
    corr = torch.bmm(a.transpose(1, 2), b)  # (B, HW of a, HW of b)
    return F.normalize(F.relu(corr), dim=1).view(bsz, h * w, h, w)


def fused_channels(d: int, mode: str, grid: tuple[int, int] = (1, 1)) -> int:
    """Channels after :func:`fuse` of two ``d``-channel inputs on a ``grid`` ``(H, W)`` map."""
    if mode == "correlation":
        return grid[0] * grid[1]
    return {"both": 2 * d, "transformed": d, "both_hadamard": 3 * d, "hadamard": d}[mode]


class LocationAwareMaxPool(nn.Module):
    """Max-pool that also reports where each maximum was.

    For an input ``(B, C, H, W)`` and a ``kernel`` x ``kernel`` window (stride = kernel), returns
    ``(B, 3C, H', W')``: the pooled values, then the x positions, then the y positions of the maxima,
    normalized to [0, 1] over the input map (``x / (W - 1)``, ``y / (H - 1)``; 0 for a map of side 1).
    ``kernel=None`` pools the whole map to one cell (a global max with positions).
    """

    def __init__(self, kernel: int | None = 2) -> None:
        super().__init__()
        self.kernel = kernel

    def output_size(self, h: int, w: int) -> tuple[int, int]:
        if self.kernel is None:
            return 1, 1
        return max(1, h // self.kernel), max(1, w // self.kernel)

    def forward(self, x: Tensor) -> Tensor:
        _, _, h, w = x.shape
        if self.kernel is None or self.kernel > min(h, w):
            values, idx = F.adaptive_max_pool2d(x, 1, return_indices=True)
        else:
            values, idx = F.max_pool2d(x, self.kernel, stride=self.kernel, return_indices=True)
        # The indices are flat positions in the *input* map; normalize by its width and height.
        px = (idx % w).to(x.dtype) / max(w - 1, 1)
        py = torch.div(idx, w, rounding_mode="floor").to(x.dtype) / max(h - 1, 1)
        return torch.cat([values, px, py], dim=1)


class ConvFeatures(nn.Module):
    """Two 3x3 conv + BN + ReLU layers, then :class:`LocationAwareMaxPool`, flattened."""

    def __init__(self, in_channels: int, channels: Sequence[int] = (256, 512), pool_kernel: int | None = 2) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for out in channels:
            layers += [nn.Conv2d(c, out, 3, padding=1, bias=False), nn.BatchNorm2d(out), nn.ReLU(inplace=True)]
            c = out
        self.convs = nn.Sequential(*layers)
        self.pool = LocationAwareMaxPool(pool_kernel)
        self.out_channels = c

    def out_dim(self, h: int, w: int) -> int:
        ph, pw = self.pool.output_size(h, w)
        return 3 * self.out_channels * ph * pw

    def forward(self, x: Tensor) -> Tensor:
        return self.pool(self.convs(x)).flatten(1)


class PairEncoder(nn.Module):
    """Encode an image pair into one feature vector.

    Args:
        backbone: the shared (Siamese) backbone.
        inputs: fusion mode, one of :data:`FUSIONS`.
        features: feature mode, one of :data:`FEATURES`.
        conv_channels: channels of the two convolutions of ``features=conv`` (paper: 256, 512).
        pool_kernel: window of the location-aware max-pool (``null`` = global).

    ``forward(img1, img2)`` takes two ``(B, 3, S, S)`` normalized batches and returns ``(B, out_dim)``.
    Both images go through the backbone in one call, concatenated on the batch axis.
    """

    def __init__(
        self,
        backbone: Backbone,
        inputs: str = "both",
        features: str = "conv",
        conv_channels: Sequence[int] = (256, 512),
        pool_kernel: int | None = 2,
    ) -> None:
        super().__init__()
        if inputs not in FUSIONS:
            raise ConfigError(f"encoder.inputs={inputs!r} is unknown; choose one of {', '.join(FUSIONS)}")
        if features not in FEATURES:
            raise ConfigError(f"encoder.features={features!r} is unknown; choose one of {', '.join(FEATURES)}")
        if inputs == "correlation" and features == "cls":
            raise ConfigError("encoder.inputs=correlation compares positions of the two maps; a CLS token has none: "
                              "use encoder.features=conv, spatial or gap")
        if features == "cls" and not backbone.has_cls:
            raise ConfigError(
                f"encoder.features=cls needs a ViT with a CLS token, but backbone {backbone.name!r} is a "
                f"{backbone.family.upper()}; use encoder.features=conv, spatial or gap"
            )
        self.backbone, self.inputs, self.features = backbone, inputs, features
        if backbone.family == "cnn":
            # NHWC convolutions are markedly faster on CPUs (oneDNN) and on GPU tensor cores.
            backbone.to(memory_format=torch.channels_last)
        h, w = backbone.grid_size
        d = fused_channels(backbone.out_channels, inputs, (h, w))
        if features == "conv":
            self.conv = ConvFeatures(d, conv_channels, pool_kernel)
            self.out_dim = self.conv.out_dim(h, w)
        else:
            self.conv = None
            self.out_dim = d * h * w if features == "spatial" else d

    def forward(self, img1: Tensor, img2: Tensor) -> Tensor:
        x = torch.cat([img1, img2], dim=0)
        if self.backbone.family == "cnn":
            x = x.contiguous(memory_format=torch.channels_last)
        out = self.backbone(x)
        if self.features == "cls":
            a, b = out.cls.chunk(2, dim=0)
            return fuse(a, b, self.inputs)
        return self.features_of_maps(*out.map.chunk(2, dim=0))

    def features_of_maps(self, a: Tensor, b: Tensor) -> Tensor:
        """The vector the head reads, from the backbone's maps ``a`` (image 1) and ``b`` (image 2): what
        :meth:`forward` does after the backbone (a fixed backbone's maps can be computed once and trained on)."""
        x = fuse(a, b, self.inputs)
        if self.features == "conv":
            return self.conv(x)
        if self.features == "gap":
            return x.mean(dim=(2, 3))
        return x.flatten(1)
