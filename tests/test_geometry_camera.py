"""Tests of geometry.camera (projection matrices, poses) and geometry.image_transforms (resize/crop maps)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from geo_transfer.geometry.camera import (
    blender_to_opencv,
    camera_center,
    decompose_projection,
    pose_to_matrix,
    relative_pose,
    skew,
    stereo_baseline,
    stereo_relative_pose,
)
from geo_transfer.geometry.fundamental import transform_fundamental, transform_fundamental_axis_aligned
from geo_transfer.geometry.image_transforms import (
    crop_matrix,
    inverse_axis_map,
    map_points,
    points_in_crop,
    resize_crop_map,
    resize_matrix,
    transform_points,
)

F64 = torch.float64

# KITTI odometry calib.txt of sequences 00–02.
KITTI_P0 = torch.tensor(
    [[718.856, 0.0, 607.1928, 0.0], [0.0, 718.856, 185.2157, 0.0], [0.0, 0.0, 1.0, 0.0]], dtype=F64
)
KITTI_P1 = KITTI_P0.clone()
KITTI_P1[0, 3] = -386.1448


def rotations(n: int, seed: int) -> torch.Tensor:
    """``(n, 3, 3)`` uniformly random rotations from scipy (independent of the library)."""
    return torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())


def rigid(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``(..., 4, 4)`` from R ``(..., 3, 3)`` and t ``(..., 3)``."""
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype)
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


def test_skew_is_the_cross_product():
    g = torch.Generator().manual_seed(0)
    v, w = torch.randn(5, 3, generator=g, dtype=F64), torch.randn(5, 3, generator=g, dtype=F64)
    S = skew(v)
    torch.testing.assert_close((S @ w[..., None]).squeeze(-1), torch.linalg.cross(v, w))
    torch.testing.assert_close(S, -S.mT)


# A few intrinsics, one with skew and a non-square pixel.
INTRINSICS = [
    [[718.856, 0.0, 607.1928], [0.0, 718.856, 185.2157], [0.0, 0.0, 1.0]],
    [[1050.0, 0.0, 479.5], [0.0, 1050.0, 269.5], [0.0, 0.0, 1.0]],
    [[300.0, 2.5, 101.0], [0.0, 410.0, 130.0], [0.0, 0.0, 1.0]],
]


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_decompose_projection_recovers_K_R_t(dtype):
    K = torch.tensor(INTRINSICS, dtype=F64)
    R = rotations(3, seed=1)
    t = torch.tensor([[0.3, -1.0, 2.0], [5.0, 0.1, -0.2], [0.0, 0.0, 0.0]], dtype=F64)
    scale = torch.tensor([2.5, -0.01, -7.0], dtype=F64)  # P is only known up to a (possibly negative) scale
    P = scale[:, None, None] * K @ torch.cat([R, t[..., None]], dim=-1)
    K_est, R_est, t_est = decompose_projection(P.to(dtype))
    assert K_est.dtype == dtype
    tol = dict(rtol=1e-4, atol=1e-3) if dtype == torch.float32 else {}
    torch.testing.assert_close(K_est, K.to(dtype), **tol)
    torch.testing.assert_close(R_est, R.to(dtype), **tol)
    torch.testing.assert_close(t_est, t.to(dtype), **tol)
    # OpenCV's RQ decomposition as an independent reference (it leaves the overall sign of P as given).
    for b in range(3):
        K_cv, R_cv, *_ = cv2.decomposeProjectionMatrix((P[b] * scale[b].sign()).numpy())
        np.testing.assert_allclose(K_est[b].double().numpy(), K_cv / K_cv[2, 2], rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(R_est[b].double().numpy(), R_cv, atol=1e-4)


def test_decompose_kitti_projections():
    K0, R0, t0 = decompose_projection(KITTI_P0)
    K1, R1, t1 = decompose_projection(KITTI_P1)
    for K, R in ((K0, R0), (K1, R1)):
        torch.testing.assert_close(K, KITTI_P0[:, :3])
        torch.testing.assert_close(R, torch.eye(3, dtype=F64))
    torch.testing.assert_close(t0, torch.zeros(3, dtype=F64))
    torch.testing.assert_close(t1, torch.tensor([-386.1448 / 718.856, 0.0, 0.0], dtype=F64))
    assert stereo_baseline(KITTI_P0, KITTI_P1).item() == pytest.approx(0.5372, abs=1e-4)
    torch.testing.assert_close(
        camera_center(KITTI_P1), torch.tensor([0.53716, 0.0, 0.0], dtype=F64), atol=1e-5, rtol=0
    )


def test_decompose_rejects_a_camera_at_infinity():
    P = KITTI_P0.clone()
    P[2, 2] = 0.0
    with pytest.raises(ValueError, match="invertible"):
        decompose_projection(P)


def test_camera_center_is_the_null_vector():
    K = torch.tensor(INTRINSICS, dtype=F64)
    R = rotations(3, seed=2)
    C = torch.tensor([[1.0, 2.0, 3.0], [-4.0, 0.5, 0.0], [0.0, 0.0, -9.0]], dtype=F64)
    P = K @ torch.cat([R, -(R @ C[..., None])], dim=-1)
    torch.testing.assert_close(camera_center(P), C)
    torch.testing.assert_close(stereo_baseline(P[0], P[1]), torch.linalg.vector_norm(C[0] - C[1]))


def test_pose_to_matrix():
    P34 = torch.arange(24, dtype=F64).reshape(2, 3, 4)
    T = pose_to_matrix(P34)
    assert T.shape == (2, 4, 4)
    torch.testing.assert_close(T[:, :3], P34)
    torch.testing.assert_close(T[:, 3], torch.tensor([[0.0, 0.0, 0.0, 1.0]] * 2, dtype=F64))


def test_relative_pose_hand_made():
    eye = torch.eye(4, dtype=F64)
    # Camera 2 one unit to the right of camera 1, same orientation: a point at X1 is 1 unit further left in 2.
    T2 = eye.clone()
    T2[0, 3] = 1.0
    R, t = relative_pose(eye, T2)
    torch.testing.assert_close(R, torch.eye(3, dtype=F64))
    torch.testing.assert_close(t, torch.tensor([-1.0, 0.0, 0.0], dtype=F64))
    # Camera 2 at the same place, turned 90° about z: its x axis is camera 1's y axis.
    Rz = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=F64)
    R, t = relative_pose(eye, rigid(Rz, torch.zeros(3, dtype=F64)))
    torch.testing.assert_close(
        R @ torch.tensor([0.0, 1.0, 0.0], dtype=F64), torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    )
    torch.testing.assert_close(t, torch.zeros(3, dtype=F64))


def test_relative_pose_maps_points_between_cameras():
    g = torch.Generator().manual_seed(4)
    T1 = rigid(rotations(5, seed=5), torch.randn(5, 3, generator=g, dtype=F64))
    T2 = rigid(rotations(5, seed=6), torch.randn(5, 3, generator=g, dtype=F64))
    X_world = torch.cat(
        [torch.randn(5, 3, 10, generator=g, dtype=F64), torch.ones(5, 1, 10, dtype=F64)], dim=1
    )
    X1 = (torch.linalg.inv(T1) @ X_world)[:, :3]
    X2 = (torch.linalg.inv(T2) @ X_world)[:, :3]
    R, t = relative_pose(T1, T2)
    torch.testing.assert_close(R @ X1 + t[..., None], X2)


def test_blender_to_opencv_axes():
    # A Blender camera at the origin with identity rotation looks down world −z with world +y up.
    T_cv = blender_to_opencv(torch.eye(4, dtype=F64))
    X_world = torch.tensor([[0.0, 0.0, -5.0, 1.0], [0.0, 1.0, -5.0, 1.0]], dtype=F64)
    X_cam = (torch.linalg.inv(T_cv) @ X_world.T).T[:, :3]
    assert X_cam[0, 2] == 5.0  # in front: z forward
    assert X_cam[1, 1] < 0  # above: y down
    torch.testing.assert_close(blender_to_opencv(T_cv), torch.eye(4, dtype=F64))  # an involution


def sceneflow_right_of(T_left: torch.Tensor) -> torch.Tensor:
    """SceneFlow's right camera: the left one moved +1 Blender unit along its own x axis, same rotation."""
    T_right = T_left.clone()
    T_right[..., :3, 3] += T_left[..., :3, 0]
    return T_right


def test_sceneflow_stereo_relative_pose_after_conversion():
    g = torch.Generator().manual_seed(7)
    T_left = rigid(rotations(4, seed=8), 10 * torch.randn(4, 3, generator=g, dtype=F64))
    R, t = relative_pose(blender_to_opencv(T_left), blender_to_opencv(sceneflow_right_of(T_left)))
    torch.testing.assert_close(R, torch.eye(3, dtype=F64).expand(4, 3, 3))
    torch.testing.assert_close(t, torch.tensor([-1.0, 0.0, 0.0], dtype=F64).expand(4, 3))
    # A point 5 units in front of the left camera is in front of both OpenCV cameras, with the positive
    # disparity f·b/Z of a rectified pair (it appears further left in the right image).
    K = torch.tensor(INTRINSICS[1], dtype=F64)
    X_world = T_left[:, :3, 3] - 5.0 * T_left[:, :3, 2]  # Blender cameras look down their −z axis
    pixels = []
    for T in (blender_to_opencv(T_left), blender_to_opencv(sceneflow_right_of(T_left))):
        X_cam = ((X_world - T[:, :3, 3])[:, None, :] @ T[:, :3, :3]).squeeze(1)
        torch.testing.assert_close(X_cam[:, 2], torch.full((4,), 5.0, dtype=F64))
        pixels.append((X_cam @ K.T)[:, :2] / X_cam[:, 2:])
    torch.testing.assert_close(pixels[0] - pixels[1], torch.tensor([1050.0 / 5, 0.0], dtype=F64).expand(4, 2))


@pytest.mark.realdata
def test_sceneflow_sampler_poses(shared_data):
    for subset in ("FlyingThings3D", "Monkaa", "Driving"):
        path = shared_data / "flyingthings3d" / "Sampler" / subset / "camera_data.txt"
        poses = {"L": [], "R": []}
        for line in path.read_text().splitlines():
            if line[:2] in ("L ", "R "):
                poses[line[0]].append([float(v) for v in line.split()[1:]])
        T_left = blender_to_opencv(torch.tensor(poses["L"], dtype=F64).reshape(-1, 4, 4))
        T_right = blender_to_opencv(torch.tensor(poses["R"], dtype=F64).reshape(-1, 4, 4))
        assert len(T_left) == 3
        R, t = relative_pose(T_left, T_right)
        torch.testing.assert_close(R, torch.eye(3, dtype=F64).expand_as(R), atol=1e-6, rtol=0)
        torch.testing.assert_close(
            t, torch.tensor([-1.0, 0.0, 0.0], dtype=F64).expand_as(t), atol=1e-5, rtol=0
        )


@pytest.mark.realdata
def test_kitti_consecutive_poses_drive_forward(shared_data):
    rows = np.loadtxt(shared_data / "kitti_odometry" / "poses" / "01.txt", max_rows=21)
    T = pose_to_matrix(torch.from_numpy(rows).reshape(-1, 3, 4))
    R, t = relative_pose(T[:-1], T[1:])
    # The car moves forward (+z of camera 0), so the previous camera centre is behind the next one: t_z < 0.
    assert (t[:, 2] < 0).all()
    assert (t[:, 2].abs() > 5 * t[:, :2].abs().max(dim=-1).values).all()
    # The poses are printed with 10 significant digits, hence the tolerance.
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(20, dtype=F64), atol=1e-6, rtol=0)


# --------------------------------------------------------------------------------------------------------------
# image_transforms


def test_resize_matrix_matches_interpolate_sampling():
    # Bilinear interpolation reproduces a linear ramp exactly, so each output pixel holds the source coordinate
    # it was sampled at: the inverse of the resize map.
    W, H, W2, H2 = 40, 30, 64, 17
    xs, ys = torch.meshgrid(torch.arange(W, dtype=F64), torch.arange(H, dtype=F64), indexing="xy")
    ramps = torch.stack([xs, ys])[None]
    out = torch.nn.functional.interpolate(ramps, size=(H2, W2), mode="bilinear", align_corners=False)[0]
    x2, y2 = torch.meshgrid(torch.arange(W2, dtype=F64), torch.arange(H2, dtype=F64), indexing="xy")
    pts_out = torch.stack([x2, y2], dim=-1).reshape(-1, 2)
    sampled_at = out.permute(1, 2, 0).reshape(-1, 2)
    inverse = resize_matrix((W2, H2), (W, H), dtype=F64)
    expected = transform_points(inverse, pts_out)
    # The border is clamped by interpolate; compare where no clamping happens.
    inside = ((expected >= 0) & (expected <= torch.tensor([W - 1, H - 1], dtype=F64))).all(dim=-1)
    assert inside.float().mean() > 0.8
    torch.testing.assert_close(sampled_at[inside], expected[inside])
    torch.testing.assert_close(resize_matrix((W, H), (W2, H2), dtype=F64), torch.linalg.inv(inverse))


def test_resize_maps_pixel_edges_to_pixel_edges():
    A = resize_matrix((1241, 376), (256, 256), dtype=F64)
    edges = torch.tensor([[-0.5, -0.5], [1240.5, 375.5]], dtype=F64)
    torch.testing.assert_close(
        transform_points(A, edges), torch.tensor([[-0.5, -0.5], [255.5, 255.5]], dtype=F64)
    )


def test_crop_and_composition():
    pts = torch.tensor([[[10.0, 20.0], [0.0, 0.0]]], dtype=F64)
    C = crop_matrix(3.0, 7.0, dtype=F64)
    torch.testing.assert_close(transform_points(C, pts), pts - torch.tensor([3.0, 7.0], dtype=F64))
    S = resize_matrix((100, 50), (256, 256), dtype=F64)
    torch.testing.assert_close(transform_points(C @ S, pts), transform_points(C, transform_points(S, pts)))
    # Intrinsics follow the map: projecting with A K equals mapping the projection by A.
    K = torch.tensor(INTRINSICS[2], dtype=F64)
    X = torch.tensor([[0.5, -0.2, 3.0], [1.0, 1.0, 8.0]], dtype=F64)
    project = lambda K: (X @ K.mT)[:, :2] / X[:, 2:]  # noqa: E731
    torch.testing.assert_close(project(C @ S @ K), transform_points(C @ S, project(K)))


def test_batched_maps_dtype_and_errors():
    src = torch.tensor([[1241, 376], [960, 540]])
    A = resize_matrix(src, (256, 256))
    assert A.shape == (2, 3, 3) and A.dtype == torch.get_default_dtype()
    torch.testing.assert_close(A[1], resize_matrix((960, 540), (256, 256)))
    C = crop_matrix(torch.tensor([0.0, 16.0], dtype=F64), 4.0)
    assert C.shape == (2, 3, 3) and C.dtype == F64
    pts = torch.rand(2, 5, 2, dtype=F64)
    assert transform_points(C @ A.double(), pts).shape == (2, 5, 2)
    with pytest.raises(ValueError, match="positive"):
        resize_matrix((0, 10), (256, 256))
    with pytest.raises(ValueError, match=r"\(W, H\)"):
        resize_matrix((10, 10, 3), (256, 256))


def test_stereo_relative_pose_maps_points_between_the_cameras():
    # Two world-to-camera cameras X_i = R_i X + t_i: the relative pose must map camera-1 points to camera-2 points.
    R1, R2 = Rotation.random(2, random_state=3).as_matrix()
    t1, t2 = np.array([0.3, -0.1, 2.0]), np.array([-0.5, 0.2, 1.0])
    X = np.random.default_rng(0).normal(size=(10, 3))
    R, t = stereo_relative_pose((None, R1, t1), (None, R2, t2))
    np.testing.assert_allclose((X @ R1.T + t1) @ R.T + t, X @ R2.T + t2, atol=1e-12)
    # KITTI's rectified rig: same rotation, camera 1 a baseline b to the right of camera 0 -> R = I, t = (-b, 0, 0)
    R, t = stereo_relative_pose((None, np.eye(3), np.zeros(3)), (None, np.eye(3), np.array([-0.54, 0.0, 0.0])))
    np.testing.assert_allclose(R, np.eye(3))
    np.testing.assert_allclose(t, [-0.54, 0.0, 0.0])


@pytest.mark.parametrize("wh", [(1241, 376), (960, 540), (256, 256)])
def test_closed_form_crop_maps_equal_the_matrix_products(wh):
    # The per-item closed forms of a data loader give the numbers of the general matrix functions.
    x0, y0 = 16, 5
    A = resize_crop_map(wh, 256, x0, y0)
    np.testing.assert_array_equal(A, (crop_matrix(x0, y0, dtype=F64) @ resize_matrix(wh, (256, 256), dtype=F64)).numpy())
    np.testing.assert_allclose(inverse_axis_map(A), np.linalg.inv(A), rtol=1e-14, atol=1e-12)
    pts = np.random.default_rng(1).uniform(0, min(wh), size=(20, 2))
    np.testing.assert_array_equal(map_points(A, pts), transform_points(torch.from_numpy(A), torch.from_numpy(pts)).numpy())
    B = resize_crop_map((640, 480), 256, x0, y0)
    F = np.random.default_rng(2).normal(size=(3, 3))
    ref = transform_fundamental(torch.from_numpy(F), torch.from_numpy(A), torch.from_numpy(B)).numpy()
    np.testing.assert_allclose(transform_fundamental_axis_aligned(F, A, B), ref, rtol=1e-10, atol=1e-14)


def test_points_in_crop_keeps_pairs_inside_both_crops():
    pts1 = np.array([[-0.5, 0.0], [223.5, 223.5], [-0.6, 10.0], [10.0, 10.0]])
    pts2 = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [10.0, 224.0]])
    np.testing.assert_array_equal(points_in_crop(pts1, pts2, 224), [True, True, False, False])
