"""Pair encoder: fusion modes, location-aware pooling, one backbone call per pair, heads."""

import pytest
import torch
import torch.nn.functional as F

from geo_transfer.geometry.fundamental import normalize_fundamental
from geo_transfer.models.backbones import create_backbone
from geo_transfer.models.encoder import FEATURES, FUSIONS, LocationAwareMaxPool, PairEncoder, fuse
from geo_transfer.models.heads import FundamentalHead, RigidHead


def test_location_aware_pool_positions_are_normalized_over_the_input_map():
    x = torch.zeros(1, 2, 4, 6)
    x[0, 0, 1, 5] = 3.0   # channel 0: maximum of the top-right 2x2 window at x=5, y=1
    x[0, 1, 3, 0] = 2.0   # channel 1: maximum of the bottom-left window at x=0, y=3
    out = LocationAwareMaxPool(2)(x)
    assert out.shape == (1, 6, 2, 3)
    values, px, py = out[:, :2], out[:, 2:4], out[:, 4:]
    torch.testing.assert_close(values, F.max_pool2d(x, 2))
    assert (px[0, 0, 0, 2].item(), py[0, 0, 0, 2].item()) == pytest.approx((5 / 5, 1 / 3))
    assert (px[0, 1, 1, 0].item(), py[0, 1, 1, 0].item()) == pytest.approx((0.0, 3 / 3))
    assert out[:, 2:].min() >= 0 and out[:, 2:].max() <= 1


def test_global_location_pool():
    x = torch.randn(3, 5, 7, 7)
    out = LocationAwareMaxPool(None)(x)
    assert out.shape == (3, 15, 1, 1)
    flat = x.flatten(2).argmax(-1)
    torch.testing.assert_close(out[:, 5:10, 0, 0], (flat % 7).float() / 6)
    torch.testing.assert_close(out[:, 10:, 0, 0], (flat // 7).float() / 6)


def test_fusion_modes():
    a, b = torch.randn(2, 4, 3, 3), torch.randn(2, 4, 3, 3)
    torch.testing.assert_close(fuse(a, b, "both"), torch.cat([a, b], 1))
    torch.testing.assert_close(fuse(a, b, "transformed"), b)
    torch.testing.assert_close(fuse(a, b, "hadamard"), a * b)
    torch.testing.assert_close(fuse(a, b, "both_hadamard")[:, 8:], a * b)
    with pytest.raises(ValueError, match="both, transformed, both_hadamard, hadamard, correlation"):
        fuse(a, b, "sum")


def test_correlation_by_its_definition():
    """Rocco et al. 2017: channel i * W + j at (y, x) is the cosine of a[:, i, j] and b[:, y, x], then ReLU and
    L2 normalization over the channels; computed here position by position."""
    a, b = torch.randn(2, 5, 3, 4), torch.randn(2, 5, 3, 4)
    want = torch.zeros(2, 12, 3, 4)
    for n in range(2):
        for i in range(3):
            for j in range(4):
                for y in range(3):
                    for x in range(4):
                        want[n, i * 4 + j, y, x] = max(0.0, float(torch.nn.functional.cosine_similarity(
                            a[n, :, i, j], b[n, :, y, x], dim=0)))
    want = want / want.norm(dim=1, keepdim=True)
    torch.testing.assert_close(fuse(a, b, "correlation"), want)
    # a map against itself: each position's strongest channel is its own
    own = fuse(a, a, "correlation").argmax(dim=1)
    torch.testing.assert_close(own, torch.arange(12).view(3, 4).expand(2, 3, 4))


@pytest.fixture(scope="module")
def backbones():
    return {n: create_backbone(n, pretrained=False) for n in ("tiny_resnet", "tiny_vit")}


@pytest.mark.parametrize("inputs", FUSIONS)
@pytest.mark.parametrize("features", FEATURES)
@pytest.mark.parametrize("name", ["tiny_resnet", "tiny_vit"])
def test_every_mode_gives_its_declared_dimension(backbones, name, inputs, features):
    bb = backbones[name]
    if features == "cls" and inputs == "correlation":
        with pytest.raises(ValueError, match="correlation compares positions of the two maps"):
            PairEncoder(bb, inputs, features)
        return
    if features == "cls" and not bb.has_cls:
        with pytest.raises(ValueError, match="encoder.features=cls needs a ViT"):
            PairEncoder(bb, inputs, features)
        return
    enc = PairEncoder(bb, inputs, features).eval()
    with torch.no_grad():
        out = enc(torch.randn(2, 3, 224, 224), torch.randn(2, 3, 224, 224))
    assert out.shape == (2, enc.out_dim)


def test_both_images_go_through_the_backbone_in_one_call(backbones):
    bb = backbones["tiny_vit"]
    calls = []
    handle = bb.register_forward_hook(lambda m, inp, out: calls.append(inp[0].shape[0]))
    try:
        PairEncoder(bb).eval()(torch.randn(3, 3, 224, 224), torch.randn(3, 3, 224, 224))
    finally:
        handle.remove()
    assert calls == [6]


def test_unknown_modes_list_the_choices(backbones):
    with pytest.raises(ValueError, match="encoder.inputs='sum' is unknown; choose one of both, transformed"):
        PairEncoder(backbones["tiny_resnet"], inputs="sum")
    with pytest.raises(ValueError, match="encoder.features='avg' is unknown; choose one of conv, spatial, gap, cls"):
        PairEncoder(backbones["tiny_resnet"], features="avg")


def test_heads():
    x = torch.randn(5, 64)
    assert RigidHead(64)(x).shape == (5, 3)
    Fm = FundamentalHead(64)(x)
    assert Fm.shape == (5, 3, 3)
    torch.testing.assert_close(torch.linalg.matrix_norm(Fm), torch.ones(5))
    assert (torch.linalg.svdvals(Fm)[:, 2] < 1e-5).all()          # rank 2
    torch.testing.assert_close(normalize_fundamental(-Fm), Fm)   # the targets' sign convention
