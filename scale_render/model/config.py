"""The SCALE model's configuration, with every ablation of the paper (its Table 1 and appendix) as a flag."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from scale_render.errors import InputError
from smplpix.errors import RunError
from smplpix.runs.config import check_ranges

ENCODERS = ("unet", "pointnet", "global")
COLOR_MODELS = ("mlp", "fourier", "texture")
"""How points get their colour (:mod:`scale_render.model.color`)."""
OUTFIT_CODES = ("vector", "uvmap")
"""How a multi-outfit model tells its outfits apart (:mod:`scale_render.model.outfits`)."""
DEFAULT_CODE_DIMS = {"vector": 16, "uvmap": 4}
"""``code_dim`` when 0 is given: a global vector needs more channels than a per-patch map has per patch."""
RESERVED_IN_OUTFIT_NAMES = ",:"
"""Characters an outfit name may not hold: ``render --outfit A:0.5,B:0.5`` separates with them."""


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
        unet_width: base channel count of the UNet (official code: 32); ``--init-from`` a run
            with a narrower UNet embeds it, so the wider model starts as the same function.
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
        decoder_norm: ``batch`` (the paper's BatchNorm over all points of a batch) or ``frame``
            (each frame's points normalised with their own statistics, in inference too).
        outfits: the outfit names of a multi-outfit model, in code order; empty: a single-outfit
            model (no codes, the state dict of every model before outfit codes).
        outfit_code: ``vector`` (one learned vector per outfit, for the whole body) or ``uvmap``
            (POP-style: a learned feature map per outfit, ``code_dim`` channels per patch).
        code_dim: channels of an outfit's code (per patch for ``uvmap``); 0: 16 for ``vector``,
            4 for ``uvmap``.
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
    decoder_norm: str = "batch"
    outfits: list[str] = field(default_factory=list)
    outfit_code: str = "vector"
    code_dim: int = 0

    def __post_init__(self) -> None:
        if self.encoder not in ENCODERS:
            raise InputError("model config", f"encoder: expected one of {', '.join(ENCODERS)}, got '{self.encoder}'")
        if self.color not in COLOR_MODELS:
            raise InputError("model config", f"color: expected one of {', '.join(COLOR_MODELS)}, got '{self.color}'")
        if self.decoder_norm not in ("batch", "frame"):
            raise InputError("model config", f"decoder_norm: expected batch or frame, got '{self.decoder_norm}'")
        if not 1 <= self.color_texels <= 64:
            raise InputError(
                "model config", f"color_texels: expected 1 to 64 texels per patch side, got {self.color_texels}"
            )
        limits = {
            "unet_width": (1, 4096),
            "feature_dim": (1, 4096),
            "mlp_width": (1, 8192),
            "patch_points": (1, 4096),
            "color_octaves": (0, 24),
        }
        try:
            check_ranges(self, limits, "model config")
        except RunError as err:
            raise InputError(None, str(err)) from None
        if self.vert_offset:
            self.patch_points = 1
        side = math.isqrt(self.patch_points)
        if side * side != self.patch_points:
            raise InputError(
                "model config", f"patch_points must be a square number (√M×√M grid), got {self.patch_points}"
            )
        if self.uv_res not in (16, 32, 64, 128):
            raise InputError("model config", f"uv_res: expected 16, 32, 64 or 128, got {self.uv_res}")
        self._check_outfits()

    def _check_outfits(self) -> None:
        if self.outfit_code not in OUTFIT_CODES:
            raise InputError(
                "model config", f"outfit_code: expected one of {', '.join(OUTFIT_CODES)}, got '{self.outfit_code}'"
            )
        if not 0 <= self.code_dim <= 256:
            raise InputError("model config", f"code_dim: expected 0 (the default) to 256, got {self.code_dim}")
        self.code_dim = self.code_dim or DEFAULT_CODE_DIMS[self.outfit_code]
        for name in self.outfits:
            check_outfit_name(name, "model config")
        repeated = sorted({name for name in self.outfits if self.outfits.count(name) > 1})
        if repeated:
            raise InputError("model config", f"outfits: each name once, got {', '.join(repeated)} more than once")
        if self.outfits and self.color == "fourier":
            # one Fourier MLP holds one print; a texture per outfit is the multi-outfit print
            raise InputError(
                "model config", "color: 'fourier' holds one outfit's print; with outfits use 'texture' or 'mlp'"
            )

    @property
    def multi_outfit(self) -> bool:
        """Whether the model has outfit codes (``outfits`` not empty)."""
        return bool(self.outfits)


def check_outfit_name(name: str, source: str) -> None:
    """Refuse an outfit name that is empty or holds a character the blend syntax reserves."""
    if not isinstance(name, str) or not name.strip() or name != name.strip():
        raise InputError(source, f"an outfit name must be a non-empty name without surrounding spaces, got {name!r}")
    reserved = [c for c in RESERVED_IN_OUTFIT_NAMES if c in name]
    if reserved:
        raise InputError(
            source, f"outfit name '{name}' holds '{reserved[0]}' (',' and ':' separate the outfits of a blend)"
        )
