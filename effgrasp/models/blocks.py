"""Building blocks of EffGraspNet: conv layers, residual blocks, the RFB module and the attention fusion.

Every block is an ``nn.Module`` whose switched-off parts are ``nn.Identity()``, so each ``forward`` is
one straight line of calls. Shapes are written ``(B, C, H, W)``; all blocks keep H and W unless stated.
"""

from __future__ import annotations

import torch
from torch import nn


def count_parameters(model: nn.Module) -> int:
    """Number of scalar parameters of ``model``, all of them (frozen ones included; buffers such as the
    BatchNorm statistics excluded): the figure the paper's tables give and ``metrics.json`` stores as
    ``params``. The one parameter counter of the package."""
    return sum(p.numel() for p in model.parameters())


def scale_channels(channels: int, width: float, divisor: int = 8) -> int:
    """``channels * width`` rounded to the nearest multiple of ``divisor`` (at least ``divisor``).

    Multiples of 8 keep every PixelShuffle(2) input a multiple of 4 and suit vectorised conv kernels.
    """
    if width <= 0:
        raise ValueError(f"width must be positive, got {width}")
    return max(divisor, int(round(channels * width / divisor)) * divisor)


def check_divisible_by_4(x: torch.Tensor) -> None:
    """Raise ``ValueError`` unless the spatial size of ``x`` (B, C, H, W) is divisible by 4.

    Skipped while tracing (ONNX export), where the shape is fixed by the example input anyway.
    """
    if not torch.jit.is_tracing() and (x.shape[-2] % 4 or x.shape[-1] % 4):
        raise ValueError(f"input H and W must be divisible by 4, got {tuple(x.shape[-2:])}")


def split_heads(maps: torch.Tensor) -> dict[str, torch.Tensor]:
    """(B, 4, H, W) output of the merged head conv -> dict(q, cos, sin, width) of (B, 1, H, W) views.

    Four 1-output-channel convs and one 4-output-channel conv hold the same parameters and compute the
    same maps; the merged one is several times faster on the CPU (oneDNN vectorises over output
    channels), so EffGraspNet, GR-ConvNet and GG-CNN2 all store their heads that way.
    """
    return {"q": maps[:, 0:1], "cos": maps[:, 1:2], "sin": maps[:, 2:3], "width": maps[:, 3:4]}


class ConvBNReLU(nn.Sequential):
    """Conv2d (no bias) + BatchNorm2d + optional ReLU: (B, C_in, H, W) -> (B, C_out, H', W').

    ``padding`` defaults to "same" for odd kernels and stride 1: ``dilation * (k - 1) // 2`` per axis.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: int | tuple[int, int] = 3,
        dilation: int = 1,
        relu: bool = True,
    ) -> None:
        kh, kw = (kernel_size, kernel_size) if isinstance(kernel_size, int) else kernel_size
        padding = (dilation * (kh - 1) // 2, dilation * (kw - 1) // 2)
        super().__init__(
            nn.Conv2d(in_channels, out_channels, (kh, kw), padding=padding, dilation=dilation, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True) if relu else nn.Identity(),
        )


class ResidualBlock(nn.Module):
    """ResNet basic block: ReLU(x + BN(conv3x3(ReLU(BN(conv3x3(x)))))), (B, C, H, W) -> (B, C, H, W)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.body = nn.Sequential(ConvBNReLU(channels, channels), ConvBNReLU(channels, channels, relu=False))
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(x + self.body(x))


class ReceptiveFieldBlock(nn.Module):
    """Receptive field block module (RFBM), after RFBNet's RFB (Liu et al. 2018): (B, C, H, W) -> same.

    Four branches, each a 1×1 reduction to ``C // reduction`` channels, then a kernel of its own size,
    then a 3×3 convolution with its own dilation (the "eccentricity"):

    ===========  =============================  ==================
    branch       convs                          dilated 3×3 rate
    ===========  =============================  ==================
    0            1×1                            1
    1            1×1 -> 3×3                     3
    2            1×1 -> 1×7                     5
    3            1×1 -> 7×1                     7
    ===========  =============================  ==================

    The branch outputs are concatenated (4·C/reduction channels), fused by a 1×1 conv + BN back to C and
    added to the input, followed by a ReLU: ``ReLU(x + fuse(cat(branches)))``. The dilated convs have no
    ReLU (as in RFBNet).
    """

    def __init__(self, channels: int, reduction: int = 8) -> None:
        super().__init__()
        inner = max(8, channels // reduction)
        self.branches = nn.ModuleList(
            [
                nn.Sequential(ConvBNReLU(channels, inner, 1), ConvBNReLU(inner, inner, 3, 1, relu=False)),
                nn.Sequential(
                    ConvBNReLU(channels, inner, 1),
                    ConvBNReLU(inner, inner, 3),
                    ConvBNReLU(inner, inner, 3, 3, relu=False),
                ),
                nn.Sequential(
                    ConvBNReLU(channels, inner, 1),
                    ConvBNReLU(inner, inner, (1, 7)),
                    ConvBNReLU(inner, inner, 3, 5, relu=False),
                ),
                nn.Sequential(
                    ConvBNReLU(channels, inner, 1),
                    ConvBNReLU(inner, inner, (7, 1)),
                    ConvBNReLU(inner, inner, 3, 7, relu=False),
                ),
            ]
        )
        self.fuse = ConvBNReLU(4 * inner, channels, 1, relu=False)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        branches = torch.cat([branch(x) for branch in self.branches], dim=1)
        return self.relu(x + self.fuse(branches))


class PixelAttention(nn.Module):
    """Pixel-wise weights: sigmoid(conv3x3(F)), (B, C, H, W) -> (B, 1, H, W) in (0, 1)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, 1, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.conv(x))


class ChannelAttention(nn.Module):
    """Squeeze-and-excitation channel weights (Hu et al.): (B, C, H, W) -> (B, C, 1, 1) in (0, 1).

    Global average pool, FC C -> C/reduction, ReLU, FC -> C, sigmoid. The two fully connected layers are
    1×1 convolutions on the pooled (B, C, 1, 1) tensor (the same maps, and no reshape in the graph).
    """

    def __init__(self, channels: int, reduction: int = 16) -> None:
        super().__init__()
        hidden = max(4, channels // reduction)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc1 = nn.Conv2d(channels, hidden, 1)
        self.relu = nn.ReLU(inplace=True)
        self.fc2 = nn.Conv2d(hidden, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.fc2(self.relu(self.fc1(self.pool(x)))))


class MultiDimensionalAttention(nn.Module):
    """Both attention weights applied to the fused map: ``F * pixel(F) * channel(F)``, shape kept."""

    def __init__(self, channels: int, se_reduction: int = 16) -> None:
        super().__init__()
        self.pixel = PixelAttention(channels)
        self.channel = ChannelAttention(channels, se_reduction)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.pixel(x) * self.channel(x)


class AttentionFusionUp(nn.Module):
    """One MDAFN + up-sampling stage: (deep (B, C_d, h, w), skip (B, C_s, h, w)) -> (B, C_f/4, 2h, 2w).

    ``F = ConvBNReLU3x3(cat(deep, skip))`` with ``C_f`` channels (a multiple of 4), then the
    multi-dimensional attention (``nn.Identity()`` when ``attention=False``: plain concatenation + fuse
    conv), then ``PixelShuffle(2)``.
    """

    def __init__(self, deep_channels: int, skip_channels: int, fused_channels: int, attention: bool) -> None:
        super().__init__()
        if fused_channels % 4:
            raise ValueError(
                f"fused_channels must be a multiple of 4 for PixelShuffle(2), got {fused_channels}"
            )
        self.fuse = ConvBNReLU(deep_channels + skip_channels, fused_channels)
        self.attention = MultiDimensionalAttention(fused_channels) if attention else nn.Identity()
        self.upsample = nn.PixelShuffle(2)
        self.out_channels = fused_channels // 4

    def forward(self, deep: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        return self.upsample(self.attention(self.fuse(torch.cat([deep, skip], dim=1))))
