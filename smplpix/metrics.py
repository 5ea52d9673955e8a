"""Image quality: PSNR and SSIM (kornia) on whole images and inside a mask.

Masked SSIM averages kornia's SSIM map over the masked pixels; masked PSNR takes the mean
squared error over them. Images are B×3×H×W in [0, 1]; masks B×H×W bool.
"""

from __future__ import annotations

import torch
from kornia.metrics import ssim as ssim_map


def psnr(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Per-image PSNR in dB (B) for data range 1; over the masked pixels when ``mask`` is given."""
    squared = (prediction - target).pow(2).mean(dim=1)  # B×H×W
    if mask is None:
        mse = squared.flatten(1).mean(1)
    else:
        m = mask.float()
        mse = (squared * m).flatten(1).sum(1) / m.flatten(1).sum(1).clamp(min=1)
    return 10 * torch.log10(1.0 / mse.clamp(min=1e-10))


def ssim(
    prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None, window: int = 11
) -> torch.Tensor:
    """Per-image SSIM (B), Gaussian window ``window``; averaged over the masked pixels when given."""
    values = ssim_map(prediction, target, window, max_val=1.0).mean(dim=1)  # B×H×W
    if mask is None:
        return values.flatten(1).mean(1)
    m = mask.float()
    return (values * m).flatten(1).sum(1) / m.flatten(1).sum(1).clamp(min=1)
