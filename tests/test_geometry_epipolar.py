"""Tests of geometry.fundamental and geometry.epipolar on synthetic two-view scenes with known cameras."""

from __future__ import annotations

import math

import kornia.geometry.epipolar as kepi
import pytest
import torch

from geo_transfer.geometry.camera import skew
from geo_transfer.geometry.epipolar import (
    algebraic_distance,
    algebraic_error,
    epipolar_residual,
    sampson_distance,
    sampson_error,
    symmetric_epipolar_distance,
    symmetric_epipolar_error,
)
from geo_transfer.geometry.essential import essential_from_pose, fundamental_from_pose
from geo_transfer.geometry.fundamental import (
    check_nondegenerate,
    enforce_rank2,
    normalize_fundamental,
    rank2_fundamental,
    transform_fundamental,
)
from geo_transfer.geometry.image_transforms import crop_matrix, resize_matrix, transform_points

F64 = torch.float64


def random_intrinsics(batch: int, g: torch.Generator, width: float, height: float) -> torch.Tensor:
    """``(batch, 3, 3)`` pinhole intrinsics with a small skew, principal point near the image centre."""
    u = lambda lo, hi: lo + (hi - lo) * torch.rand(batch, generator=g, dtype=F64)  # noqa: E731
    K = torch.zeros(batch, 3, 3, dtype=F64)
    K[:, 0, 0], K[:, 1, 1] = u(0.6, 1.4) * width, u(0.6, 1.4) * width
    K[:, 0, 1] = u(-2.0, 2.0)
    K[:, 0, 2], K[:, 1, 2] = u(0.4, 0.6) * width, u(0.4, 0.6) * height
    K[:, 2, 2] = 1.0
    return K


def make_scene(batch: int = 4, n: int = 50, large_rotation: bool = False, seed: int = 0) -> dict:
    """Two views of random 3D points in front of both cameras.

    Camera 1 is the world frame; camera 2 looks at the centre of the point cloud from a random direction
    (rotations up to 10° or 30–80°), with an extra random offset so the baseline is never zero.
    Images are 640×480 (view 1) and 500×375 (view 2). Everything float64.
    """
    g = torch.Generator().manual_seed(seed)
    K1 = random_intrinsics(batch, g, 640.0, 480.0)
    K2 = random_intrinsics(batch, g, 500.0, 375.0)
    axis = torch.nn.functional.normalize(torch.randn(batch, 3, generator=g, dtype=F64), dim=-1)
    lo, hi = (30.0, 80.0) if large_rotation else (1.0, 10.0)
    angle = torch.deg2rad(lo + (hi - lo) * torch.rand(batch, 1, generator=g, dtype=F64))
    R = torch.linalg.matrix_exp(skew(axis * angle))
    centre = torch.tensor([0.0, 0.0, 6.0], dtype=F64)
    offset = torch.nn.functional.normalize(torch.randn(batch, 3, generator=g, dtype=F64), dim=-1)
    # Camera 2's optical axis in camera-1 coordinates is the third row of R.
    C2 = centre - 6.0 * R[:, 2] + offset
    t = -(R @ C2[..., None]).squeeze(-1)
    X1 = centre + 2.0 * (torch.rand(batch, n, 3, generator=g, dtype=F64) * 2 - 1)
    X2 = X1 @ R.mT + t[:, None]
    assert (X1[..., 2] > 0).all() and (X2[..., 2] > 0).all()
    project = lambda K, X: (X @ K.mT)[..., :2] / X[..., 2:]  # noqa: E731
    return dict(K1=K1, K2=K2, R=R, t=t, pts1=project(K1, X1), pts2=project(K2, X2))


@pytest.fixture(params=[False, True], ids=["small_rotation", "large_rotation"])
def scene(request) -> dict:
    return make_scene(large_rotation=request.param)


def scene_F(s: dict) -> torch.Tensor:
    return fundamental_from_pose(s["K1"], s["K2"], s["R"], s["t"])


def perturbed(F: torch.Tensor, scale: float = 0.05, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return normalize_fundamental(F) + scale * torch.randn(F.shape, generator=g, dtype=F.dtype) / 3


def einsum_residual(F: torch.Tensor, pts1: torch.Tensor, pts2: torch.Tensor) -> torch.Tensor:
    """x2ᵀ F x1 written out independently of the library's matrix products."""
    h = lambda p: torch.cat([p, torch.ones_like(p[..., :1])], dim=-1)  # noqa: E731
    return torch.einsum("...ni,...ij,...nj->...n", h(pts2), F, h(pts1))


# --------------------------------------------------------------------------------------------------------------
# fundamental_from_pose and the epipolar constraint


def test_projections_satisfy_fundamental(scene):
    F = normalize_fundamental(scene_F(scene))
    r = epipolar_residual(F, scene["pts1"], scene["pts2"])
    assert r.shape == (4, 50)
    assert r.abs().max() < 1e-10
    sed = symmetric_epipolar_distance(F, scene["pts1"], scene["pts2"])
    assert sed.shape == (4,)
    assert sed.max() < 1e-16
    # A wrong F is far off: the test can tell.
    assert symmetric_epipolar_distance(perturbed(F), scene["pts1"], scene["pts2"]).min() > 1.0


def test_fundamental_matches_kornia(scene):
    K1, K2, R, t = scene["K1"], scene["K2"], scene["R"], scene["t"]
    eye, zero = torch.eye(3, dtype=F64).expand_as(R), torch.zeros_like(t)
    P1 = K1 @ torch.cat([eye, zero[..., None]], dim=-1)
    P2 = K2 @ torch.cat([R, t[..., None]], dim=-1)
    F_ref = kepi.fundamental_from_projections(P1, P2)
    torch.testing.assert_close(normalize_fundamental(scene_F(scene)), normalize_fundamental(F_ref))
    E_ref = kepi.essential_from_Rt(eye, zero[..., None], R, t[..., None])
    torch.testing.assert_close(essential_from_pose(R, t), E_ref)


# --------------------------------------------------------------------------------------------------------------
# Per-point errors and per-pair distances


def test_errors_match_kornia(scene):
    F, pts1, pts2 = perturbed(scene_F(scene)), scene["pts1"], scene["pts2"]
    torch.testing.assert_close(epipolar_residual(F, pts1, pts2), einsum_residual(F, pts1, pts2))
    torch.testing.assert_close(algebraic_error(F, pts1, pts2), einsum_residual(F, pts1, pts2).abs())
    sed_ref = kepi.symmetrical_epipolar_distance(pts1, pts2, F, squared=True)
    sampson_ref = kepi.sampson_epipolar_distance(pts1, pts2, F, squared=True)
    torch.testing.assert_close(symmetric_epipolar_error(F, pts1, pts2, eps=0.0), sed_ref)
    torch.testing.assert_close(sampson_error(F, pts1, pts2, eps=0.0), sampson_ref)
    # The default eps guards F -> 0 without biasing a unit-norm F.
    torch.testing.assert_close(symmetric_epipolar_error(F, pts1, pts2), sed_ref, rtol=1e-3, atol=0)
    torch.testing.assert_close(sampson_error(F, pts1, pts2), sampson_ref, rtol=1e-3, atol=0)
    torch.testing.assert_close(symmetric_epipolar_distance(F, pts1, pts2, eps=0.0), sed_ref.mean(-1))
    torch.testing.assert_close(sampson_distance(F, pts1, pts2, eps=0.0), sampson_ref.mean(-1))
    torch.testing.assert_close(
        algebraic_distance(F, pts1, pts2), einsum_residual(F, pts1, pts2).abs().mean(-1)
    )


def test_sed_of_a_hand_made_case():
    # Rectified stereo, F ∝ [[0,0,0],[0,0,-1],[0,1,0]]: epipolar lines are rows, so SED = 2·(y1 − y2)².
    F = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=F64)
    pts1 = torch.tensor([[10.0, 5.0], [3.0, 7.0]], dtype=F64)
    pts2 = torch.tensor([[2.0, 8.0], [100.0, 7.0]], dtype=F64)
    torch.testing.assert_close(
        symmetric_epipolar_error(F, pts1, pts2, eps=0.0), torch.tensor([18.0, 0.0], dtype=F64)
    )
    torch.testing.assert_close(sampson_error(F, pts1, pts2, eps=0.0), torch.tensor([4.5, 0.0], dtype=F64))
    torch.testing.assert_close(algebraic_error(F, pts1, pts2), torch.tensor([3.0, 0.0], dtype=F64))


def test_mask_selects_points_and_empty_pair_is_nan(scene):
    F, pts1, pts2 = perturbed(scene_F(scene)), scene["pts1"], scene["pts2"]
    mask = torch.rand(pts1.shape[:-1], generator=torch.Generator().manual_seed(3)) < 0.5
    mask[2] = False
    for pair_fn, point_fn in (
        (symmetric_epipolar_distance, symmetric_epipolar_error),
        (sampson_distance, sampson_error),
        (algebraic_distance, algebraic_error),
    ):
        d = pair_fn(F, pts1, pts2, mask=mask)
        per_point = point_fn(F, pts1, pts2)
        for b in (0, 1, 3):
            torch.testing.assert_close(d[b], per_point[b][mask[b]].mean())
        assert torch.isnan(d[2])


def test_empty_pair_and_invalid_points_leak_no_nan_gradient(scene):
    F = perturbed(scene_F(scene)).requires_grad_()
    pts1, pts2 = scene["pts1"].clone(), scene["pts2"].clone()
    mask = torch.ones(pts1.shape[:-1], dtype=torch.bool)
    mask[1] = False  # an empty pair
    mask[0, :10] = False
    pts1[1] = float("nan")  # invalid points are often NaN-filled
    pts2[0, :10] = float("inf")
    for fn in (symmetric_epipolar_distance, sampson_distance, algebraic_distance):
        F.grad = None
        d = fn(F, pts1, pts2, mask=mask)
        d[~torch.isnan(d)].sum().backward()
        assert torch.isfinite(F.grad).all()
        assert (F.grad[1] == 0).all()
        assert (F.grad[0].abs() > 0).any()
        # Valid rows get the gradient they would get alone.
        F_alone = F.detach()[[0]].requires_grad_()
        fn(F_alone, scene["pts1"][[0], 10:], scene["pts2"][[0], 10:]).sum().backward()
        torch.testing.assert_close(F.grad[0], F_alone.grad[0])


def test_gradcheck_sed_with_mask():
    s = make_scene(batch=3, n=6, seed=5)
    F = perturbed(fundamental_from_pose(s["K1"], s["K2"], s["R"], s["t"]), scale=0.01)
    # Points of the 640×480 image scaled to ~1 so that the finite-difference steps are meaningful.
    pts1, pts2 = s["pts1"] / 640, s["pts2"] / 640
    mask = torch.tensor([[1, 1, 0, 1, 0, 1], [0, 0, 0, 0, 0, 0], [1, 0, 1, 1, 1, 1]], dtype=torch.bool)

    def valid_rows(F, pts1):
        return symmetric_epipolar_distance(F, pts1, pts2, mask=mask)[[0, 2]]

    assert torch.autograd.gradcheck(valid_rows, (F.requires_grad_(), pts1.requires_grad_()))


def test_gradcheck_rank2_then_normalize():
    params = torch.randn(4, 8, dtype=F64, generator=torch.Generator().manual_seed(0), requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: normalize_fundamental(rank2_fundamental(p)), (params,))


def test_float32_and_broadcasting():
    s = make_scene(batch=3, n=7)
    F = fundamental_from_pose(s["K1"], s["K2"], s["R"], s["t"]).float()
    pts1 = s["pts1"].float().expand(2, 3, 7, 2)  # two sets of points per pair
    pts2 = s["pts2"].float().expand(2, 3, 7, 2)
    d = symmetric_epipolar_distance(
        normalize_fundamental(F), pts1, pts2, mask=torch.ones(2, 3, 7, dtype=torch.bool)
    )
    assert d.shape == (2, 3) and d.dtype == torch.float32
    assert d.max() < 1e-3


# --------------------------------------------------------------------------------------------------------------
# F under image resizes and crops


def test_fundamental_after_nonuniform_resize_and_crop(scene):
    # View 1 is 640×480, view 2 500×375: both squashed to 256×256, then cropped to 224×224 at different places.
    A1 = crop_matrix(20.0, 7.0, dtype=F64) @ resize_matrix((640, 480), (256, 256), dtype=F64)
    A2 = crop_matrix(3.0, 31.0, dtype=F64) @ resize_matrix((500, 375), (256, 256), dtype=F64)
    pts1, pts2 = transform_points(A1, scene["pts1"]), transform_points(A2, scene["pts2"])
    F_new = normalize_fundamental(transform_fundamental(scene_F(scene), A1, A2))
    assert symmetric_epipolar_distance(F_new, pts1, pts2).max() < 1e-16
    # The same F from the intrinsics of the new images, K' = A K.
    F_from_K = fundamental_from_pose(A1 @ scene["K1"], A2 @ scene["K2"], scene["R"], scene["t"])
    torch.testing.assert_close(F_new, normalize_fundamental(F_from_K))
    # The old F does not fit the new points.
    assert symmetric_epipolar_distance(normalize_fundamental(scene_F(scene)), pts1, pts2).min() > 1.0


# --------------------------------------------------------------------------------------------------------------
# normalize_fundamental


def test_normalize_unit_norm_and_sign_invariance(scene):
    F = scene_F(scene)
    Fn = normalize_fundamental(F)
    torch.testing.assert_close(torch.linalg.matrix_norm(Fn), torch.ones(4, dtype=F64))
    for other in (-F, 5 * F, -0.01 * F):
        torch.testing.assert_close(normalize_fundamental(other), Fn)
    W = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [-1.0, 1.0, 0.0]], dtype=F64)
    assert ((Fn * W).sum((-2, -1)) > 0).all()


KITTI_K = torch.tensor([[718.856, 0.0, 607.1928], [0.0, 718.856, 185.2157], [0.0, 0.0, 1.0]], dtype=F64)


def test_rectified_stereo_normalizes_to_the_documented_matrix():
    t = torch.tensor([-0.5372, 0.0, 0.0], dtype=F64)  # KITTI cam0 -> cam1
    F = normalize_fundamental(fundamental_from_pose(KITTI_K, KITTI_K, torch.eye(3, dtype=F64), t))
    expected = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=F64) / math.sqrt(2)
    torch.testing.assert_close(F, expected)


def yaw(deg: torch.Tensor) -> torch.Tensor:
    """Rotations about the camera's y axis (down), ``(..., 3, 3)``."""
    a = torch.deg2rad(deg)
    c, s, z, o = torch.cos(a), torch.sin(a), torch.zeros_like(a), torch.ones_like(a)
    return torch.stack([c, z, s, z, o, z, -s, z, c], dim=-1).reshape(*a.shape, 3, 3)


def car_camera(cx: float = 112.0, cy: float = 112.0) -> torch.Tensor:
    return torch.tensor([[300.0, 0.0, cx], [0.0, 300.0, cy], [0.0, 0.0, 1.0]], dtype=F64)


def test_normalize_sign_is_stable_for_rectified_stereo_and_forward_motion():
    g = torch.Generator().manual_seed(0)
    stereo = fundamental_from_pose(
        KITTI_K, KITTI_K, torch.eye(3, dtype=F64), torch.tensor([-0.54, 0.0, 0.0]).double()
    )
    angles = torch.linspace(-3.0, 3.0, 25, dtype=F64)
    t = torch.tensor([0.0, 0.0, 1.0], dtype=F64) + 0.05 * torch.randn(25, 3, generator=g, dtype=F64)
    forward = fundamental_from_pose(car_camera(), car_camera(118.0, 104.0), yaw(angles), t)
    for F in (stereo[None], forward):
        Fn = normalize_fundamental(F)
        for _ in range(20):
            noise = torch.randn(F.shape, generator=g, dtype=F64)
            noise = 1e-3 * noise / torch.linalg.matrix_norm(noise)[..., None, None]
            F_noisy = normalize_fundamental(Fn + noise)
            assert (torch.linalg.matrix_norm(F_noisy - Fn) < 5e-3).all()


def test_normalize_sign_is_continuous_while_driving_straight():
    # A car camera's heading wobbles around 0°; the normalized F must not jump between ±F across it (it does for
    # a reference with W[2, 2] != 0, such as arange(1, 10), whose sign flips near −0.04° here).
    angles = torch.linspace(-1.0, 1.0, 401, dtype=F64)
    F = normalize_fundamental(
        fundamental_from_pose(
            car_camera(), car_camera(), yaw(angles), torch.tensor([0.0, 0.0, 1.0], dtype=F64)
        )
    )
    steps = torch.linalg.matrix_norm(F[1:] - F[:-1])
    assert steps.max() < 0.05


def test_zero_baseline_is_rejected():
    F = fundamental_from_pose(
        KITTI_K,
        KITTI_K,
        torch.eye(3, dtype=F64).expand(3, 3, 3),
        torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.5, 0.0, 0.0]], dtype=F64),
    )
    assert (F[1] == 0).all()
    with pytest.raises(ValueError, match=r"batch index \[\(1,\)\].*zero baseline"):
        check_nondegenerate(F)
    with pytest.raises(ValueError, match="zero baseline"):
        normalize_fundamental(F, strict=True)
    check_nondegenerate(F[[0, 2]])
    assert torch.isfinite(normalize_fundamental(F)).all()  # non-strict: no exception, F = 0 stays 0


# --------------------------------------------------------------------------------------------------------------
# Rank 2


def test_rank2_output_has_rank_2():
    params = torch.randn(16, 8, dtype=F64, generator=torch.Generator().manual_seed(0))
    s = torch.linalg.svdvals(rank2_fundamental(params))
    assert (s[:, 2] < 1e-12 * s[:, 0]).all()
    assert (s[:, 1] > 1e-6 * s[:, 0]).all()


def test_every_rank2_F_is_reachable(scene):
    F = scene_F(scene)
    c1, c2, c3 = F.unbind(-1)
    # Solve c3 = a·c1 + b·c2 by least squares, independently of the layer's parametrization.
    ab = torch.linalg.lstsq(torch.stack([c1, c2], dim=-1), c3[..., None]).solution.squeeze(-1)
    params = torch.cat([c1, c2, ab], dim=-1)
    torch.testing.assert_close(rank2_fundamental(params), F)


def test_enforce_rank2_is_the_closest_rank2_matrix(scene):
    F = scene_F(scene)
    torch.testing.assert_close(enforce_rank2(F), F)
    noisy = perturbed(F)
    s = torch.linalg.svdvals(noisy)
    F2 = enforce_rank2(noisy)
    s2 = torch.linalg.svdvals(F2)
    assert (s2[:, 2] < 1e-12).all()
    torch.testing.assert_close(s2[:, :2], s[:, :2])
    # Eckart–Young: the Frobenius distance to the best rank-2 matrix is the dropped singular value.
    torch.testing.assert_close(torch.linalg.matrix_norm(noisy - F2), s[:, 2])
