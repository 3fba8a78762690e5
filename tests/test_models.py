"""Tests of EffGraspNet and the GG-CNN2 / GR-ConvNet baselines: shapes, sizes, switches, gradients."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.nn import functional as F

from effgrasp.models.baselines import GGCNN2, GRConvNet
from effgrasp.models.blocks import (
    MultiDimensionalAttention,
    ReceptiveFieldBlock,
    ResidualBlock,
    scale_channels,
    split_heads,
)
from effgrasp.models.effgrasp import EffGraspNet, count_parameters, effgrasp_lite
from effgrasp.representation import MAP_KEYS

PAPER_PARAMETERS = 4.67e6


def _assert_maps(out: dict[str, torch.Tensor], batch: int, height: int, width: int) -> None:
    assert set(out) == set(MAP_KEYS)
    for key in MAP_KEYS:
        assert out[key].shape == (batch, 1, height, width), key
        assert out[key].dtype == torch.float32
        assert torch.isfinite(out[key]).all(), key


@pytest.mark.parametrize("in_channels", [1, 3, 4])
@pytest.mark.parametrize("rfbm", [True, False])
@pytest.mark.parametrize("mdafn", [True, False])
@pytest.mark.parametrize("width", [1.0, 0.25])
def test_effgrasp_forward_shapes(in_channels: int, rfbm: bool, mdafn: bool, width: float) -> None:
    torch.manual_seed(0)
    net = EffGraspNet(in_channels=in_channels, width=width, rfbm=rfbm, mdafn=mdafn)
    _assert_maps(net(torch.randn(2, in_channels, 64, 64)), 2, 64, 64)


def test_effgrasp_non_square_input() -> None:
    net = effgrasp_lite(in_channels=4).eval()
    with torch.no_grad():
        _assert_maps(net(torch.randn(1, 4, 48, 80)), 1, 48, 80)


@pytest.mark.parametrize(
    "make_net",
    [
        lambda: EffGraspNet(in_channels=4),
        lambda: effgrasp_lite(in_channels=4),
        lambda: GRConvNet(in_channels=4),
        lambda: GGCNN2(in_channels=4),
    ],
    ids=["effgrasp", "effgrasp_lite", "grconvnet", "ggcnn2"],
)
def test_forward_at_paper_input_size(make_net) -> None:
    net = make_net().eval()
    with torch.no_grad():
        _assert_maps(net(torch.randn(1, 4, 300, 300)), 1, 300, 300)


@pytest.mark.parametrize("in_channels", [1, 3, 4])
@pytest.mark.parametrize("model", [GRConvNet, GGCNN2])
def test_baseline_forward_shapes(model: type[nn.Module], in_channels: int) -> None:
    net = model(in_channels=in_channels)
    _assert_maps(net(torch.randn(2, in_channels, 64, 96)), 2, 64, 96)


@pytest.mark.parametrize(
    "net",
    [EffGraspNet(width=0.25), GRConvNet(channel_size=8), GGCNN2(in_channels=4)],
    ids=lambda net: type(net).__name__,
)
def test_size_not_divisible_by_4_is_rejected(net: nn.Module) -> None:
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.randn(1, 4, 62, 64))


def test_effgrasp_default_has_paper_parameter_count() -> None:
    n = count_parameters(EffGraspNet())
    assert abs(n - PAPER_PARAMETERS) / PAPER_PARAMETERS < 0.03, n


def test_each_switch_lowers_parameter_count() -> None:
    full = count_parameters(EffGraspNet())
    no_rfbm = count_parameters(EffGraspNet(rfbm=False))
    no_mdafn = count_parameters(EffGraspNet(mdafn=False))
    neither = count_parameters(EffGraspNet(rfbm=False, mdafn=False))
    assert no_rfbm < full and no_mdafn < full
    # The two switches remove disjoint sets of parameters.
    assert full - neither == (full - no_rfbm) + (full - no_mdafn)
    assert count_parameters(effgrasp_lite()) < full / 8
    assert count_parameters(effgrasp_lite()) == count_parameters(EffGraspNet(width=0.25))


def _conv_params(c_in: int, c_out: int, k: int) -> int:
    return c_in * c_out * k * k + c_out


def _grconvnet_parameters_from_table(in_channels: int, c: int) -> int:
    """Independent count from the published GR-ConvNet layer table (convs with bias, BN = 2 per channel)."""
    encoder = _conv_params(in_channels, c, 9) + _conv_params(c, 2 * c, 4) + _conv_params(2 * c, 4 * c, 4)
    residuals = 5 * (2 * _conv_params(4 * c, 4 * c, 3) + 2 * 2 * 4 * c)
    decoder = _conv_params(4 * c, 2 * c, 4) + _conv_params(2 * c, c, 4) + _conv_params(c, c, 9)
    batch_norms = 2 * (c + 2 * c + 4 * c + 2 * c + c)
    heads = 4 * _conv_params(c, 1, 2)
    return encoder + residuals + decoder + batch_norms + heads


def _ggcnn2_parameters_from_table(in_channels: int) -> int:
    """Independent count from the published GG-CNN2 layer table."""
    return (
        _conv_params(in_channels, 16, 11)
        + 3 * _conv_params(16, 16, 5)
        + _conv_params(16, 32, 5)
        + _conv_params(32, 32, 5)
        + _conv_params(32, 16, 3)
        + _conv_params(16, 16, 3)
        + 4 * _conv_params(16, 1, 1)
    )


@pytest.mark.parametrize("in_channels,channel_size", [(4, 32), (1, 32), (3, 16)])
def test_grconvnet_parameter_count(in_channels: int, channel_size: int) -> None:
    net = GRConvNet(in_channels=in_channels, channel_size=channel_size)
    assert count_parameters(net) == _grconvnet_parameters_from_table(in_channels, channel_size)


def test_grconvnet_default_matches_published_size() -> None:
    assert abs(count_parameters(GRConvNet(in_channels=4)) - 1.90e6) / 1.90e6 < 0.03


@pytest.mark.parametrize("in_channels", [1, 4])
def test_ggcnn2_parameter_count(in_channels: int) -> None:
    assert count_parameters(GGCNN2(in_channels=in_channels)) == _ggcnn2_parameters_from_table(in_channels)
    if in_channels == 1:
        assert abs(count_parameters(GGCNN2(in_channels=1)) - 66e3) / 66e3 < 0.05


def test_switched_off_branches_are_identity() -> None:
    net = EffGraspNet(rfbm=False, mdafn=False)
    assert isinstance(net.rfbm, nn.Identity)
    assert isinstance(net.fusion_quarter.attention, nn.Identity)
    assert isinstance(net.fusion_half.attention, nn.Identity)
    assert not any(isinstance(m, (ReceptiveFieldBlock, MultiDimensionalAttention)) for m in net.modules())
    net = EffGraspNet()
    assert isinstance(net.rfbm, ReceptiveFieldBlock)
    assert isinstance(net.fusion_quarter.attention, MultiDimensionalAttention)
    assert isinstance(net.fusion_half.attention, MultiDimensionalAttention)
    assert isinstance(net.dropout, nn.Identity)
    assert isinstance(EffGraspNet(dropout=0.1).dropout, nn.Dropout)
    assert isinstance(GRConvNet(dropout=0.0).dropout, nn.Identity)
    assert isinstance(GRConvNet(dropout=0.2).dropout, nn.Dropout)


def test_merged_heads_equal_four_separate_head_convs() -> None:
    """The one 4-channel head conv gives what four 1-channel convs with the same weights give."""
    torch.manual_seed(0)
    for net, features in ((EffGraspNet(width=0.25), 8), (GRConvNet(channel_size=8), 8), (GGCNN2(), 16)):
        heads = net.heads
        x = torch.randn(2, heads.in_channels, 10, 10)
        out = split_heads(heads(x))
        assert heads.out_channels == 4 and heads.in_channels == features
        for i, key in enumerate(MAP_KEYS):
            expected = F.conv2d(x, heads.weight[i : i + 1], heads.bias[i : i + 1], padding=heads.padding)
            torch.testing.assert_close(out[key], expected)


def test_pixel_shuffle_inputs_are_multiples_of_4_at_any_width() -> None:
    for width in (0.1, 0.25, 0.3, 0.5, 0.75, 1.0, 1.5):
        net = EffGraspNet(width=width)
        for fusion in (net.fusion_quarter, net.fusion_half):
            assert fusion.fuse[0].out_channels % 4 == 0
            assert fusion.out_channels >= 8
    assert scale_channels(32, 0.25) == 8 and scale_channels(64, 0.3) == 16 and scale_channels(10, 0.1) == 8
    with pytest.raises(ValueError):
        scale_channels(32, 0.0)


@pytest.mark.parametrize(
    "make_net",
    [
        lambda: EffGraspNet(in_channels=4, width=0.25),
        lambda: EffGraspNet(in_channels=1, width=0.25, rfbm=False, mdafn=False),
        lambda: GRConvNet(in_channels=4, channel_size=8),
        lambda: GGCNN2(in_channels=1),
    ],
    ids=["effgrasp", "effgrasp_off", "grconvnet", "ggcnn2"],
)
def test_gradients_reach_every_parameter(make_net) -> None:
    torch.manual_seed(0)
    net = make_net()
    in_channels = next(m for m in net.modules() if isinstance(m, nn.Conv2d)).in_channels
    out = net(torch.randn(2, in_channels, 32, 32))
    # A random weighting of the maps: a plain sum can cancel through a train-mode BatchNorm.
    loss = sum((out[k] * torch.randn_like(out[k])).sum() for k in MAP_KEYS)
    loss.backward()
    for name, p in net.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


@pytest.mark.parametrize(
    "make_net",
    [lambda: EffGraspNet(width=0.25), lambda: GRConvNet(channel_size=8), lambda: GGCNN2(in_channels=4)],
    ids=["effgrasp", "grconvnet", "ggcnn2"],
)
def test_eval_mode_is_deterministic_and_per_sample(make_net) -> None:
    torch.manual_seed(0)
    net = make_net()
    net.train()
    for _ in range(2):  # move the BatchNorm running statistics away from their initial values
        net(torch.randn(4, 4, 32, 32))
    net.eval()
    x = torch.randn(3, 4, 32, 32)
    with torch.no_grad():
        first, second = net(x), net(x)
        single = net(x[1:2])
    for key in MAP_KEYS:
        assert torch.equal(first[key], second[key])
        torch.testing.assert_close(single[key], first[key][1:2], rtol=1e-4, atol=1e-5)


def test_multidimensional_attention_matches_formula() -> None:
    """F * sigmoid(conv3x3(F)) * sigmoid(FC2(ReLU(FC1(avgpool(F))))), written out with functional ops."""
    torch.manual_seed(0)
    attention = MultiDimensionalAttention(32).eval()
    x = torch.randn(2, 32, 9, 7)
    pixel = torch.sigmoid(F.conv2d(x, attention.pixel.conv.weight, attention.pixel.conv.bias, padding=1))
    pooled = x.mean(dim=(2, 3))
    fc1, fc2 = attention.channel.fc1, attention.channel.fc2
    hidden = F.relu(pooled @ fc1.weight.flatten(1).T + fc1.bias)
    channel = torch.sigmoid(hidden @ fc2.weight.flatten(1).T + fc2.bias)
    expected = x * pixel * channel[:, :, None, None]
    with torch.no_grad():
        torch.testing.assert_close(attention(x), expected)
    assert attention.channel.fc1.out_channels == 4  # 32 / 16 reduction, at least 4


def test_residual_and_rfb_blocks_reduce_to_relu_of_input_when_their_last_bn_is_zero() -> None:
    """With the last BatchNorm's scale and shift at zero, both blocks are ReLU(x + 0) (the identity path)."""
    torch.manual_seed(0)
    x = torch.randn(2, 64, 12, 12)
    residual = ResidualBlock(64).eval()
    rfb = ReceptiveFieldBlock(64).eval()
    for last_bn in (residual.body[1][1], rfb.fuse[1]):
        nn.init.zeros_(last_bn.weight)
        nn.init.zeros_(last_bn.bias)
    with torch.no_grad():
        torch.testing.assert_close(residual(x), F.relu(x))
        torch.testing.assert_close(rfb(x), F.relu(x))
        assert rfb.branches[0](x).shape == (2, 8, 12, 12)  # 64 / 8 channels per branch
        assert [b[-1][0].dilation for b in rfb.branches] == [(1, 1), (3, 3), (5, 5), (7, 7)]
