"""VGG-free image losses for the renderer (no pretrained network can be downloaded here).

``L1`` on pixels plus a structural term. Candidates (compared by measurement, see
docs/renderer.md): multi-scale SSIM (kornia), image gradients (Sobel, kornia) and a Laplacian
pyramid L1 (kornia). The default mixes L1, MS-SSIM and the gradient term.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from kornia.filters import spatial_gradient
from kornia.geometry.transform import build_laplacian_pyramid
from kornia.losses import MS_SSIMLoss


@dataclass
class ImageLossWeights:
    """Weights of the terms (0 switches one off)."""

    l1: float = 1.0
    ms_ssim: float = 0.5
    gradient: float = 0.5
    laplacian: float = 0.0


def gradient_l1(prediction: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 between Sobel gradients (edges and fine texture). B×3×H×W each."""
    return (spatial_gradient(prediction) - spatial_gradient(target)).abs().mean()


def laplacian_l1(prediction: torch.Tensor, target: torch.Tensor, levels: int = 4) -> torch.Tensor:
    """L1 between Laplacian pyramids, each level weighted by 2^level (coarse structure counts)."""
    a = build_laplacian_pyramid(prediction, levels)
    b = build_laplacian_pyramid(target, levels)
    return sum((2.0**i) * (x - y).abs().mean() for i, (x, y) in enumerate(zip(a, b))) / levels


class ImageLoss(torch.nn.Module):
    """Weighted sum of the terms; returns (total, dict of terms)."""

    def __init__(self, weights: ImageLossWeights | None = None):
        super().__init__()
        self.weights = weights or ImageLossWeights()
        # compensation=1 keeps the term on the scale of 1 − MS-SSIM (kornia scales it by 200 by default)
        self.ms_ssim = MS_SSIMLoss(data_range=1.0, compensation=1.0)

    def forward(self, prediction: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        w = self.weights
        terms: dict[str, torch.Tensor] = {"l1": (prediction - target).abs().mean()}
        if w.ms_ssim:
            terms["ms_ssim"] = self.ms_ssim(prediction, target)
        if w.gradient:
            terms["gradient"] = gradient_l1(prediction, target)
        if w.laplacian:
            terms["laplacian"] = laplacian_l1(prediction, target)
        total = sum(getattr(w, name) * value for name, value in terms.items())
        return total, terms
