"""The F head's parametrizations: the normalized frame, the orthonormal rank-2 form, which GT F's each can reach,
and where the initial epipoles lie (docs/f_learning.md)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from geo_transfer.data.pairs.fmatrix_dataset import PairRecord, crop_fundamental, pair_maps
from geo_transfer.data.planar.planar_scenes import PlanarSceneConfig, sample_scene, scene_rng
from geo_transfer.errors import ConfigError
from geo_transfer.geometry.camera import skew
from geo_transfer.geometry.epipolar import epipolar_residual
from geo_transfer.geometry.essential import fundamental_from_pose
from geo_transfer.geometry.fundamental import (
    epipoles,
    hartley_matrix,
    normalize_fundamental,
    orthonormal_fundamental,
    orthonormal_parameters,
    pose_fundamental,
    rank2_fundamental,
    to_normalized_frame,
    to_pixel_frame,
)
from geo_transfer.models.heads import ORTHONORMAL_BIAS, FundamentalHead
from geo_transfer.models.losses import fundamental_loss

F64 = torch.float64
S = 224


def unsigned_distance(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """``(B,)`` min(‖A − B‖, ‖A + B‖) of unit-norm F's: F and −F are one geometry."""
    return torch.minimum((A - B).flatten(1).norm(dim=1), (A + B).flatten(1).norm(dim=1))


def test_hartley_frame_maps_the_image_to_the_unit_square_and_keeps_the_constraint():
    T = hartley_matrix(S, F64)
    corners = T @ torch.tensor([[0.0, S - 1.0], [0.0, S - 1.0], [1.0, 1.0]], dtype=F64)
    torch.testing.assert_close(corners[:2], torch.tensor([[-1 + 1 / S, 1 - 1 / S]] * 2, dtype=F64))
    g = torch.Generator().manual_seed(0)
    F = torch.randn(4, 3, 3, dtype=F64, generator=g)
    pts1, pts2 = torch.rand(4, 10, 2, dtype=F64, generator=g) * S, torch.rand(4, 10, 2, dtype=F64, generator=g) * S
    Fn = to_normalized_frame(F, S)
    to_n = lambda p: (torch.cat([p, torch.ones_like(p[..., :1])], -1) @ T.mT)[..., :2]  # noqa: E731
    torch.testing.assert_close(epipolar_residual(Fn, to_n(pts1), to_n(pts2)), epipolar_residual(F, pts1, pts2))
    torch.testing.assert_close(to_pixel_frame(Fn, S), F)


def test_orthonormal_form_is_unit_rank2_with_the_cross_products_as_epipoles():
    p = torch.randn(6, 13, dtype=F64, generator=torch.Generator().manual_seed(1))
    F = orthonormal_fundamental(p)
    torch.testing.assert_close(torch.linalg.matrix_norm(F), torch.ones(6, dtype=F64))
    assert (torch.linalg.svdvals(F)[:, 2] < 1e-12).all()
    e1 = torch.linalg.cross(p[:, 6:9], p[:, 9:12])   # v1 × v2 (the Gram–Schmidt keeps the plane of the two)
    e2 = torch.linalg.cross(p[:, 0:3], p[:, 3:6])
    torch.testing.assert_close(F @ e1[..., None], torch.zeros(6, 3, 1, dtype=F64))
    torch.testing.assert_close(e2[:, None, :] @ F, torch.zeros(6, 1, 3, dtype=F64))
    assert torch.autograd.gradcheck(orthonormal_fundamental, (p[:2].clone().requires_grad_(),))


def test_orthonormal_parameters_invert_the_form():
    g = torch.Generator().manual_seed(2)
    F = torch.randn(8, 3, 3, dtype=F64, generator=g)
    U, s, Vh = torch.linalg.svd(F)
    F2 = U @ torch.diag_embed(s * torch.tensor([1.0, 1.0, 0.0], dtype=F64)) @ Vh
    torch.testing.assert_close(orthonormal_fundamental(orthonormal_parameters(F2)),
                               F2 / torch.linalg.matrix_norm(F2)[:, None, None])


def test_authors_layer_puts_the_right_epipole_at_minus_alpha_beta():
    p = torch.randn(5, 8, dtype=F64, generator=torch.Generator().manual_seed(3))
    F = rank2_fundamental(p)
    e1 = torch.cat([-p[:, 6:8], torch.ones(5, 1, dtype=F64)], dim=1)
    torch.testing.assert_close(F @ e1[..., None], torch.zeros(5, 3, 1, dtype=F64))


def test_initial_epipoles_are_spread_for_the_orthonormal_head_and_pinned_for_the_authors():
    """A freshly initialised head over 256 feature vectors: the orthonormal head starts around forward motion (both
    epipoles at the image centre for a zero last layer) and spreads them over tens of pixels; the authors' layer
    starts with both epipoles within a few pixels of the pixel origin, the top-left corner."""
    x = torch.randn(256, 512, generator=torch.Generator().manual_seed(4)).relu()
    spread = {}
    for param, frame in (("orthonormal", "normalized"), ("authors", "pixel")):
        torch.manual_seed(0)
        with torch.no_grad():
            e1, e2 = epipoles(FundamentalHead(512, hidden=[], parametrization=param, frame=frame)(x).double())
        spread[param] = [e[:, :2] / e[:, 2:] for e in (e1, e2)]
    for e in spread["orthonormal"]:
        assert float(e.norm(dim=1).median()) > 50                      # not at the top-left pixel ...
        q10, q90 = np.percentile((e - (S - 1) / 2).norm(dim=1).numpy(), [10, 90])
        assert q90 - q10 > 40                                          # ... but spread over tens of pixels
        assert float(e.std(dim=0).min()) > 15
    for e in spread["authors"]:
        assert float(e.norm(dim=1).median()) < 3                       # pinned at the top-left pixel


def test_head_starts_at_forward_motion_and_returns_pixels_of_the_input():
    head = FundamentalHead(16, hidden=[], parametrization="orthonormal", frame="normalized", image_size=S)
    torch.nn.init.zeros_(head.mlp[-1].weight)
    F = head(torch.randn(2, 16)).double()
    e = torch.tensor([(S - 1) / 2, (S - 1) / 2, 1.0], dtype=F64)  # the centre: e1 = e2 for pure forward motion
    torch.testing.assert_close(F, normalize_fundamental(skew(e)).expand(2, 3, 3), atol=1e-5, rtol=0)  # float32 head
    assert torch.tensor(ORTHONORMAL_BIAS).shape == (13,)


def planar_gt(stage: str, n: int) -> torch.Tensor:
    """``(n, 3, 3)`` GT F of the first ``n`` planar scenes of ``stage`` under the centre crop (pixels of the crop)."""
    cfg = PlanarSceneConfig()
    out = []
    for i in range(n):
        scene = sample_scene(cfg, [(512, 512)] * 3, scene_rng(cfg.seed, stage, i), 256)
        rec = PairRecord(0, 1, scene.fundamental(), (256, 256), (256, 256))
        out.append(crop_fundamental(rec, *pair_maps(rec, 256, 16, 16)))
    return torch.stack(out).double()


def kitti_gt(root, pairing: str) -> torch.Tensor:
    """``(n, 3, 3)`` GT F of every KITTI-slice pair (sequence 01, frames 0-20) under the centre crop."""
    from geo_transfer.data.kitti.kitti_datamodule import KittiDataModule
    from geo_transfer.data.pairs.images import read_image_size

    dm = KittiDataModule(root=str(root), train_sequences=["01"], val_sequences=["01"], test_sequences=["01"],
                         frame_range=[0, 21], pairing=pairing, frame_gap=[1, 2, 4] if pairing == "sequential" else 1)
    out = []
    for p in dm.pair_pools()["train"]:
        rec = PairRecord(0, 1, p.fundamental(), read_image_size(p.file1), read_image_size(p.file2))
        out.append(crop_fundamental(rec, *pair_maps(rec, 256, 16, 16)))
    return torch.stack(out).double()


def fit_from_initial_output(F_gt: torch.Tensor) -> torch.Tensor:
    """Fit each pair's 13 head outputs, from the head's initial output, to its GT F by the task's loss terms
    (normalized frame, sign aligned; L-BFGS); the unsigned distance of the fit to the GT in that frame, ``(n,)``."""
    p = torch.tensor(ORTHONORMAL_BIAS, dtype=F64).repeat(len(F_gt), 1).requires_grad_(True)
    opt = torch.optim.LBFGS([p], lr=1, max_iter=40, line_search_fn="strong_wolfe", tolerance_grad=1e-14,
                            tolerance_change=1e-16)
    pts = torch.zeros(len(F_gt), 1, 2, dtype=F64)
    mask = torch.zeros(len(F_gt), 1, dtype=torch.bool)  # no SED term: the F terms alone

    def closure():
        opt.zero_grad()
        F = normalize_fundamental(to_pixel_frame(orthonormal_fundamental(p), S))
        loss = fundamental_loss(F, F_gt, pts, pts, mask, alpha=0.0, frame="normalized", sign="align",
                                image_size=S)["mse"]
        loss.backward()
        return loss

    for _ in range(3):
        opt.step(closure)
    with torch.no_grad():
        fit = normalize_fundamental(orthonormal_fundamental(p))
    return unsigned_distance(fit, normalize_fundamental(to_normalized_frame(F_gt, S)))


def check_reachable(F_gt: torch.Tensor, fitted: int | None = None) -> None:
    """Every F of ``F_gt`` is exactly representable, and the first ``fitted`` (all: ``None``) are reached by gradient
    descent on the loss's F terms from where the head starts (within 2e-2 of the unit-norm GT; the rest of the way
    is slow only where σ1 ≈ σ2, along the rotation of U and V that leaves F almost unchanged)."""
    Fn = to_normalized_frame(F_gt, S)
    back = normalize_fundamental(to_pixel_frame(orthonormal_fundamental(orthonormal_parameters(Fn)), S))
    assert float(unsigned_distance(back, F_gt).max()) < 1e-5
    assert float(fit_from_initial_output(F_gt[:fitted]).max()) < 2e-2


def test_every_planar_scene_f_is_reachable():
    cfg = PlanarSceneConfig()
    F_gt = torch.cat([planar_gt(stage, cfg.pool_size(stage)) for stage in ("train", "val", "test")])
    check_reachable(F_gt, fitted=16)


@pytest.mark.realdata
@pytest.mark.parametrize("pairing", ["stereo", "sequential"])
def test_every_kitti_slice_f_is_reachable(shared_data, pairing):
    F_gt = kitti_gt(shared_data / "kitti_odometry", pairing)
    assert len(F_gt) == (21 if pairing == "stereo" else 56)
    if pairing == "stereo":  # rectified: both epipoles at infinity, which the authors' layer reaches only as α → ∞
        e1, _ = epipoles(F_gt)
        assert float(e1[:, 2].abs().max()) < 1e-6
    check_reachable(F_gt, fitted=16)


def test_a_config_without_the_new_keys_builds_the_authors_layer_and_loads_its_weights(tmp_path):
    from omegaconf import OmegaConf

    from geo_transfer.models.tasks import make_task

    from conftest import compose

    task = OmegaConf.to_container(compose(["task=fmatrix", "f_head=orthonormal", "data=sample"], tmp_path).task, resolve=True)
    new = make_task(task).make_head(64)
    assert (new.parametrization, new.frame, new.mlp[-1].out_features) == ("orthonormal", "normalized", 13)
    old_cfg = {**task, "head": {k: v for k, v in task["head"].items() if k not in ("parametrization", "frame")},
               "loss": {k: v for k, v in task["loss"].items() if k not in ("frame", "sign")}}
    old = make_task(old_cfg).make_head(64)
    assert (old.parametrization, old.frame, old.mlp[-1].out_features) == ("authors", "pixel", 8)
    written = FundamentalHead(64, hidden=task["head"]["hidden"])  # a head as checkpoints before the keys hold it
    old.load_state_dict(written.state_dict())
    x = torch.randn(3, 64)
    torch.testing.assert_close(old(x), written(x))
    with pytest.raises(RuntimeError, match="size mismatch"):
        new.load_state_dict(written.state_dict())


def test_loss_frames_and_signs():
    g = torch.Generator().manual_seed(5)
    F = normalize_fundamental(rank2_fundamental(torch.randn(4, 8, dtype=F64, generator=g)))
    pts = torch.rand(4, 6, 2, dtype=F64, generator=g) * S
    mask = torch.ones(4, 6, dtype=torch.bool)
    kw = dict(image_size=S, beta=0.0)
    assert float(fundamental_loss(-F, F, pts, pts, mask, frame="normalized", sign="align", **kw)["mse"]) < 1e-20
    assert float(fundamental_loss(-F, F, pts, pts, mask, frame="pixel", sign="fixed", **kw)["mse"]) > 0.1
    # normalized frame: the squared error of the two F's mapped by T and scaled to unit norm
    P, G = (normalize_fundamental(to_normalized_frame(M, S)) for M in (0.9 * F + 0.1 * F.flip(-1), F))
    G = G * torch.where((P * G).sum((1, 2), keepdim=True) < 0, -1.0, 1.0)
    out = fundamental_loss(0.9 * F + 0.1 * F.flip(-1), F, pts, pts, mask, frame="normalized", sign="align", **kw)
    torch.testing.assert_close(out["mse"], ((P - G) ** 2).mean())
    with pytest.raises(ValueError, match="task.loss.frame='image' is unknown; choose one of normalized, pixel"):
        fundamental_loss(F, F, pts, pts, mask, frame="image", **kw)


def test_pose_form_is_the_f_of_its_pose_and_focal_lengths():
    """F_n of (R, t, f1, f2) mapped to pixels is K2⁻ᵀ [t]× R K1⁻¹ with the principal points at the image centre,
    by essential.fundamental_from_pose (an independent path: explicit K, no frame change)."""
    g = torch.Generator().manual_seed(3)
    size, focal, n = 224, 2.0, 16
    axis_angle = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.4
    R = torch.linalg.matrix_exp(skew(axis_angle))
    t = torch.randn(n, 3, generator=g, dtype=torch.float64)
    g_f = torch.randn(n, 2, generator=g, dtype=torch.float64) * 0.3
    params = torch.cat([R[..., :, 0], R[..., :, 1], t, g_f], dim=-1)
    F_px = normalize_fundamental(to_pixel_frame(pose_fundamental(params, focal), size))
    c = (size - 1) / 2  # the Hartley frame's centre, in pixels
    f_px = focal * torch.exp(g_f) * size / 2
    K = torch.zeros(n, 2, 3, 3, dtype=torch.float64)
    K[..., 0, 0] = K[..., 1, 1] = f_px
    K[..., 0, 2] = K[..., 1, 2] = c
    K[..., 2, 2] = 1
    F_ref = normalize_fundamental(fundamental_from_pose(K[:, 0], K[:, 1], R, t))
    assert unsigned_distance(F_px, F_ref).max() < 1e-9


def test_pose_head_starts_at_no_rotation_and_forward_motion():
    head = FundamentalHead(64, hidden=(32,), parametrization="pose", frame="normalized")
    with torch.no_grad():
        head.mlp[-1].weight.zero_()
    F_n = head.raw(torch.randn(4, 64))
    expected = skew(torch.tensor([0.0, 0.0, 1.0])) / 2**0.5  # [e3]x, A cancels up to scale
    assert unsigned_distance(F_n, expected.expand(4, 3, 3)).max() < 1e-6
    with pytest.raises(ConfigError, match="frame=normalized"):
        FundamentalHead(64, parametrization="pose", frame="pixel")
