"""EffGraspNet: the lightweight generative grasp network of Cao et al. (the paper's Method section)."""

from __future__ import annotations

import torch
from torch import nn

from effgrasp.models.blocks import (
    AttentionFusionUp,
    ConvBNReLU,
    ReceptiveFieldBlock,
    ResidualBlock,
    check_divisible_by_4,
    count_parameters,
    scale_channels,
    split_heads,
)

__all__ = ["EffGraspNet", "count_parameters", "effgrasp_lite"]

# Channel table at width 1.0 (each entry is multiplied by ``width`` and rounded to a multiple of 8).
DOWN1_CHANNELS = 32
DOWN2_CHANNELS = 64
CONV_MID_CHANNELS = 128
BOTTLENECK_CHANNELS = 256
FUSED_QUARTER_CHANNELS = 160
FUSED_HALF_CHANNELS = 96


class EffGraspNet(nn.Module):
    """Generative grasp network: (B, C, H, W) -> dict(q, cos, sin, width), each (B, 1, H, W).

    H and W must be divisible by 4 (300 works: the bottleneck runs at 75×75).

    Wiring (every conv is Conv + BatchNorm + ReLU unless stated; channels at ``width=1.0``)::

        x (C, H)          down1: 4 × conv3x3 -> 32 @ H, maxpool 2×2 -> 32 @ H/2
                          down2: 2 × conv3x3 -> 64 @ H/2 (= skip_half), maxpool -> 64 @ H/4 (= skip_quarter)
                          2 × conv3x3: 64 -> 128 -> 256 @ H/4
        bottleneck        3 × residual block (2 conv3x3 + identity) @ 256, then RFBM @ 256 (branch width
                          256/8 = 32; ``nn.Identity`` if ``rfbm=False``)
        MDAFN 0           F = conv3x3(cat(bottleneck 256, skip_quarter 64)) -> 160 @ H/4,
                          F * pixel_att(F) * channel_att(F) (SE hidden 10), PixelShuffle(2) -> 40 @ H/2
        MDAFN 1           F = conv3x3(cat(up0 40, skip_half 64)) -> 96 @ H/2, attention (SE hidden 6),
                          PixelShuffle(2) -> 24 @ H
        heads             4 × conv3x3 (24 -> 1, with bias, no BN) for q, cos 2θ, sin 2θ, width, stored
                          as one conv 24 -> 4 (``heads``; output channels in that order)

    The skips are the last feature maps of the encoder at each decoder resolution (U-Net style): the
    pooled output of down-sampling block 2 at H/4 and its pre-pool features at H/2. The channel table
    (module constants below) was chosen to land on the paper's 4.67 M parameters; ``width`` scales
    every entry (rounded to multiples of 8, so each PixelShuffle input is a multiple of 4; the two fused
    maps keep at least 32 channels, i.e. at least 8 after each PixelShuffle).

    Parameter counts with ``in_channels=4`` (4.67 M is the paper's figure; 1 or 3 inputs remove
    288 per missing channel):

    ======================================  ==========
    setting                                 parameters
    ======================================  ==========
    width 1.0, rfbm + mdafn (the default)   4 682 166
    width 1.0, rfbm off                     4 554 998
    width 1.0, mdafn off                    4 675 236
    width 1.0, rfbm + mdafn off             4 548 068
    width 0.25 (``effgrasp_lite``)            296 990
    ======================================  ==========

    Output activations: none. The heads are raw linear 3×3 convolutions, as in GR-ConvNet: the targets
    are q, width in [0, 1] and cos 2θ, sin 2θ in [-1, 1], and the Smooth L1 loss on linear outputs has
    no saturated region (a sigmoid / tanh would slow learning of the exact 0 and ±1 targets). Clamp in
    the decoder if a bounded value is needed.

    Args:
        in_channels: 1 (depth), 3 (RGB) or 4 (RGB-D as ``[d, r, g, b]``).
        width: channel multiplier; channels are rounded to multiples of 8 (0.25 gives the CPU demo net).
        rfbm: use the receptive field block module at the end of the bottleneck (else ``nn.Identity``).
        mdafn: use the pixel + channel attention in the two fusion blocks (else ``nn.Identity``: plain
            concatenation followed by the fuse conv).
        dropout: dropout probability applied to the features before the heads (0 -> ``nn.Identity``).
    """

    def __init__(
        self,
        in_channels: int = 4,
        width: float = 1.0,
        rfbm: bool = True,
        mdafn: bool = True,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        c1 = scale_channels(DOWN1_CHANNELS, width)
        c2 = scale_channels(DOWN2_CHANNELS, width)
        c_mid = scale_channels(CONV_MID_CHANNELS, width)
        c3 = scale_channels(BOTTLENECK_CHANNELS, width)
        # At least 32 fused channels, so that at least 8 channels leave each PixelShuffle.
        f4 = max(32, scale_channels(FUSED_QUARTER_CHANNELS, width))
        f2 = max(32, scale_channels(FUSED_HALF_CHANNELS, width))
        self.in_channels = in_channels

        self.down1 = nn.Sequential(
            ConvBNReLU(in_channels, c1), ConvBNReLU(c1, c1), ConvBNReLU(c1, c1), ConvBNReLU(c1, c1)
        )
        self.pool1 = nn.MaxPool2d(2)
        self.down2 = nn.Sequential(ConvBNReLU(c1, c2), ConvBNReLU(c2, c2))
        self.pool2 = nn.MaxPool2d(2)
        self.convs = nn.Sequential(ConvBNReLU(c2, c_mid), ConvBNReLU(c_mid, c3))
        self.residuals = nn.Sequential(ResidualBlock(c3), ResidualBlock(c3), ResidualBlock(c3))
        self.rfbm = ReceptiveFieldBlock(c3) if rfbm else nn.Identity()
        self.fusion_quarter = AttentionFusionUp(c3, c2, f4, attention=mdafn)
        self.fusion_half = AttentionFusionUp(self.fusion_quarter.out_channels, c2, f2, attention=mdafn)
        head_channels = self.fusion_half.out_channels
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        # The four 3×3 task heads as one conv with 4 output channels (q, cos, sin, width): the same
        # maps and parameters as four 1-channel convs, but one well-vectorised kernel instead of four
        # slow 1-output-channel ones (they were ~9 % of CPU time at 300²).
        self.heads = nn.Conv2d(head_channels, 4, 3, padding=1)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.normal_(self.heads.weight, std=1e-2)

    def encoder(self) -> list[nn.Module]:
        """The encoder (what ``freeze=encoder`` fixes, `effgrasp.finetune`): down-sampling blocks, convs,
        residual blocks and the RFBM, i.e. everything before the attention fusion decoder."""
        return [self.down1, self.down2, self.convs, self.residuals, self.rfbm]

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """x: (B, in_channels, H, W), H and W divisible by 4 -> dict of four (B, 1, H, W) maps."""
        check_divisible_by_4(x)
        skip_half = self.down2(self.pool1(self.down1(x)))
        skip_quarter = self.pool2(skip_half)
        deep = self.rfbm(self.residuals(self.convs(skip_quarter)))
        up = self.fusion_half(self.fusion_quarter(deep, skip_quarter), skip_half)
        return split_heads(self.heads(self.dropout(up)))


def effgrasp_lite(in_channels: int = 4, rfbm: bool = True, mdafn: bool = True) -> EffGraspNet:
    """EffGraspNet at ``width=0.25`` (≈0.30 M parameters with 4 inputs), sized for CPU demos."""
    return EffGraspNet(in_channels=in_channels, width=0.25, rfbm=rfbm, mdafn=mdafn)
