"""Fundamental matrices: under image resizes/crops, normalization, rank 2 and parametrizations.

F from a pose, and E from F, are in :mod:`~geo_transfer.geometry.essential`.

Conventions:
    - ``x2ᵀ F x1 = 0`` for homogeneous pixels x1 of image 1 and x2 of image 2 (pixels: x right, y down, (0, 0)
      the centre of the top-left pixel).
    - ``x̂2ᵀ E x̂1 = 0`` for normalized camera coordinates x̂ = K⁻¹ x.
    - The relative pose (R, t) maps camera-1 coordinates to camera-2, X2 = R X1 + t (OpenCV camera frames).
    - F is defined up to scale; :func:`normalize_fundamental` fixes both scale and sign.

All functions broadcast over leading dims ``(...)`` and work in float32 and float64.
"""

from __future__ import annotations

import numpy as np
import torch

from geo_transfer.geometry.image_transforms import inverse_axis_map


def check_3x3(M: torch.Tensor, name: str) -> None:
    """Raise a ``ValueError`` naming ``name`` unless ``M`` is a ``(..., 3, 3)`` tensor."""
    if M.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must be a (..., 3, 3) tensor, got shape {tuple(M.shape)}")


def transform_fundamental(F: torch.Tensor, A1: torch.Tensor, A2: torch.Tensor) -> torch.Tensor:
    """The fundamental matrix of the two images after each is mapped by a pixel map A_i (e.g. resize then crop).

    Points map by x_i' = A_i x_i, so x2ᵀ F x1 = x2'ᵀ (A2⁻ᵀ F A1⁻¹) x1'.

    Args:
        F: ``(..., 3, 3)`` fundamental matrix of the original images.
        A1, A2: ``(..., 3, 3)`` invertible pixel maps of image 1 and image 2 (see ``image_transforms``).

    Returns:
        ``(..., 3, 3)`` A2⁻ᵀ F A1⁻¹, not normalized.
    """
    for M, name in ((F, "F"), (A1, "A1"), (A2, "A2")):
        check_3x3(M, name)
    return torch.linalg.inv(A2).mT @ F @ torch.linalg.inv(A1)


def transform_fundamental_axis_aligned(F: np.ndarray, A1: np.ndarray, A2: np.ndarray) -> np.ndarray:
    """``(3, 3)`` float64 A2⁻ᵀ F A1⁻¹ for axis-aligned maps (:func:`~geo_transfer.geometry.image_transforms.resize_crop_map`):
    :func:`transform_fundamental` in closed form, without a matrix inverse; not normalized.

    Args:
        F: ``(3, 3)`` F of the source images, x2ᵀ F x1 = 0.
        A1, A2: ``(3, 3)`` float64 maps x' = sx·x + tx, y' = sy·y + ty of image 1 and image 2.
    """
    return inverse_axis_map(A2).T @ np.asarray(F, dtype=np.float64) @ inverse_axis_map(A1)


# Reference for the sign of F: [w]× with w = (1, 1, 0), so <F, W> = F13 − F23 − F31 + F32. See normalize_fundamental.
_SIGN_REFERENCE = ((0.0, 0.0, 1.0), (0.0, 0.0, -1.0), (-1.0, 1.0, 0.0))
_SIGN_REFERENCE_ARRAY = np.array(_SIGN_REFERENCE)


def check_nondegenerate(F: torch.Tensor, eps: float = 1e-12) -> None:
    """Reject fundamental matrices that are (numerically) zero, as :func:`fundamental_from_pose` gives for t = 0.

    A zero baseline has no epipolar geometry, so such a pair has no F to learn or to score against. The norm of F
    scales with ‖t‖ and with the intrinsics; to reject *small* baselines, threshold the translation itself.

    Args:
        F: ``(..., 3, 3)``.
        eps: smallest accepted Frobenius norm.

    Raises:
        ValueError: naming the smallest norm and where it is, if any ‖F‖_F <= eps (or is not finite).
    """
    check_3x3(F, "F")
    norm = torch.linalg.matrix_norm(F)
    bad = ~(norm > eps)
    if bool(bad.any()):
        where = ""
        if bad.ndim:
            index = [tuple(i) for i in bad.nonzero().tolist()]
            where = f" at batch index {index[:5]}{' ...' if len(index) > 5 else ''}"
        raise ValueError(
            f"fundamental matrix has Frobenius norm {norm[bad].min().item():.3g} <= eps={eps:g} (or not finite)"
            f"{where}: the two views have a zero baseline (t = 0), for which F is undefined; reject this pair"
        )


def normalize_fundamental(F: torch.Tensor, eps: float = 1e-12, strict: bool = False) -> torch.Tensor:
    """Scale F to unit Frobenius norm and a fixed sign, so that F, −F and s·F all map to the same matrix.

    The sign makes ⟨F, W⟩ = Σ_ij F_ij W_ij positive for the fixed reference W = [w]× with w = (1, 1, 0)::

        W = [[ 0,  0,  1],
             [ 0,  0, -1],
             [-1,  1,  0]]

    It is applied as a detached factor, so gradients flow through the norm but not through the sign choice.
    (⟨F, W⟩ = 0 keeps the sign of F.)

    Why this W. Any fixed W flips the sign where ⟨F, W⟩ crosses 0, so W must keep the F's of the datasets away
    from that hyperplane; a perturbation of relative size δ can flip the sign only where |cos(F, W)| < δ.
    In pixel coordinates the entries of F have very different sizes: the top-left 2×2 block ~ 1/f², the rest of the
    third row and column ~ c/f², F33 ~ c²/f² (c ~ image size, f the focal length). For a translation between two
    identical cameras, F ∝ [e]× with e = (ex, ey, 1) the epipole in pixels, so F33 = 0; a small rotation, or
    crops at different places in the two images, makes F33 ∝ cross terms of e and the shift whose sign follows
    the sign of the yaw. A reference with W33 ≠ 0, such as arange(1, 10).reshape(3, 3), lets that term decide the
    sign: for K with fx = 300, cx = cy = 112 and t = (0, 0, 1), ⟨F, arange⟩ changes sign at a yaw of about
    −0.04°, i.e. in the middle of a car driving straight. This W ignores F33 and reads the third row and column:
    for F ∝ [e]× H with H close to the identity, ⟨F, W⟩ ≈ 2 (ex + ey), positive for every epipole inside the
    image (ex, ey > 0 with the origin at the top-left pixel); for rectified stereo F ∝ [[0,0,0],[0,0,−1],[0,1,0]]
    it is 2. It is ambiguous only for epipoles on the line ex + ey = 0 through the top-left pixel (outside the
    image) or at infinity in direction (1, −1) (diagonal motion in the image). Over forward motions with fx, fy in
    [140, 500] px, cx, cy in [94, 126] px with independent ±16 px crops, heading within ±10° yaw / ±3° pitch and
    relative rotations up to 5° yaw, |cos(F, W)| >= 0.018, and >= 0.03 for stereo pairs within 1° of rectified.
    The price: for wide-baseline pairs with large rotations ‖F‖ is dominated by F33, so the margin is smaller
    (|cos| < 1e-3 for about a fifth of random wide-baseline scenes).

    Args:
        F: ``(..., 3, 3)`` fundamental matrices of any scale.
        eps: floor of the norm (avoids 0/0 for F = 0) and, with ``strict``, the smallest accepted norm.
        strict: raise :class:`ValueError` (via :func:`check_nondegenerate`) for a zero-baseline F instead of
            returning ~0.

    Returns:
        ``(..., 3, 3)`` with ‖F‖_F = 1 and ⟨F, W⟩ >= 0.
    """
    check_3x3(F, "F")
    if strict:
        check_nondegenerate(F, eps)
    F = F / torch.linalg.matrix_norm(F).clamp_min(eps)[..., None, None]
    W = F.new_tensor(_SIGN_REFERENCE)
    sign = torch.where((F * W).sum(dim=(-2, -1)) < 0, -1.0, 1.0).to(F)
    return F * sign.detach()[..., None, None]


def normalize_fundamental_array(F: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """:func:`normalize_fundamental` with ``strict=True`` of one float64 numpy F, for the data loader.

    The same scale and sign rule, without the per-call overhead of small torch operations (an item's F is one
    3×3 matrix); equal to :func:`normalize_fundamental` up to float64 rounding.

    Args:
        F: ``(3, 3)`` float64 fundamental matrix of any scale.
        eps: smallest accepted Frobenius norm.

    Returns:
        ``(3, 3)`` float64 with ‖F‖_F = 1 and ⟨F, W⟩ >= 0 (a new array).

    Raises:
        ValueError: as :func:`check_nondegenerate`, for ‖F‖_F <= eps (a zero baseline) or a non-finite F.
    """
    F = np.asarray(F, dtype=np.float64)
    if F.shape != (3, 3):
        raise ValueError(f"F must be a (3, 3) array, got shape {F.shape}")
    norm = float(np.sqrt((F * F).sum()))
    if not norm > eps:
        check_nondegenerate(torch.from_numpy(F), eps)  # raises, with its message
    F = F / norm
    return -F if float((F * _SIGN_REFERENCE_ARRAY).sum()) < 0 else F


def rank2_fundamental(params: torch.Tensor) -> torch.Tensor:
    """Build a rank-<=2 fundamental matrix from 8 numbers, the network's output layer.

    The first two columns are c1 = p[0:3] and c2 = p[3:6]; the third is p[6]·c1 + p[7]·c2, so the columns are
    linearly dependent by construction. Every rank-2 F whose first two columns are linearly independent is
    reached (with the scale of F). The result is not normalized; see :func:`normalize_fundamental`.

    Args:
        params: ``(..., 8)``.

    Returns:
        ``(..., 3, 3)`` F.
    """
    if params.shape[-1:] != (8,):
        raise ValueError(f"params must be a (..., 8) tensor, got shape {tuple(params.shape)}")
    c1, c2, (a, b) = params[..., 0:3], params[..., 3:6], params[..., 6:8].unbind(-1)
    c3 = a[..., None] * c1 + b[..., None] * c2
    return torch.stack([c1, c2, c3], dim=-1)


def enforce_rank2(F: torch.Tensor) -> torch.Tensor:
    """The closest rank-2 matrix to F in Frobenius norm: its smallest singular value set to zero.

    Args:
        F: ``(..., 3, 3)``.

    Returns:
        ``(..., 3, 3)`` U diag(s1, s2, 0) Vᵀ.
    """
    check_3x3(F, "F")
    U, S, Vh = torch.linalg.svd(F)
    S = torch.cat([S[..., :2], torch.zeros_like(S[..., 2:])], dim=-1)
    return U @ (S[..., :, None] * Vh)


def hartley_matrix(size: int, dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
    """The pixel map T of Hartley's normalization for a square ``size`` x ``size`` image: centred, scaled to [-1, 1].

    Pixel centres 0 … size − 1 map to (2x − (size − 1)) / size, so the image spans [-1, 1] in both axes (Hartley,
    "In defense of the eight-point algorithm", 1997: centred and scaled to about unit size). A fundamental matrix
    of pixels F maps to F_n = T⁻ᵀ F T⁻¹ in these coordinates and back by F = Tᵀ F_n T (:func:`to_normalized_frame`,
    :func:`to_pixel_frame`).

    Returns:
        ``(3, 3)`` T, x_n = T x for homogeneous pixels x.
    """
    s = 2.0 / size
    c = -(size - 1) / size
    return torch.tensor([[s, 0.0, c], [0.0, s, c], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def to_normalized_frame(F: torch.Tensor, size: int) -> torch.Tensor:
    """``(..., 3, 3)`` F of pixels of two ``size`` x ``size`` images -> T⁻ᵀ F T⁻¹ in :func:`hartley_matrix` coordinates
    (not normalized in scale)."""
    check_3x3(F, "F")
    T_inv = torch.linalg.inv(hartley_matrix(size, torch.float64)).to(F)
    return T_inv.mT @ F @ T_inv


def to_pixel_frame(F_n: torch.Tensor, size: int) -> torch.Tensor:
    """``(..., 3, 3)`` F of :func:`hartley_matrix` coordinates -> Tᵀ F_n T in pixels of the ``size`` x ``size``
    images (not normalized in scale)."""
    check_3x3(F_n, "F_n")
    T = hartley_matrix(size, F_n.dtype, F_n.device)
    return T.mT @ F_n @ T


def _orthonormal_pair(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-8) -> tuple[torch.Tensor, torch.Tensor]:
    """Gram–Schmidt of two ``(..., 3)`` vectors: the first two columns of the continuous 6D rotation representation
    (Zhou et al., CVPR 2019), ``(..., 3)`` each."""
    u1 = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True).clamp_min(eps)
    b = b - (u1 * b).sum(-1, keepdim=True) * u1
    u2 = b / torch.linalg.vector_norm(b, dim=-1, keepdim=True).clamp_min(eps)
    return u1, u2


#: Outputs of :func:`orthonormal_fundamental`: 6 for U, 6 for V, 1 angle.
ORTHONORMAL_PARAMS = 13


def orthonormal_fundamental(params: torch.Tensor) -> torch.Tensor:
    """A rank-2 F of unit Frobenius norm from 13 numbers: F = U diag(cos φ, sin φ, 0) Vᵀ.

    Bartoli & Sturm's orthonormal representation ("Non-linear estimation of the fundamental matrix with minimal
    parameters", PAMI 2004) with U and V in the continuous 6D representation (Zhou et al., "On the continuity of
    rotation representations in neural networks", CVPR 2019): ``params[..., 0:6]`` are two vectors whose
    Gram–Schmidt gives the first two columns u1, u2 of U, ``params[..., 6:12]`` likewise v1, v2 of V, and
    ``params[..., 12]`` is φ. F = cos φ · u1 v1ᵀ + sin φ · u2 v2ᵀ; its right null vector (F e1 = 0) is
    e1 = v1 × v2 and its left one (e2ᵀ F = 0) is e2 = u1 × u2.

    Why this form. Every unit-norm rank-2 matrix is reached, and with bounded outputs: the epipoles are unit
    vectors, so an epipole at infinity (rectified stereo, e = (1, 0, 0)) is as near as one at the image centre
    (e = (0, 0, 1)), and no output has to grow to move an epipole across or out of the image. The map is
    continuous and smooth wherever the two input vectors of each pair are independent, which a network's outputs
    almost surely are. The rank-2 layer of 8 outputs (:func:`rank2_fundamental`) puts the right epipole at
    (−p[6], −p[7], 1): at infinity only as those outputs grow without bound.

    Args:
        params: ``(..., 13)``.

    Returns:
        ``(..., 3, 3)`` F, ‖F‖_F = 1 (sign not fixed: see :func:`normalize_fundamental`).
    """
    if params.shape[-1:] != (ORTHONORMAL_PARAMS,):
        raise ValueError(f"params must be a (..., {ORTHONORMAL_PARAMS}) tensor, got shape {tuple(params.shape)}")
    u1, u2 = _orthonormal_pair(params[..., 0:3], params[..., 3:6])
    v1, v2 = _orthonormal_pair(params[..., 6:9], params[..., 9:12])
    phi = params[..., 12, None, None]
    return torch.cos(phi) * u1[..., :, None] * v1[..., None, :] + torch.sin(phi) * u2[..., :, None] * v2[..., None, :]


def orthonormal_parameters(F: torch.Tensor) -> torch.Tensor:
    """The 13 numbers that :func:`orthonormal_fundamental` maps to ``F`` (its closest rank-2 matrix, scaled to unit
    norm): the first two left and right singular vectors and φ = atan2(σ2, σ1).

    Args:
        F: ``(..., 3, 3)``, any scale, not zero.

    Returns:
        ``(..., 13)``; ``orthonormal_fundamental(orthonormal_parameters(F)) = enforce_rank2(F) / ‖enforce_rank2(F)‖``.
    """
    check_3x3(F, "F")
    U, S, Vh = torch.linalg.svd(F)
    phi = torch.atan2(S[..., 1], S[..., 0])
    return torch.cat([U[..., :, 0], U[..., :, 1], Vh[..., 0, :], Vh[..., 1, :], phi[..., None]], dim=-1)


#: Outputs of :func:`pose_fundamental`: 6 for the rotation, 3 for the translation, 2 log focal factors.
POSE_PARAMS = 11


def pose_of_parameters(params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The rotation ``(..., 3, 3)`` and translation ``(..., 3)`` (not normalized) of :func:`pose_fundamental`'s
    ``(..., 11)`` parameters: R's first two columns are the Gram–Schmidt of ``params[..., 0:3]`` and
    ``params[..., 3:6]``, its third their cross product; t is ``params[..., 6:9]``."""
    if params.shape[-1:] != (POSE_PARAMS,):
        raise ValueError(f"params must be a (..., {POSE_PARAMS}) tensor, got shape {tuple(params.shape)}")
    r1, r2 = _orthonormal_pair(params[..., 0:3], params[..., 3:6])
    return torch.stack([r1, r2, torch.linalg.cross(r1, r2)], dim=-1), params[..., 6:9]


def pose_fundamental(params: torch.Tensor, focal: float) -> torch.Tensor:
    """A rank-2 F of unit Frobenius norm from a relative pose and two focal lengths, in :func:`hartley_matrix`
    coordinates: F_n = A2⁻ᵀ [t]× R A1⁻¹ with A_i = diag(f_i, f_i, 1), the principal points at the image centre.

    ``params[..., 0:6]`` are two vectors whose Gram–Schmidt gives the first two columns of R (the continuous 6D
    representation, Zhou et al., CVPR 2019), ``params[..., 6:9]`` is t (any scale), ``params[..., 9:11]`` are
    g1, g2 with f_i = ``focal`` · exp(g_i). Two views with a centred principal point and square pixels give every
    F of this form: 7 numbers for F's 7 degrees of freedom (Bougnoux's focal lengths from F, ICCV 1998; an F whose
    focal lengths, computed with centred principal points, are imaginary is not reached). The point of the form:
    the rotation is an output of its own, R = I at ``params[..., 0:6] = (1, 0, 0, 0, 1, 0)``, so what the
    translation's learning does to F cannot turn it, and a rotation the images do not tell stays "no rotation".

    Args:
        params: ``(..., 11)``.
        focal: the focal length both views start from, in the frame's units (half the image side; a 224-px
            input with a 250-px focal length is 2.23).

    Returns:
        ``(..., 3, 3)`` F_n, ‖F_n‖_F = 1 (sign not fixed: see :func:`normalize_fundamental`).
    """
    from geo_transfer.geometry.camera import skew

    R, t = pose_of_parameters(params)
    E = skew(t) @ R
    inv_f = torch.exp(-params[..., 9:11]) / focal  # 1 / f_i
    ones = torch.ones_like(inv_f[..., :1])
    a1 = torch.cat([inv_f[..., 0:1], inv_f[..., 0:1], ones], dim=-1)  # diag(A1⁻¹)
    a2 = torch.cat([inv_f[..., 1:2], inv_f[..., 1:2], ones], dim=-1)
    F = a2[..., :, None] * E * a1[..., None, :]
    return F / torch.linalg.matrix_norm(F).clamp_min(1e-12)[..., None, None]


def epipoles(F: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two epipoles of F as unit homogeneous vectors: e1 with F e1 = 0 (image 1), e2 with e2ᵀ F = 0 (image 2).

    Args:
        F: ``(..., 3, 3)``, rank 2 (for a full-rank F: the singular vectors of its smallest singular value).

    Returns:
        e1, e2: ``(..., 3)`` unit vectors, sign arbitrary; the pixel position is (e[0] / e[2], e[1] / e[2]),
        at infinity in direction (e[0], e[1]) where e[2] = 0.
    """
    check_3x3(F, "F")
    U, _, Vh = torch.linalg.svd(F)
    return Vh[..., 2, :], U[..., :, 2]
