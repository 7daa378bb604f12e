"""Tests of geometry.pose: relative pose from F on synthetic two-view scenes with known cameras."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_geometry_epipolar import make_scene, scene_F

from geo_transfer.geometry.camera import skew
from geo_transfer.geometry.essential import essential_from_fundamental, fundamental_from_pose, recover_pose
from geo_transfer.geometry.fundamental import normalize_fundamental
from geo_transfer.geometry.pose import (
    pose_auc,
    pose_errors,
    rotation_error_deg,
    translation_error_deg,
)

F64 = torch.float64


def rotation(axis, angle_deg: float) -> torch.Tensor:
    axis = torch.nn.functional.normalize(torch.as_tensor(axis, dtype=F64), dim=-1)
    return torch.linalg.matrix_exp(skew(axis * math.radians(angle_deg)))


@pytest.mark.parametrize("large_rotation", [False, True])
def test_gt_fundamental_recovers_the_pose(large_rotation):
    s = make_scene(batch=6, n=60, large_rotation=large_rotation, seed=3)
    F = normalize_fundamental(scene_F(s)) * torch.tensor([1, -1, 1, -1, 1, 1.0], dtype=F64)[:, None, None]  # sign-free
    rot, trans = pose_errors(F, s["K1"], s["K2"], s["R"], s["t"], s["pts1"], s["pts2"])
    assert rot.max() < 1e-3 and trans.max() < 1e-3, (rot, trans)
    assert pose_auc(torch.maximum(rot, trans)) == pytest.approx([1.0, 1.0, 1.0], abs=1e-4)


def test_essential_matrix_of_the_gt_fundamental_is_t_cross_r():
    s = make_scene(batch=3, seed=5)
    E = essential_from_fundamental(scene_F(s), s["K1"], s["K2"])
    assert torch.allclose(E, skew(s["t"]) @ s["R"], atol=1e-9)


@pytest.mark.parametrize("angle", [0.5, 3.0, 12.0])
def test_a_known_rotation_perturbation_gives_its_angle(angle):
    """F of the pose (Rδ R, t): the recovered rotation differs from the GT by exactly δ's angle."""
    s = make_scene(batch=4, n=80, seed=7)
    delta = rotation([0.3, -1.0, 0.5], angle)
    F = fundamental_from_pose(s["K1"], s["K2"], delta @ s["R"], s["t"])
    rot, trans = pose_errors(F, s["K1"], s["K2"], s["R"], s["t"], s["pts1"], s["pts2"])
    assert torch.allclose(rot, torch.full_like(rot, angle), atol=1e-6), rot
    assert trans.max() < 1e-6  # the translation of the perturbed pose is the GT one


@pytest.mark.parametrize("angle", [10.0, 40.0, 60.0])
def test_a_wrong_translation_leaves_the_recovered_rotation_exact(angle):
    """F of the pose (R, δ t): the recovered rotation is the GT one however far the epipole is off, and the
    translation error is δ's angle. An F model's rotation error is its own, not a consequence of its epipoles."""
    s = make_scene(batch=4, n=80, seed=7)
    axes = torch.linalg.cross(s["t"], torch.tensor([[0.2, 1.0, -0.4]], dtype=F64).expand_as(s["t"]), dim=-1)
    t_off = torch.stack([rotation(a, angle) @ t for a, t in zip(axes, s["t"], strict=True)])
    F = fundamental_from_pose(s["K1"], s["K2"], s["R"], t_off)
    rot, trans = pose_errors(F, s["K1"], s["K2"], s["R"], s["t"], s["pts1"], s["pts2"])
    assert rot.max() < 1e-6, rot
    assert torch.allclose(trans, torch.full_like(trans, angle), atol=1e-6), trans


def test_recover_pose_matches_the_scene_and_differs_per_intrinsics():
    s = make_scene(batch=1, n=40, large_rotation=True, seed=11)
    R, t = recover_pose(scene_F(s)[0], s["K1"][0], s["K2"][0], s["pts1"][0], s["pts2"][0])
    assert np.allclose(R, s["R"][0].numpy(), atol=1e-7)
    assert np.allclose(t, (s["t"][0] / s["t"][0].norm()).numpy(), atol=1e-7)  # cheirality fixes the sign
    # The wrong K for view 2 (view 1's) gives a different, wrong pose: the intrinsics are used per view.
    R_bad, _ = recover_pose(scene_F(s)[0], s["K1"][0], s["K1"][0], s["pts1"][0], s["pts2"][0])
    assert rotation_error_deg(torch.from_numpy(R_bad), s["R"][0]) > 0.1


def test_failed_estimates_and_too_few_points_count_as_infinite_error():
    s = make_scene(batch=3, n=30, seed=2)
    F = scene_F(s)
    F[0] = float("nan")
    mask = torch.ones(3, 30, dtype=torch.bool)
    mask[1, 4:] = False  # 4 points: too few for the cheirality check
    rot, trans = pose_errors(F, s["K1"], s["K2"], s["R"], s["t"], s["pts1"], s["pts2"], mask)
    assert math.isinf(rot[0]) and math.isinf(trans[1]) and rot[2] < 1e-3
    assert recover_pose(torch.zeros(3, 3), s["K1"][0], s["K2"][0], s["pts1"][0], s["pts2"][0]) is None


def test_rotation_error_is_the_angle_even_when_tiny_and_near_180():
    R = rotation([1.0, 2.0, -0.5], 40.0)
    for a in (1e-5, 0.1, 90.0, 179.9):
        assert float(rotation_error_deg(rotation([0.2, 0.1, 1.0], a) @ R, R)) == pytest.approx(a, rel=1e-6)


def test_translation_error_is_sign_agnostic():
    t = torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    u = torch.tensor([math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0], dtype=F64)
    assert float(translation_error_deg(u, t)) == pytest.approx(30.0)
    assert float(translation_error_deg(-u, t)) == pytest.approx(30.0)
    assert float(translation_error_deg(3 * t, -t)) == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(float(translation_error_deg(torch.zeros(3, dtype=F64), t)))


def test_pose_auc_matches_a_hand_computation():
    # Errors 1, 3, 6 and a failure (inf) over 4 pairs: recall 0.25 from 1°, 0.5 from 3°, 0.75 from 6°.
    # SuperGlue's curve joins (0, 0), (1, .25), (3, .5), (6, .75) linearly, up to the last error below the
    # threshold, then stays flat at that recall to the threshold:
    #   @5:  [0.125 (0..1) + 0.75 (1..3) + 2 * 0.5 (3..5)] / 5
    #   @10: [0.125 + 0.75 + 1.875 (3..6) + 4 * 0.75 (6..10)] / 10
    at5 = (0.125 + 0.75 + 1.0) / 5
    at10 = (0.125 + 0.75 + 1.875 + 3.0) / 10
    at20 = (0.125 + 0.75 + 1.875 + 14 * 0.75) / 20
    assert pose_auc([6.0, math.inf, 1.0, 3.0]) == pytest.approx([at5, at10, at20])
    assert pose_auc([0.0, 0.0]) == [1.0, 1.0, 1.0]
    assert pose_auc([25.0, math.inf]) == [0.0, 0.0, 0.0]
    assert all(math.isnan(v) for v in pose_auc([]))
    with pytest.raises(ValueError, match="NaN"):
        pose_auc([1.0, float("nan")])
