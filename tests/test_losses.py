"""The training losses of both tasks: values derived by hand on tiny inputs, padding, float64 gradients."""

import pytest
import torch

from geo_transfer.models.losses import fundamental_loss, rigid_loss

# F of a stereo pair with the baseline along x: F = [e]_x, e = (1, 0, 0). For x1 = (x, y, 1) the epipolar line
# F x1 = (0, -1, y) and for x2 = (x', y', 1) the line F^T x2 = (0, 1, -y') both have unit normals, and the
# residual x2^T F x1 = y - y', so the squared symmetric epipolar distance is 2 (y - y')^2 (up to the 1e-8 eps).
F_STEREO = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=torch.float64)


def test_rigid_loss_by_hand():
    pred = torch.tensor([[0.5, 0.0, 2.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    target = torch.zeros(2, 3, dtype=torch.float64)
    out = rigid_loss(pred, target, alpha=2.0, delta=1.0)
    # angle errors 0.5, 0: MSE (0.25 + 0) / 2, Huber (0.5 * 0.25 + 0) / 2
    angle = 0.25 / 2 + 0.125 / 2
    # shift errors 0, 2, 0, 0: MSE 4 / 4; Huber of 2 > delta is delta * (2 - delta / 2) = 1.5, mean 1.5 / 4
    shift = 4 / 4 + 1.5 / 4
    assert out["angle"].item() == pytest.approx(angle, rel=1e-12)
    assert out["shift"].item() == pytest.approx(shift, rel=1e-12)
    assert out["loss"].item() == pytest.approx(angle + 2.0 * shift, rel=1e-12)
    assert set(out) == {"loss", "angle", "shift"}


def _f_batch():
    """Two pairs under the stereo F: pair 0 has two points (residuals -1 and 0), pair 1 one point (residual -3)
    and one padded slot."""
    pts1 = torch.tensor([[[10.0, 20.0], [3.0, 4.0]], [[0.0, 0.0], [0.0, 0.0]]], dtype=torch.float64)
    pts2 = torch.tensor([[[15.0, 21.0], [7.0, 4.0]], [[0.0, 3.0], [0.0, 0.0]]], dtype=torch.float64)
    mask = torch.tensor([[True, True], [True, False]])
    return pts1, pts2, mask


def test_fundamental_loss_by_hand():
    pts1, pts2, mask = _f_batch()
    F_pred = F_STEREO.expand(2, 3, 3).clone()
    F_true = F_pred.clone()
    F_true[0, 0, 0] += 0.5  # entry errors 0.5 and 3 among 18 entries
    F_true[1, 2, 2] -= 3.0
    out = fundamental_loss(F_pred, F_true, pts1, pts2, mask, alpha=1.0, beta=10.0, delta=1.0)
    mse = (0.5**2 + 3.0**2) / 18
    huber = (0.5 * 0.5**2 + 1.0 * (3.0 - 0.5)) / 18
    # SED 2 * 1, 2 * 0 and 2 * 9 on the three valid points, averaged over points (not per pair: that is 9.5)
    sed = (2.0 + 0.0 + 18.0) / 3
    assert out["mse"].item() == pytest.approx(mse, rel=1e-12)
    assert out["huber"].item() == pytest.approx(huber, rel=1e-12)
    assert out["sed_loss"].item() == pytest.approx(sed, rel=1e-7)
    assert out["loss"].item() == pytest.approx(mse + huber + 10.0 * sed, rel=1e-7)
    assert set(out) == {"loss", "mse", "huber", "sed_loss"}


def test_nan_padding_is_ignored():
    """Points padded with NaN (masked out) give the loss and the gradient of the unpadded input."""
    gen = torch.Generator().manual_seed(0)
    F_true = torch.randn(1, 3, 3, generator=gen, dtype=torch.float64)
    pts1 = torch.rand(1, 5, 2, generator=gen, dtype=torch.float64) * 224
    pts2 = torch.rand(1, 5, 2, generator=gen, dtype=torch.float64) * 224
    nan = torch.full((1, 3, 2), float("nan"), dtype=torch.float64)
    padded1, padded2 = torch.cat([pts1, nan], 1), torch.cat([pts2, nan], 1)
    mask = torch.tensor([[True] * 5 + [False] * 3])

    def loss_and_grad(p1, p2, m):
        F_pred = (F_true + 0.1).requires_grad_(True)
        loss = fundamental_loss(F_pred, F_true, p1, p2, m)["loss"]
        loss.backward()
        return loss.detach(), F_pred.grad

    plain_loss, plain_grad = loss_and_grad(pts1, pts2, torch.ones(1, 5, dtype=torch.bool))
    padded_loss, padded_grad = loss_and_grad(padded1, padded2, mask)
    assert torch.isfinite(plain_loss) and torch.isfinite(padded_grad).all()
    torch.testing.assert_close(padded_loss, plain_loss, rtol=1e-12, atol=0)
    torch.testing.assert_close(padded_grad, plain_grad, rtol=1e-12, atol=0)


def test_rigid_loss_gradcheck():
    gen = torch.Generator().manual_seed(1)
    # errors in both Huber regimes, none at the kink |error| = delta
    pred = torch.tensor([[0.3, -1.7, 0.2], [-0.6, 0.4, 2.5]], dtype=torch.float64, requires_grad=True)
    target = torch.rand(2, 3, generator=gen, dtype=torch.float64) * 0.1
    assert torch.autograd.gradcheck(lambda p: tuple(rigid_loss(p, target, alpha=10.0).values()), (pred,))


def test_fundamental_loss_gradcheck():
    gen = torch.Generator().manual_seed(2)
    F_true = torch.randn(2, 3, 3, generator=gen, dtype=torch.float64) * 0.3
    F_pred = (F_true + torch.randn(2, 3, 3, generator=gen, dtype=torch.float64) * 0.2).requires_grad_(True)
    pts1 = (torch.rand(2, 4, 2, generator=gen, dtype=torch.float64) * 32).requires_grad_(True)
    pts2 = (torch.rand(2, 4, 2, generator=gen, dtype=torch.float64) * 32).requires_grad_(True)
    mask = torch.tensor([[True, True, True, False], [True, False, True, True]])
    assert torch.autograd.gradcheck(
        lambda F, p1, p2: tuple(fundamental_loss(F, F_true, p1, p2, mask).values()), (F_pred, pts1, pts2))


def test_pose_terms_are_the_angle_and_the_direction_either_sign():
    from geo_transfer.geometry.camera import skew
    from geo_transfer.models.losses import pose_loss

    theta = torch.tensor([0.0, 0.1, 0.5], dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.tensor([[1.0, 2.0, 3.0]] * 3, dtype=torch.float64), dim=-1)
    R = torch.linalg.matrix_exp(skew(axis * theta[:, None]))  # rotations by theta about one axis
    identity = torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    t_true = torch.tensor([[1.0, 0.0, 0.0]] * 3, dtype=torch.float64)
    t = torch.tensor([[-2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]], dtype=torch.float64)  # 0°, 90°, 45°
    terms = pose_loss(R, t, identity, t_true)
    torch.testing.assert_close(terms["rot_loss"], (2 * (1 - torch.cos(theta))).mean())
    torch.testing.assert_close(terms["t_loss"], torch.tensor((0 + 1 + (1 - 2**-0.5)) / 3, dtype=torch.float64))


def test_pose_weights_need_the_pose_head():
    from geo_transfer.errors import ConfigError
    from geo_transfer.models.tasks import FundamentalTask

    with pytest.raises(ConfigError, match="parametrization=pose"):
        FundamentalTask(head={"parametrization": "orthonormal"}, loss={"rotation": 1.0})
    task = FundamentalTask(head={"parametrization": "pose", "frame": "normalized"},
                           loss={"rotation": 0.0, "translation": 0.0})
    assert not task.uses_pose and "rotation" not in task.loss_cfg
