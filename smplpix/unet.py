"""The SMPLpix-style renderer: a UNet from an RGB-D point projection to a complete RGB image.

Input channels: RGB (3) + normalised depth (1) + coverage mask (1) + optionally the pull-push
filled RGB (3, :mod:`smplpix.fill`), so the network starts from a hole-free guess and learns
the correction; output RGB through a Sigmoid. Five levels of [Conv 3×3, BatchNorm, ReLU] × 2
with max-pool down, bilinear resize + convolution up (SMPLpix's choice, free of checkerboard
artefacts) and concatenated skips. The width and depth are configurable: SMPLpix's own is
32 → 512 channels over five levels (8.6 M parameters); a CPU-sized one is far narrower.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from smplpix.config import RendererConfig
from smplpix.fill import dilate, pull_push


def conv_block(in_channels: int, out_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, padding=1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
        nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class RendererUNet(nn.Module):
    """RGB-D projection B×C×H×W (H, W divisible by ``config.size_multiple``) → RGB B×3×H×W in [0, 1]."""

    def __init__(self, config: RendererConfig | None = None):
        super().__init__()
        self.config = config or RendererConfig()
        c = self.config
        widths = [min(c.width * 2**i, c.max_width) for i in range(c.levels)]
        self.down = nn.ModuleList()
        previous = c.in_channels * c.unshuffle**2
        for w in widths:
            self.down.append(conv_block(previous, w))
            previous = w
        self.up_convs = nn.ModuleList()
        self.up_blocks = nn.ModuleList()
        for i in reversed(range(c.levels - 1)):
            self.up_convs.append(nn.Conv2d(previous, widths[i], 3, padding=1))
            self.up_blocks.append(conv_block(2 * widths[i], widths[i]))
            previous = widths[i]
        self.out = nn.Conv2d(previous, 3 * c.unshuffle**2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.config.unshuffle > 1:
            x = F.pixel_unshuffle(x, self.config.unshuffle)
        skips = []
        for i, block in enumerate(self.down):
            if i:
                x = F.max_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        skips.pop()
        for up, block in zip(self.up_convs, self.up_blocks):
            skip = skips.pop()
            x = up(F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False))
            x = block(torch.cat([x, skip], dim=1))
        x = self.out(x)
        if self.config.unshuffle > 1:
            x = F.pixel_shuffle(x, self.config.unshuffle)
        return torch.sigmoid(x)


def network_input(
    rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor, use_mask: bool = True, prefill: bool = False
) -> torch.Tensor:
    """Pack an RGB-D projection for the network.

    Depth is normalised per image over its covered pixels to [0, 1] (near → 0, far → 1, empty 0),
    so the network sees shape, not the camera distance.

    Args:
        rgb: B×H×W×3 in [0, 1]. depth: B×H×W (0 where empty). mask: B×H×W bool.
    Returns:
        B×(4 + use_mask + 3·prefill)×H×W.
    """
    m = mask.float()
    big = torch.where(mask, depth, torch.full_like(depth, float("inf"))).flatten(1).min(1).values
    small = torch.where(mask, depth, torch.full_like(depth, float("-inf"))).flatten(1).max(1).values
    near = torch.where(torch.isfinite(big), big, torch.zeros_like(big))[:, None, None]
    far = torch.where(torch.isfinite(small), small, torch.ones_like(small))[:, None, None]
    normalised = ((depth - near) / (far - near).clamp_min(1e-6)).clamp(0, 1) * m
    colour = rgb.permute(0, 3, 1, 2)
    channels = [colour, normalised[:, None]]
    if use_mask:
        channels.append(m[:, None])
    if prefill:
        channels.append(pull_push(colour, mask))
    return torch.cat(channels, dim=1)


def silhouette(mask: torch.Tensor, radius: int) -> torch.Tensor:
    """The input coverage grown by ``radius`` pixels: B×H×W bool → B×1×H×W float in {0, 1}."""
    m = mask.float()[:, None]
    return dilate(m, 2 * radius + 1) if radius > 0 else m


def paint(
    network: RendererUNet, rgb: torch.Tensor, depth: torch.Tensor, mask: torch.Tensor, radius: int | None = None
) -> torch.Tensor:
    """Run the renderer on a projection and keep what lies near the points.

    The network fills holes; pixels farther than ``radius`` (default: 2 % of the image side)
    from every splat are background and set to 0, so the sigmoid's small residue there does
    not grey the background.

    Args:
        rgb: B×H×W×3 in [0, 1]. depth: B×H×W. mask: B×H×W bool.
    Returns:
        B×3×H×W in [0, 1].
    """
    c = network.config
    x = network_input(rgb, depth, mask, c.use_mask, c.prefill)
    parameter = next(network.parameters())
    out = network(x.to(parameter.device).contiguous(memory_format=torch.channels_last)).float()
    radius = max(1, round(0.02 * mask.shape[-1])) if radius is None else radius
    return out * silhouette(mask.to(out.device), radius)
