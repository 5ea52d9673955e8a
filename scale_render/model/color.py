"""Where a garment's print lives: the colour of SCALE's points.

The paper's colour head is a branch of the shared decoder MLP on (z_k, u_k, p). Those inputs are
smooth over the body, and so is what an MLP of them represents: a 5 cm check pattern comes out
as a mottled average. Two representations that can hold a print, both functions of the point's
*surface coordinate* s = u_k + (p − ½)/R (where in the UV atlas the point of patch k at p lies;
p spans the patch's pixel):

- ``fourier``: a small MLP on Fourier features of s (several octaves), pose-independent;
- ``texture``: a learned RGB texture over the atlas, at ``texels`` texels per patch side,
  sampled bilinearly at s.

Both give a colour to any p, so the colour survives adaptive upsampling: any density, the same
print. ``docs/learning_curves.md`` measures them against the paper's head.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F

from scale_render.model.outfits import blend_outfits


def surface_uv(
    pixel_uv: torch.Tensor, patch_index: torch.Tensor, positions: torch.Tensor, resolution: int
) -> torch.Tensor:
    """The atlas coordinate of each point: u_k + (p − ½)/R.

    Args:
        pixel_uv: K×2 patch UV coordinates u_k (pixel centres) in [0, 1]. patch_index: P long.
        positions: P×2, p inside the patch, in [0, 1]². resolution: R of the UV map.
    Returns:
        P×2 in [0, 1] (up to half a pixel beyond the atlas's edge pixels).
    """
    return pixel_uv[patch_index] + (positions.to(pixel_uv) - 0.5) / resolution


def fourier_features(coords: torch.Tensor, octaves: int) -> torch.Tensor:
    """[sin(2^l π x), cos(2^l π x)] for l < ``octaves``: P×D → P×(2·octaves·D)."""
    freqs = math.pi * 2.0 ** torch.arange(octaves, device=coords.device, dtype=coords.dtype)
    angles = (coords[..., None] * freqs).flatten(-2)  # P×(D·L)
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class ColorTexture(nn.Module):
    """A learned RGB texture over the UV atlas: colour = sigmoid(bilinear sample of logits at s).

    Args:
        resolution: T, the texture's side in texels (UV resolution × texels per patch side).
    """

    def __init__(self, resolution: int):
        super().__init__()
        self.logits = nn.Parameter(torch.zeros(1, 3, resolution, resolution))

    def forward(self, uv: torch.Tensor) -> torch.Tensor:
        """uv: P×2 atlas coordinates (x = u, y = v) → P×3 colours in [0, 1]."""
        grid = (uv.to(self.logits) * 2 - 1).view(1, 1, -1, 2)
        # align_corners=False: texel centres at (i + ½)/T, so texels per patch side tile each pixel exactly
        sampled = F.grid_sample(self.logits, grid, mode="bilinear", padding_mode="border", align_corners=False)
        return torch.sigmoid(sampled[0, :, 0].T)

    def image(self) -> torch.Tensor:
        """The texture as colours: T×T×3 in [0, 1] (row = v, column = u)."""
        return torch.sigmoid(self.logits[0]).permute(1, 2, 0)


class OutfitTextures(nn.Module):
    """One :class:`ColorTexture` per outfit of a multi-outfit model, blended per body.

    Each texture is its own parameter, so fitting a new outfit can freeze the others exactly.

    Args:
        resolution: T, each texture's side in texels. num_outfits: O.
    """

    def __init__(self, resolution: int, num_outfits: int):
        super().__init__()
        self.textures = nn.ModuleList([ColorTexture(resolution) for _ in range(num_outfits)])

    def forward(self, uv: torch.Tensor, outfit_weights: torch.Tensor) -> torch.Tensor:
        """uv: P×2 atlas coordinates, outfit_weights: B×O → B×P×3 colours in [0, 1]."""
        return blend_outfits([texture(uv) for texture in self.textures], outfit_weights)


class FourierColor(nn.Module):
    """colour = sigmoid(MLP(Fourier features of s)): pose-independent, any frequency up to 2^(L−1).

    Args:
        octaves: L. width: hidden width. layers: hidden layers.
    """

    def __init__(self, octaves: int = 10, width: int = 128, layers: int = 3):
        super().__init__()
        self.octaves = octaves
        sizes = [4 * octaves + 2] + [width] * layers
        blocks: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            blocks += [nn.Linear(a, b), nn.ReLU()]
        self.mlp = nn.Sequential(*blocks, nn.Linear(sizes[-1], 3))

    def forward(self, uv: torch.Tensor) -> torch.Tensor:
        """uv: P×2 atlas coordinates → P×3 colours in [0, 1]."""
        uv = uv.float()
        return torch.sigmoid(self.mlp(torch.cat([uv, fourier_features(uv, self.octaves)], dim=-1)))


def resample_texture(name: str, logits: torch.Tensor, shape: torch.Size) -> torch.Tensor | None:
    """A texture's logits at another resolution (``init_weights``'s ``adapt``): warm-starting a
    finer texture from a coarser one keeps the print it had learned.

    Args:
        name: the tensor's state-dict key (only ``…logits`` of 1×3×T×T are resampled).
        logits: 1×3×T×T. shape: 1×3×T'×T'.
    Returns:
        1×3×T'×T', bilinear with texel centres kept in place (as :class:`ColorTexture` samples),
        or None for any other tensor.
    """
    if not name.endswith("logits") or logits.dim() != 4 or len(shape) != 4 or logits.shape[:2] != shape[:2]:
        return None
    return F.interpolate(logits, size=tuple(shape[2:]), mode="bilinear", align_corners=False)


def build_color_model(kind: str, uv_res: int, texels: int, octaves: int, num_outfits: int = 0) -> nn.Module | None:
    """The separate colour model of a config (None for ``mlp``, the decoder's own head);
    ``num_outfits`` > 0: one texture per outfit (:class:`OutfitTextures`)."""
    if kind == "texture":
        return OutfitTextures(uv_res * texels, num_outfits) if num_outfits else ColorTexture(uv_res * texels)
    if kind == "fourier":
        return FourierColor(octaves)
    return None
