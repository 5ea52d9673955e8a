"""VGG-free image losses for the renderer (no pretrained network can be downloaded here).

``L1`` on pixels plus a structural term. Candidates (compared by measurement, see
docs/renderer.md): multi-scale SSIM, image gradients (Sobel, kornia) and a Laplacian pyramid
L1 (kornia). The default mixes L1, MS-SSIM and the gradient term.

MS-SSIM is computed here (Wang et al. 2003: five scales, 11-tap Gaussian σ = 1.5, the standard
weights) rather than with ``kornia.losses.MS_SSIMLoss``: kornia's version filters every scale at
full resolution with 33×33 kernels, and its forward + backward on a batch of four 256² images
took 14.9 s on this CPU against 0.3–0.7 s for this separable one.
"""

from __future__ import annotations

import torch
from kornia.filters import filter2d_separable, get_gaussian_kernel1d, spatial_gradient
from kornia.geometry.transform import build_laplacian_pyramid
from torch.nn import functional as F

from smplpix.config import ImageLossWeights

MS_SSIM_WEIGHTS = (0.0448, 0.2856, 0.3001, 0.2363, 0.1333)


def ms_ssim(prediction: torch.Tensor, target: torch.Tensor, window: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Multi-scale SSIM per image (B) of images B×C×H×W in [0, 1] (H, W ≥ 16·window/…: 5 scales).

    Contrast-structure terms at the four finer scales, luminance too at the coarsest, combined
    with the standard exponents. Scales stop early for small images (weights renormalised).
    """
    kernel = get_gaussian_kernel1d(window, sigma).reshape(1, -1).to(prediction)
    c1, c2 = 0.01**2, 0.03**2
    x, y = prediction, target
    levels = max(1, min(len(MS_SSIM_WEIGHTS), 1 + int(torch.tensor(min(x.shape[-2:]) / window).log2().floor())))
    weights = torch.tensor(MS_SSIM_WEIGHTS[:levels], device=x.device)
    weights = weights / weights.sum()
    values = []
    for level in range(levels):
        c = x.shape[1]
        stats = filter2d_separable(torch.cat([x, y, x * x, y * y, x * y], 1), kernel, kernel, border_type="reflect")
        mx, my, xx, yy, xy = stats.split(c, 1)
        cs = (2 * (xy - mx * my) + c2) / (xx - mx * mx + yy - my * my + c2)
        if level == levels - 1:
            cs = cs * (2 * mx * my + c1) / (mx * mx + my * my + c1)
        values.append(cs.mean((1, 2, 3)).clamp(min=1e-6))
        x, y = F.avg_pool2d(x, 2), F.avg_pool2d(y, 2)
    return (torch.stack(values, -1) ** weights).prod(-1)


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

    def forward(self, prediction: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        w = self.weights
        terms: dict[str, torch.Tensor] = {"l1": (prediction - target).abs().mean()}
        if w.ms_ssim:
            terms["ms_ssim"] = 1 - ms_ssim(prediction, target).mean()
        if w.gradient:
            terms["gradient"] = gradient_l1(prediction, target)
        if w.laplacian:
            terms["laplacian"] = laplacian_l1(prediction, target)
        total = sum(getattr(w, name) * value for name, value in terms.items())
        return total, terms
