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
        self.width = width
        self.shape_key = (levels, in_channels, out_channels)
        """What a narrower UNet must share with this one to be embedded in it (:func:`widen_state`)."""
        # per block, the sizes of its input's and its output's channel groups (an up block reads
        # [up-sampled, skip]): what widen_state needs to put a narrower UNet's channels in place
        self.channel_groups: list[tuple[list[int], list[int]]] = []
        self.down = nn.ModuleList()
        previous = in_channels
        for i, w in enumerate(widths):
            self.channel_groups.append(([previous], [w]))
            layers = [nn.Conv2d(previous, w, 4, 2, 1, bias=False)]
            if i > 0:  # no normalisation on the input block, as in pix2pix-style UNets
                layers.append(nn.BatchNorm2d(w))
            layers.append(nn.LeakyReLU(0.2))
            self.down.append(nn.Sequential(*layers))
            previous = w
        self.up = nn.ModuleList()
        previous_groups = [previous]
        for i in reversed(range(levels)):
            skip = widths[i - 1] if i > 0 else 0
            out = widths[i - 1] if i > 0 else out_channels
            in_ch = previous
            self.channel_groups.append((previous_groups, [out]))
            previous_groups = [out, skip]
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


def widen_state(narrow: PosmapUNet, wide: PosmapUNet) -> dict[str, torch.Tensor]:
    """A state dict for ``wide`` that computes exactly what ``narrow`` computes (Net2Net-style).

    Each of the narrow UNet's channels keeps its weights in the wide one; the wide UNet's extra
    channels keep their fresh weights, and every weight from an extra channel into a channel of
    the narrow one is zero, so the extra channels change nothing until training moves those
    weights (their gradients are not zero: the extra channels carry activations). A warm start
    can thus widen a trained encoder without losing what it learnt.

    Args:
        narrow, wide: UNets of the same levels, input and output channels; ``wide.width`` ≥
            ``narrow.width``.
    Returns:
        ``wide``'s state dict with ``narrow``'s values embedded.
    """
    if narrow.shape_key != wide.shape_key or wide.width < narrow.width:
        raise ValueError("widen_state: the UNets differ in levels or in channels in or out, or the wide is narrower")

    def channel_index(narrow_groups: list[int], wide_groups: list[int]) -> torch.Tensor:
        offsets = [sum(wide_groups[:g]) for g in range(len(wide_groups))]
        return torch.cat([offset + torch.arange(n) for offset, n in zip(offsets, narrow_groups)])

    state = {k: v.clone() for k, v in wide.state_dict().items()}
    small = narrow.state_dict()
    blocks = [*(f"down.{i}" for i in range(len(narrow.down))), *(f"up.{i}" for i in range(len(narrow.up)))]
    for block, (n_groups, w_groups) in zip(blocks, zip(narrow.channel_groups, wide.channel_groups)):
        into = channel_index(n_groups[0], w_groups[0])
        out = channel_index(n_groups[1], w_groups[1])
        for name, module in wide.get_submodule(block).named_children():
            key = f"{block}.{name}"
            if isinstance(module, nn.ConvTranspose2d):  # weight in × out × k × k
                state[f"{key}.weight"][:, out] = 0.0
                state[f"{key}.weight"][into[:, None], out[None, :]] = small[f"{key}.weight"]
            elif isinstance(module, nn.Conv2d):  # weight out × in × k × k
                state[f"{key}.weight"][out] = 0.0
                state[f"{key}.weight"][out[:, None], into[None, :]] = small[f"{key}.weight"]
            if isinstance(module, nn.Conv2d | nn.ConvTranspose2d) and module.bias is not None:
                state[f"{key}.bias"][out] = small[f"{key}.bias"]
            if isinstance(module, nn.BatchNorm2d):
                for field in ("weight", "bias", "running_mean", "running_var"):
                    state[f"{key}.{field}"][out] = small[f"{key}.{field}"]
                state[f"{key}.num_batches_tracked"] = small[f"{key}.num_batches_tracked"].clone()
    return state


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
