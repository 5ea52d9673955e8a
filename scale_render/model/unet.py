"""Pose encoders: the UNet of SCALE on the UV positional map, and the ablations' encoders."""

from __future__ import annotations

import math

import torch
from torch import nn


class PosmapUNet(nn.Module):
    """UNet: five [Conv 4×4 stride 2, BatchNorm, LeakyReLU(0.2)] down blocks, five [ReLU,
    ConvTranspose 4×4 stride 2, BatchNorm] up blocks with concatenated skips, no BatchNorm on
    the last layer (SCALE appendix). Fewer levels when R < 32 (down to 1×1 at most).

    Args:
        in_channels: 3 (the positional map). out_channels: feature size of z_k.
        width: channels of the first block; doubles per level up to 8×.
        resolution: R.
    """

    def __init__(self, in_channels: int = 3, out_channels: int = 64, width: int = 32, resolution: int = 32):
        super().__init__()
        levels = min(5, int(math.log2(resolution)))
        widths = [width * min(2**i, 8) for i in range(levels)]
        self.down = nn.ModuleList()
        previous = in_channels
        for i, w in enumerate(widths):
            layers = [nn.Conv2d(previous, w, 4, 2, 1, bias=False)]
            if i > 0:  # no normalisation on the input block, as in pix2pix-style UNets
                layers.append(nn.BatchNorm2d(w))
            layers.append(nn.LeakyReLU(0.2))
            self.down.append(nn.Sequential(*layers))
            previous = w
        self.up = nn.ModuleList()
        for i in reversed(range(levels)):
            skip = widths[i - 1] if i > 0 else 0
            out = widths[i - 1] if i > 0 else out_channels
            in_ch = previous
            layers = [nn.ReLU(), nn.ConvTranspose2d(in_ch, out, 4, 2, 1, bias=(i == 0))]
            if i > 0:
                layers.append(nn.BatchNorm2d(out))
            self.up.append(nn.Sequential(*layers))
            previous = out + skip

    def forward(self, posmap: torch.Tensor) -> torch.Tensor:
        """posmap B×3×R×R → features B×C×R×R."""
        skips = []
        x = posmap
        for block in self.down:
            x = block(x)
            skips.append(x)
        skips.pop()  # the bottleneck feeds the first up block directly
        for block in self.up:
            x = block(x)
            if skips:
                x = torch.cat([x, skips.pop()], dim=1)
        return x


class PointNetEncoder(nn.Module):
    """Ablation: per-point MLP on the body points, a max-pooled global feature concatenated back,
    a second MLP → z_k. Input B×K×3, output B×K×C."""

    def __init__(self, out_channels: int = 64, width: int = 128):
        super().__init__()
        self.local = nn.Sequential(nn.Linear(3, width), nn.ReLU(), nn.Linear(width, width), nn.ReLU())
        self.mix = nn.Sequential(nn.Linear(2 * width, width), nn.ReLU(), nn.Linear(width, out_channels))

    def forward(self, body_points: torch.Tensor) -> torch.Tensor:
        local = self.local(body_points)
        pooled = local.max(dim=1, keepdim=True).values.expand_as(local)
        return self.mix(torch.cat([local, pooled], dim=-1))


class GlobalPoseEncoder(nn.Module):
    """Ablation "global pose code": the UNet's downward half ends in one vector per body, shared
    by every patch. Input B×3×R×R, output B×C."""

    def __init__(self, out_channels: int = 64, width: int = 32, resolution: int = 32):
        super().__init__()
        levels = min(5, int(math.log2(resolution)))
        layers: list[nn.Module] = []
        previous = 3
        for i in range(levels):
            w = width * min(2**i, 8)
            layers += [nn.Conv2d(previous, w, 4, 2, 1), nn.LeakyReLU(0.2)]
            previous = w
        self.convs = nn.Sequential(*layers)
        self.head = nn.Linear(previous * (resolution >> levels) ** 2, out_channels)

    def forward(self, posmap: torch.Tensor) -> torch.Tensor:
        return self.head(self.convs(posmap).flatten(1))
