"""Baseline generative grasp networks from their published layer tables: GG-CNN2 and GR-ConvNet.

Both map (B, C, H, W) to dict(q, cos, sin, width) of (B, 1, H, W) maps for H, W divisible by 4, with
raw linear heads (as published), so that they drop into the same module, loss, decoder and metric as
EffGraspNet.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from effgrasp.models.blocks import check_divisible_by_4, split_heads


def _xavier_init(model: nn.Module) -> None:
    """Xavier-uniform conv weights (gain 1), as both reference implementations do."""
    for m in model.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.xavier_uniform_(m.weight, gain=1.0)


class GGCNN2(nn.Module):
    """GG-CNN2 (Morrison, Corke, Leitner 2019/2020): ≈66 k parameters with one (depth) input channel.

    Layer table (all convs with bias, ReLU after each, "same" padding)::

        conv 11×11 -> 16 @ H, conv 5×5 -> 16, maxpool 2
        conv 5×5 -> 16 @ H/2, conv 5×5 -> 16, maxpool 2
        conv 5×5 dilation 2 -> 32 @ H/4, conv 5×5 dilation 4 -> 32
        bilinear upsample ×2 (align_corners=True, as ``nn.UpsamplingBilinear2d``), conv 3×3 -> 16 @ H/2
        bilinear upsample ×2, conv 3×3 -> 16 @ H
        heads: 4 × conv 1×1 (16 -> 1) for q, cos 2θ, sin 2θ, width

    ``dropout`` (not in the published net, default 0 = ``nn.Identity``) acts on the head inputs.
    """

    def __init__(self, in_channels: int = 1, dropout: float = 0.0) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, 16, 11, padding=5),
            nn.ReLU(inplace=True),
            nn.Conv2d(16, 16, 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(16, 16, 5, padding=2),
            nn.ReLU(inplace=True),
            nn.Conv2d(16, 16, 5, padding=2),
            nn.ReLU(inplace=True),
            nn.MaxPool2d(2),
            nn.Conv2d(16, 32, 5, dilation=2, padding=4),
            nn.ReLU(inplace=True),
            nn.Conv2d(32, 32, 5, dilation=4, padding=8),
            nn.ReLU(inplace=True),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(32, 16, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
            nn.Conv2d(16, 16, 3, padding=1),
            nn.ReLU(inplace=True),
        )
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.heads = nn.Conv2d(16, 4, 1)  # the four 1×1 heads as one conv (see ``split_heads``)
        _xavier_init(self)

    def encoder(self) -> list[nn.Module]:
        """The encoder (``freeze=encoder``, `effgrasp.finetune`): the layers up to the dilated convs."""
        return list(self.features[:14])

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """x: (B, in_channels, H, W), H and W divisible by 4 -> dict of four (B, 1, H, W) maps."""
        check_divisible_by_4(x)
        return split_heads(self.heads(self.dropout(self.features(x))))


class GRResidualBlock(nn.Module):
    """GR-ConvNet's residual block: x + BN(conv3x3(ReLU(BN(conv3x3(x))))), convs with bias, no final ReLU."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))


class GRConvNet(nn.Module):
    """GR-ConvNet (Kumra, Joshi, Sahin 2020): ≈1.90 M parameters at ``channel_size=32`` with 4 inputs.

    Layer table (``c = channel_size``; BN + ReLU after every layer except conv6 and the heads)::

        conv 9×9 s1 p4 -> c @ H
        conv 4×4 s2 p1 -> 2c @ H/2
        conv 4×4 s2 p1 -> 4c @ H/4
        5 × residual block @ 4c
        conv-transpose 4×4 s2 p1 op1 -> 2c @ H/2 + 1
        conv-transpose 4×4 s2 p2 op1 -> c @ H + 1
        conv-transpose 9×9 s1 p4 -> c @ H + 1 (no BN / ReLU)
        heads: 4 × conv 2×2 (c -> 1) -> H, for q, cos 2θ, sin 2θ, width

    The published arithmetic already returns H × W for H, W divisible by 4 (300 -> 75 -> 151 -> 301 ->
    300), so no padding or cropping is needed. ``dropout`` > 0 puts ``nn.Dropout(p)`` before the heads
    (the published ``dropout=True, prob=p``, except that the published net draws one mask per head and
    this one a single mask shared by the four heads, which run as one conv).
    """

    def __init__(self, in_channels: int = 4, channel_size: int = 32, dropout: float = 0.0) -> None:
        super().__init__()
        c = channel_size
        self.conv1 = nn.Conv2d(in_channels, c, 9, stride=1, padding=4)
        self.bn1 = nn.BatchNorm2d(c)
        self.conv2 = nn.Conv2d(c, 2 * c, 4, stride=2, padding=1)
        self.bn2 = nn.BatchNorm2d(2 * c)
        self.conv3 = nn.Conv2d(2 * c, 4 * c, 4, stride=2, padding=1)
        self.bn3 = nn.BatchNorm2d(4 * c)
        self.residuals = nn.Sequential(*[GRResidualBlock(4 * c) for _ in range(5)])
        self.conv4 = nn.ConvTranspose2d(4 * c, 2 * c, 4, stride=2, padding=1, output_padding=1)
        self.bn4 = nn.BatchNorm2d(2 * c)
        self.conv5 = nn.ConvTranspose2d(2 * c, c, 4, stride=2, padding=2, output_padding=1)
        self.bn5 = nn.BatchNorm2d(c)
        self.conv6 = nn.ConvTranspose2d(c, c, 9, stride=1, padding=4)
        self.dropout = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.heads = nn.Conv2d(c, 4, 2)  # the four 2×2 heads as one conv (see ``split_heads``)
        _xavier_init(self)

    def encoder(self) -> list[nn.Module]:
        """The encoder (``freeze=encoder``, `effgrasp.finetune`): the three down convs and the residual blocks."""
        return [self.conv1, self.bn1, self.conv2, self.bn2, self.conv3, self.bn3, self.residuals]

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """x: (B, in_channels, H, W), H and W divisible by 4 -> dict of four (B, 1, H, W) maps."""
        check_divisible_by_4(x)
        x = F.relu(self.bn1(self.conv1(x)))
        x = F.relu(self.bn2(self.conv2(x)))
        x = F.relu(self.bn3(self.conv3(x)))
        x = self.residuals(x)
        x = F.relu(self.bn4(self.conv4(x)))
        x = F.relu(self.bn5(self.conv5(x)))
        return split_heads(self.heads(self.dropout(self.conv6(x))))
