"""Outfit codes: one SCALE network for several outfits.

A multi-outfit model learns one code per outfit (``ScaleModelConfig.outfits``), either a global
vector (``vector``) or, as in POP, a small feature map over the patches (``uvmap``: a few
channels per patch). The code enters the decoder beside the local pose feature z_k as
z_k + P·c, P a shared linear map: the same function as concatenating c to the decoder's input
(the first layer's weight on c is W_z·P), yet the decoder, its folded inference path and the C
kernel see a pose feature of the usual size and need no change.

A body wears a blend of outfits: B×O weights per body mix the codes linearly, and the outfits'
texture colours (:class:`scale_render.model.color.OutfitTextures`), both by :func:`blend_outfits`.
A one-hot weight is one outfit; training gives each frame its outfit's one-hot weights.

Each outfit's code is its own parameter, so :func:`scale_render.train.train` can fit a new
outfit (``scale-render fit-outfit``) with every other tensor frozen bit for bit.
"""

from __future__ import annotations

import torch
from torch import nn

CODE_INIT_STD = 0.1
"""Spread of a fresh code's entries: small against the pose features (auto-decoder style, as in
DeepSDF and POP), yet large enough that the shared projection gets a gradient from the start."""


class OutfitCodes(nn.Module):
    """The codes of O outfits and the shared map P that adds them to the pose features.

    Args:
        num_outfits: O. kind: ``vector`` (a D-vector per outfit) or ``uvmap`` (K×D per outfit).
        code_dim: D. feature_dim: C, the size of z_k. num_patches: K (used by ``uvmap``).
    """

    def __init__(self, num_outfits: int, kind: str, code_dim: int, feature_dim: int, num_patches: int):
        super().__init__()
        self.kind = kind
        shape = (code_dim,) if kind == "vector" else (num_patches, code_dim)
        self.codes = nn.ParameterList([nn.Parameter(CODE_INIT_STD * torch.randn(shape)) for _ in range(num_outfits)])
        self.project = nn.Linear(code_dim, feature_dim, bias=False)

    @property
    def num_outfits(self) -> int:
        return len(self.codes)

    def forward(self, features: torch.Tensor, outfit_weights: torch.Tensor | None) -> torch.Tensor:
        """z_k + P·c_b: features B×K×C and outfit weights B×O (None: outfit 0) → B×K×C."""
        code = self.blended_code(outfit_weights, features.shape[0])
        return add_code(features, self.project(code.to(features)))

    def blended_code(self, outfit_weights: torch.Tensor | None, batch: int) -> torch.Tensor:
        """Each body's code: B×D (``vector``) or B×K×D (``uvmap``)."""
        if outfit_weights is None:
            return self.codes[0][None].expand(batch, *self.codes[0].shape)
        return blend_outfits(list(self.codes), outfit_weights)


def blend_outfits(values: list[torch.Tensor], outfit_weights: torch.Tensor) -> torch.Tensor:
    """Σ_o w_{b,o} · v_o: one value per outfit, each of shape S (a code, D or K×D; the colours of
    P points, P×3), and B×O weights → B×S.

    Summed term by term rather than as one product: a weight of 1 on one outfit (0 on the others)
    gives its value bit-exactly, whatever a BLAS would reorder. Every outfit takes part even at
    weight 0 (a zero gradient), as a torchrun job needs of every parameter in each backward pass.
    """
    weights = outfit_weights.to(values[0])
    blended = None
    for o, value in enumerate(values):
        term = weights[:, o].reshape(-1, *([1] * value.dim())) * value
        blended = term if blended is None else blended + term
    return blended


def add_code(features: torch.Tensor, projected: torch.Tensor) -> torch.Tensor:
    """features B×K×C plus the projected code, B×C (one for the whole body) or B×K×C (per patch)."""
    return features + (projected[:, None, :] if projected.dim() == 2 else projected)


def check_outfit_weights(outfit_weights: torch.Tensor, batch: int, num_outfits: int) -> None:
    """Refuse weights that are not B×O, or not finite and ≥ 0 (a programming error upstream:
    users' blends are checked where they are parsed, :mod:`scale_render.outfit_choice`)."""
    if outfit_weights.shape != (batch, num_outfits):
        raise ValueError(
            f"outfit weights: expected {batch}×{num_outfits} (bodies × outfits), got {tuple(outfit_weights.shape)}"
        )
    if not bool(torch.isfinite(outfit_weights).all()) or bool((outfit_weights < 0).any()):
        raise ValueError("outfit weights: expected finite weights ≥ 0")
