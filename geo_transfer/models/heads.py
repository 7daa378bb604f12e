"""Regression heads: an MLP on the encoder's feature vector.

Rigid head: 3 outputs, (angle, tx, ty) normalized to [-1, 1]. Fundamental head: the MLP's outputs turned into a
rank-2 matrix by one of :data:`PARAMETRIZATIONS`, in one of :data:`FRAMES`, returned in pixels of the network
input and Frobenius-normalized with the sign convention of
:func:`geo_transfer.geometry.fundamental.normalize_fundamental` (the one the targets use).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from geo_transfer.errors import ConfigError
from geo_transfer.geometry.fundamental import (
    ORTHONORMAL_PARAMS,
    POSE_PARAMS,
    normalize_fundamental,
    orthonormal_fundamental,
    pose_fundamental,
    pose_of_parameters,
    rank2_fundamental,
    to_pixel_frame,
)

#: ``task.head.parametrization``: how the MLP's outputs become a rank-2 F.
#:   ``orthonormal``: 13 outputs, F = U diag(cos φ, sin φ, 0) Vᵀ with U, V in the 6D rotation representation
#:   (:func:`~geo_transfer.geometry.fundamental.orthonormal_fundamental`): epipoles are unit vectors, anywhere
#:   in or out of the image or at infinity with bounded outputs.
#:   ``pose``: 11 outputs, F = A2⁻ᵀ [t]× R A1⁻¹ from a rotation (6D), a translation and two focal lengths about the
#:   image centre (:func:`~geo_transfer.geometry.fundamental.pose_fundamental`; ``frame=normalized`` only): the
#:   rotation is an output of its own, starting at R = I.
#:   ``authors``: 8 outputs, third column = α c1 + β c2 (:func:`~geo_transfer.geometry.fundamental.rank2_fundamental`,
#:   the authors' ``paramterization_layer``): the right epipole is (−α, −β, 1) in the frame's coordinates.
PARAMETRIZATIONS = {"orthonormal": ORTHONORMAL_PARAMS, "pose": POSE_PARAMS, "authors": 8}
#: ``task.head.frame``: the coordinates the head's F is built in. ``normalized``: Hartley's, the 224 × 224 input
#: centred and scaled to [-1, 1] (:func:`~geo_transfer.geometry.fundamental.hartley_matrix`), then mapped to pixels
#: as F = Tᵀ F_n T; ``pixel``: pixels of the input directly (the authors').
FRAMES = ("normalized", "pixel")


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, dropout: float = 0.0) -> nn.Sequential:
    """``Linear -> ReLU`` for each hidden width, then a linear output layer."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU(inplace=True)]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        d = h
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class RigidHead(nn.Module):
    """``(B, in_dim)`` features -> ``(B, 3)`` normalized (angle, tx, ty)."""

    def __init__(self, in_dim: int, hidden: Sequence[int] = (512, 1024), dropout: float = 0.0) -> None:
        super().__init__()
        self.mlp = mlp(in_dim, hidden, 3, dropout)

    def forward(self, x: Tensor) -> Tensor:
        return self.mlp(x)


#: The orthonormal head's initial output bias: U = I, V = [[0, 1, 0], [−1, 0, 0], [0, 0, 1]], φ = π/4, i.e.
#: F_n = [[0, −1, 0], [1, 0, 0], [0, 0, 0]] / √2 = [e]× / √2 for e = (0, 0, 1): pure forward motion, both epipoles at
#: the image centre in the normalized frame. The random last-layer weights spread each pair's epipoles around it.
ORTHONORMAL_BIAS = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0, math.pi / 4)
#: The pose head's initial output bias: R = I, t = (0, 0, 1), both focal lengths at ``task.head.focal``: the same
#: pure forward motion as :data:`ORTHONORMAL_BIAS` (F_n ∝ [e3]×, both epipoles at the image centre).
POSE_BIAS = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)


class FundamentalHead(nn.Module):
    """``(B, in_dim)`` features -> ``(B, 3, 3)`` rank-2, unit-Frobenius-norm F in pixels of the input, fixed sign.

    Args:
        in_dim: feature size.
        hidden: MLP widths (paper: 1024, 512).
        dropout: after each hidden layer.
        parametrization: one of :data:`PARAMETRIZATIONS`. The default, ``authors``, is the layer of every
            checkpoint written before ``task.head.parametrization`` existed; ``conf/task/fmatrix.yaml`` picks
            ``orthonormal``.
        frame: one of :data:`FRAMES` (default ``pixel``, as such checkpoints).
        image_size: side of the square network input, pixels (the frame ``normalized`` depends on it).
        focal: ``parametrization=pose`` only: the focal length both views start from, in units of half the
            input's side (2.0: a 224-px focal length on a 224-px input, a 53° field of view).
    """

    def __init__(self, in_dim: int, hidden: Sequence[int] = (1024, 512), dropout: float = 0.0,
                 parametrization: str = "authors", frame: str = "pixel", image_size: int = 224,
                 focal: float = 2.0) -> None:
        super().__init__()
        if parametrization not in PARAMETRIZATIONS:
            raise ConfigError(f"task.head.parametrization={parametrization!r} is unknown; choose one of "
                              f"{', '.join(PARAMETRIZATIONS)}")
        if frame not in FRAMES:
            raise ConfigError(f"task.head.frame={frame!r} is unknown; choose one of {', '.join(FRAMES)}")
        if parametrization == "pose" and frame != "normalized":
            raise ConfigError("task.head.parametrization=pose builds F about the image centre: it needs "
                              f"task.head.frame=normalized, got {frame!r}")
        if not focal > 0:
            raise ConfigError(f"task.head.focal={focal!r}: expected a positive focal length (half-sides)")
        self.parametrization, self.frame, self.image_size = parametrization, frame, int(image_size)
        self.focal = float(focal)
        self.mlp = mlp(in_dim, hidden, PARAMETRIZATIONS[parametrization], dropout)
        bias = {"orthonormal": ORTHONORMAL_BIAS, "pose": POSE_BIAS}.get(parametrization)
        if bias is not None:
            with torch.no_grad():
                self.mlp[-1].bias.copy_(torch.tensor(bias))
                if parametrization == "pose":  # every pair starts at R = I; its translation and focal lengths spread
                    self.mlp[-1].weight[:6].zero_()

    def raw(self, x: Tensor) -> Tensor:
        """``(B, 3, 3)`` F in the head's frame, before the frame change and normalization."""
        return self._raw_of(self.mlp(x))

    def _raw_of(self, p: Tensor) -> Tensor:
        if self.parametrization == "orthonormal":
            return orthonormal_fundamental(p)
        if self.parametrization == "pose":
            return pose_fundamental(p, self.focal)
        return rank2_fundamental(p)

    def with_pose(self, x: Tensor) -> tuple[Tensor, tuple[Tensor, Tensor]]:
        """``parametrization=pose`` only: :meth:`forward`'s F and the rotation ``(B, 3, 3)`` and translation
        ``(B, 3)`` it is built from, from one pass of the MLP (the loss's pose terms, ``task.loss.rotation`` /
        ``translation``, compare them with the pair's)."""
        if self.parametrization != "pose":
            raise ConfigError(f"the pose of the head's F: task.head.parametrization=pose only, not "
                              f"{self.parametrization!r}")
        p = self.mlp(x)
        return self._finish(self._raw_of(p)), pose_of_parameters(p)

    def forward(self, x: Tensor) -> Tensor:
        return self._finish(self.raw(x))

    def _finish(self, F: Tensor) -> Tensor:
        """F of the head's frame -> unit-norm F in pixels of the input, fixed sign."""
        if self.frame == "normalized":
            F = to_pixel_frame(F, self.image_size)
        return normalize_fundamental(F)
