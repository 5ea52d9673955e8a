"""Classic hole filling for point splats: pull-push (Gortler et al. 1996; Grossman & Dally 1998).

Pull: a pyramid where each coarser pixel holds the weighted mean colour of its 2×2 children and
the weight min(1, sum of their weights). Push: from the coarsest level down, each pixel becomes
``w·own + (1 − w)·upsampled coarser``, so covered pixels keep their colour and holes take the
colour of the nearest coarser level that saw something. The renderer's evaluation uses it as
the strongest classical baseline.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def _sum_2x2(x: torch.Tensor) -> torch.Tensor:
    """Sum over 2×2 blocks, zero-padding odd sizes: B×C×H×W → B×C×⌈H/2⌉×⌈W/2⌉."""
    x = F.pad(x, (0, x.shape[-1] % 2, 0, x.shape[-2] % 2))
    return 4 * F.avg_pool2d(x, 2)


def pull_push(rgb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Fill the uncovered pixels of images from their covered ones.

    Args:
        rgb: B×C×H×W values (any range). mask: B×H×W bool (or B×1×H×W weights in [0, 1]).
    Returns:
        B×C×H×W, equal to ``rgb`` where the mask is 1. An image with no covered pixel becomes 0.
    """
    weight = mask.float() if mask.dim() == 4 else mask.float()[:, None]
    colours, weights = [rgb * (weight > 0)], [weight]
    while min(colours[-1].shape[-2:]) > 1:  # pull
        total = _sum_2x2(weights[-1])
        colours.append(_sum_2x2(colours[-1] * weights[-1]) / total.clamp(min=1e-12))
        weights.append(total.clamp(max=1.0))
    filled = colours[-1]
    for colour, w in zip(reversed(colours[:-1]), reversed(weights[:-1])):  # push
        up = F.interpolate(filled, scale_factor=2, mode="bilinear", align_corners=False)[..., :colour.shape[-2], :colour.shape[-1]]
        filled = w * colour + (1 - w) * up
    return filled
