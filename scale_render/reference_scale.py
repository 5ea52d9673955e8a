"""The official SCALE network's computation, rebuilt layer for layer, as the baseline of ``bench scale``.

The speed targets (docs/bench.md) compare us with the official code (qianlim/SCALE, CVPR 2021) on this
CPU. That code cannot be fetched here and its speed depends on the machine of the day, so the
benchmark times this reconstruction of the same layers in the same run as ours:

* the pose UNet at base width 32 (the official CLI value): five down blocks [LeakyReLU(0.2),
  Conv 4×4/2, BatchNorm without affine] and five up blocks [ReLU, ConvTranspose 4×4/2,
  conditional BatchNorm (a BatchNorm scaled and shifted by 1×1 Conv1d maps of a 256-d code)],
  skips concatenated, 64 output channels; about 4.5 M parameters;
* the shape decoder as ``Conv1d(kernel 1)`` layers over all R² pixels × M points (16,384 at
  32², M = 16): four [Conv1d, BatchNorm1d, Softplus] layers from the 68-d input, the input
  concatenated into the fifth, then two heads (residual, normal) of two such layers and a Conv1d
  to 3; about 0.57 M parameters;
* its input built the official way: each pixel's feature and (u, v) repeated for its M points.

Nothing here is used outside the benchmark.
"""

from __future__ import annotations

import torch
from torch import nn


class _ConditionalNorm(nn.Module):
    def __init__(self, code: int, channels: int):
        super().__init__()
        self.gamma, self.beta = nn.Conv1d(code, channels, 1), nn.Conv1d(code, channels, 1)
        self.norm = nn.BatchNorm2d(channels, affine=False)

    def forward(self, x: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        return self.gamma(code[..., None])[..., None] * self.norm(x) + self.beta(code[..., None])[..., None]


class ReferenceUNet(nn.Module):
    """The official UnetCond5DS at base width ``width`` (32² input, 64 output channels)."""

    def __init__(self, width: int = 32, out_channels: int = 64, code: int = 256):
        super().__init__()
        w = [width, 2 * width, 4 * width, 8 * width, 8 * width]
        ins = [3] + w[:4]
        self.down = nn.ModuleList(nn.Conv2d(i, o, 4, 2, 1, bias=False) for i, o in zip(ins, w))
        self.down_norm = nn.ModuleList(
            [nn.Identity()] + [nn.BatchNorm2d(c, affine=False) for c in w[1:4]] + [nn.Identity()]
        )
        up_in = [w[4], 2 * w[3], 2 * w[2], 2 * w[1], 2 * w[0]]
        up_out = [w[3], w[2], w[1], w[0], out_channels]
        self.up = nn.ModuleList(
            nn.ConvTranspose2d(i, o, 4, 2, 1, bias=(k == 4)) for k, (i, o) in enumerate(zip(up_in, up_out))
        )
        self.up_norm = nn.ModuleList(_ConditionalNorm(code, c) for c in up_out[:4])

    def forward(self, posmap: torch.Tensor, code: torch.Tensor) -> torch.Tensor:
        skips, x = [], posmap
        for k, (conv, norm) in enumerate(zip(self.down, self.down_norm)):
            x = norm(conv(x if k == 0 else nn.functional.leaky_relu(x, 0.2)))
            skips.append(x)
        skips.pop()
        for k, conv in enumerate(self.up):
            x = conv(torch.relu(x))
            if k < 4:
                x = torch.cat([self.up_norm[k](x, code), skips.pop()], dim=1)
        return x


class ReferenceShapeDecoder(nn.Module):
    """The official ShapeDecoder: Conv1d(1) layers, skip of the input into layer 5, two heads."""

    def __init__(self, in_size: int = 68, width: int = 256):
        super().__init__()
        conv = lambda i, o: nn.Conv1d(i, o, 1)  # noqa: E731
        self.trunk = nn.ModuleList(
            [
                conv(in_size, width),
                conv(width, width),
                conv(width, width),
                conv(width, width),
                conv(width + in_size, width),
            ]
        )
        self.trunk_norm = nn.ModuleList(nn.BatchNorm1d(width) for _ in range(5))
        self.heads = nn.ModuleList(
            nn.ModuleList([conv(width, width), conv(width, width), conv(width, 3)]) for _ in range(2)
        )
        self.head_norm = nn.ModuleList(nn.ModuleList([nn.BatchNorm1d(width), nn.BatchNorm1d(width)]) for _ in range(2))
        self.act = nn.Softplus()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = x
        for k, (layer, norm) in enumerate(zip(self.trunk, self.trunk_norm)):
            h = self.act(norm(layer(torch.cat([x, h], dim=1) if k == 4 else h)))
        outputs = []
        for layers, norms in zip(self.heads, self.head_norm):
            y = h
            for layer, norm in zip(layers[:2], norms):
                y = self.act(norm(layer(y)))
            outputs.append(layers[2](y))
        return outputs[0], outputs[1]


class ReferenceScale(nn.Module):
    """UNet + decoder over every pixel of the R×R map with M points each, as the official forward."""

    def __init__(self, resolution: int = 32, points_per_patch: int = 16, unet_width: int = 32):
        super().__init__()
        self.resolution, self.points_per_patch = resolution, points_per_patch
        self.unet = ReferenceUNet(unet_width)
        self.decoder = ReferenceShapeDecoder()
        self.register_buffer("code", torch.zeros(1, 256))

    def forward(self, posmap: torch.Tensor, uv: torch.Tensor, pq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """posmap B×3×R×R; uv B×R²×M×2 and pq B×R²×M×2 → residuals, normals B×3×R²·M."""
        batch, m = posmap.shape[0], self.points_per_patch
        features = self.unet(posmap, self.code.expand(batch, -1))
        channels = features.shape[1]
        features = (
            features.view(batch, channels, -1).expand(m, -1, -1, -1).permute(1, 2, 3, 0).reshape(batch, channels, -1)
        )
        uv = uv.reshape(batch, -1, 2).transpose(1, 2)
        pq = pq.reshape(batch, -1, 2).transpose(1, 2)
        return self.decoder(torch.cat([features, uv, pq], dim=1))

    def example_inputs(self, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        r, m = self.resolution, self.points_per_patch
        return (
            torch.randn(batch, 3, r, r),
            torch.rand(batch, r * r, 1, 2).expand(-1, -1, m, -1),
            torch.rand(batch, r * r, m, 2),
        )
