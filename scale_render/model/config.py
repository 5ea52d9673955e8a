"""The SCALE model's configuration, with every ablation of the paper (its Table 1 and appendix) as a flag."""

from __future__ import annotations

import math
from dataclasses import dataclass

from scale_render.errors import InputError

ENCODERS = ("unet", "pointnet", "global")
COLOR_MODELS = ("mlp", "fourier", "texture")
"""How points get their colour (:mod:`scale_render.model.color`)."""


@dataclass
class LossWeights:
    """λ of each term (paper: λ_d = 2e4, λ_r = 2e3, λ_n = λ_c = 0 then 0.1)."""

    chamfer: float = 2e4
    residual: float = 2e3
    normal: float = 0.0
    color: float = 0.0


@dataclass
class ScaleModelConfig:
    """Architecture of a SCALE model.

    Attributes:
        uv_res: resolution R of the UV positional map (K patches = its valid pixels).
        atlas: ``native`` or ``balanced`` UV layout.
        patch_points: M points per patch on a regular √M×√M grid (paper: 16).
        unet_width: base channel count of the UNet (official code: 32).
        feature_dim: size of the local pose feature z_k (paper: 64).
        mlp_width: width of the shared decoder MLP (paper: 256).
        articulation: residuals live in the local frames T_k (False: world offsets, ablation).
        use_uv_coords: feed u_k, the patch's UV coordinate, to the decoder (False: ablation).
        encoder: ``unet`` (paper), ``pointnet`` (ablation: a PointNet over the body points)
            or ``global`` (ablation: one pose code for the whole body, PCN-style decoder).
        predict_normals: the normal head (False: ablation "no normal prediction").
        predict_colors: predict colours at all.
        color: how (``scale_render.model.color``): ``mlp`` (the paper's head on the decoder),
            ``fourier`` (an MLP on Fourier features of the surface coordinate) or ``texture``
            (a learned texture over the UV atlas).
        color_texels: texels per patch side of the ``texture`` colour.
        color_octaves: Fourier octaves of the ``fourier`` colour.
        frame_mode: local frames as in the paper (unit edges) or the official code.
        vert_offset: ablation "Vert-Offset": M = 1, one point per pixel (use a large uv_res).
    """

    uv_res: int = 32
    atlas: str = "native"
    patch_points: int = 16
    unet_width: int = 32
    feature_dim: int = 64
    mlp_width: int = 256
    articulation: bool = True
    use_uv_coords: bool = True
    encoder: str = "unet"
    predict_normals: bool = True
    predict_colors: bool = True
    color: str = "mlp"
    color_texels: int = 4
    color_octaves: int = 10
    frame_mode: str = "paper"
    vert_offset: bool = False

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise InputError("model config", f"encoder: expected one of {', '.join(ENCODERS)}, got '{self.encoder}'")
        if self.color not in COLOR_MODELS:
            raise InputError("model config", f"color: expected one of {', '.join(COLOR_MODELS)}, got '{self.color}'")
        if not 1 <= self.color_texels <= 64:
            raise InputError(
                "model config", f"color_texels: expected 1 to 64 texels per patch side, got {self.color_texels}"
            )
        if self.vert_offset:
            self.patch_points = 1
        side = math.isqrt(self.patch_points)
        if side * side != self.patch_points:
            raise InputError(
                "model config", f"patch_points must be a square number (√M×√M grid), got {self.patch_points}"
            )
        if self.uv_res not in (16, 32, 64, 128):
            raise InputError("model config", f"uv_res: expected 16, 32, 64 or 128, got {self.uv_res}")
