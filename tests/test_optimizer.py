"""The optimizer the module builds: ``optim.fused=null`` keeps PyTorch's default on the CPU, ``optim.fused=true``
takes the fused kernel there too, the same update as PyTorch's loop up to rounding."""

import pytest
import torch

from geo_transfer.models.module import GeoTransferModule

MODULE = dict(backbone={"name": "tiny_resnet", "pretrained": False}, encoder={}, task={"name": "rigid"})


def _optimizer(**optim) -> torch.optim.Optimizer:
    return GeoTransferModule(**MODULE, optim=optim).configure_optimizers()


@pytest.mark.parametrize("optim, fused", [
    ({}, None),                                                     # the paper's Adam on the CPU: PyTorch's loop
    ({"fused": True}, True),
    ({"_target_": "torch.optim.AdamW", "fused": True}, True),
    ({"_target_": "torch.optim.SGD", "momentum": 0.9, "fused": True}, True),
    ({"fused": False}, None),
])
def test_fused_on_the_cpu_only_when_asked(optim, fused):
    groups = _optimizer(**optim).param_groups
    assert {g.get("fused") for g in groups} == {fused}


def test_the_fused_update_is_the_default_loops_up_to_rounding():
    """50 Adam steps of the module's parameters on the same gradients, and 3 training steps through the network:
    ``optim.fused=true`` against the default loop."""
    weights, start = [], None
    for fused in (True, None):
        torch.manual_seed(0)
        model = GeoTransferModule(**MODULE, optim={"fused": fused, "lr": 1e-3})
        start = [p.detach().clone() for p in model.parameters()]
        opt = model.configure_optimizers()
        g = torch.Generator().manual_seed(1)
        for _ in range(50):
            for p in model.parameters():
                # the layout of the parameter, as autograd gives it (channels-last conv weights: the fused kernel
                # reads the gradient in the parameter's strides)
                p.grad = torch.empty_like(p).copy_(torch.randn(p.shape, generator=g))
            opt.step()
        weights.append([p.detach().clone() for p in model.parameters()])
    # each parameter moved (random gradients: a walk of ~lr a step), so a tolerance of 1e-6 compares the updates
    assert min((w - s).abs().max().item() for w, s in zip(weights[0], start, strict=True)) > 1e-3
    for a, b in zip(*weights, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    trained = []
    for fused in (True, None):
        torch.manual_seed(0)
        model = GeoTransferModule(**MODULE, optim={"fused": fused, "lr": 1e-3})
        opt = model.configure_optimizers()
        g = torch.Generator().manual_seed(2)
        for _ in range(3):
            img1, img2 = (torch.randn(2, 3, 224, 224, generator=g) for _ in range(2))
            opt.zero_grad()
            model(img1, img2).square().mean().backward()
            opt.step()
        trained.append([p.detach().clone() for p in model.parameters()])
    # Adam's step is ~lr whatever the gradient's size, so the rounding of a near-zero gradient can move a weight by a
    # fraction of lr: within a tenth of one step
    for a, b in zip(*trained, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=1e-4)
