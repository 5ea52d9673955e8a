"""Classic hole filling for point splats: pull-push (Gortler et al. 1996; Grossman & Dally 1998).

Pull: a pyramid where each coarser pixel holds the weighted mean colour of its 2×2 children and
the weight min(1, sum of their weights). Push: from the coarsest level down, each pixel becomes
``w·own + (1 − w)·upsampled coarser``, so covered pixels keep their colour and holes take the
colour of the nearest coarser level that saw something. The renderer's evaluation uses it as
the strongest classical baseline.
"""

from __future__ import annotations

import math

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
        up = F.interpolate(filled, scale_factor=2, mode="bilinear", align_corners=False)[
            ..., : colour.shape[-2], : colour.shape[-1]
        ]
        filled = w * colour + (1 - w) * up
    return filled


def dilate(values: torch.Tensor, side: int) -> torch.Tensor:
    """The maximum over a ``side``×``side`` square (odd side) around each pixel: B×C×H×W → B×C×H×W.

    Separable, a row pass then a column pass: the same result as one square max-pool, in 2·side
    comparisons per pixel instead of side² (at 512² with a 21-pixel square, 11× faster).
    """
    pad = side // 2
    rows = F.max_pool2d(values, (1, side), stride=1, padding=(0, pad))
    return F.max_pool2d(rows, (side, 1), stride=1, padding=(pad, 0))


def target_holes(mask: torch.Tensor, close: int | None = None) -> torch.Tensor:
    """Pixels a point splat missed inside the surface it shows: the morphological closing of
    the covered pixels (a ``close``×``close`` square) minus the covered pixels.

    A splat of a finite point sample leaves holes that hold no colour, only the background;
    a renderer must paint the surface there, so a loss should not ask it for background.

    Args:
        mask: B×H×W bool, covered pixels. close: odd window side (default 5 px at 256², 7 at
            512²: a sample's holes grow with the image).
    Returns:
        B×H×W bool, uncovered pixels enclosed by covered ones (gaps narrower than ``close``).
    """
    if close is None:
        close = 3 + 2 * max(1, math.ceil(max(mask.shape[-2:]) / 256))
    covered = mask.float()[:, None]
    dilated = dilate(covered, close)
    closed = -dilate(-dilated, close)
    return (closed[:, 0] > 0.5) & ~mask
