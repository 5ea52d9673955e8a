"""SCALE: pose features from the positional map, patches decoded as residuals in local frames.

For K patches with M points each, the clothed points are x_{k,i} = T_k r_{k,i} + t_k (paper
Eq. 3): t_k the body point, T_k its local frame, r_{k,i} the decoded residual. Everything lives
in the root-normalised frame of the posmap; :func:`body_inputs` makes the inputs from a posed body.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from scale_render.model.color import OutfitTextures, build_color_model, surface_uv
from scale_render.model.config import ScaleModelConfig
from scale_render.model.decoder import PatchDecoder, grid_pairs, patch_grid
from scale_render.model.outfits import OutfitCodes, check_outfit_weights
from scale_render.model.unet import GlobalPoseEncoder, PointNetEncoder, PosmapUNet
from scale_render.uv.posmap import (
    UVLayout,
    body_points,
    gather_pixels,
    local_frames,
    normalise_by_root,
    normalise_frames,
    posmap_image,
)


@dataclass
class BodyInputs:
    """What SCALE reads of a posed body, in the root-normalised frame.

    Attributes:
        posmap: B×3×R×R. body_points: B×K×3 (t_k). frames: B×K×3×3 (T_k, columns e1 e2 e3).
        outfit_weights: B×O, the blend of outfits each body wears (a multi-outfit model; one-hot:
            one outfit); None: outfit 0, and the only choice of a single-outfit model.
    """

    posmap: torch.Tensor
    body_points: torch.Tensor
    frames: torch.Tensor
    outfit_weights: torch.Tensor | None = None


def body_inputs(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    layout: UVLayout,
    root_rotation: torch.Tensor,
    root_position: torch.Tensor,
    frame_mode: str = "paper",
) -> BodyInputs:
    """Posmap, body points and local frames of posed bodies, root-normalised.

    Args:
        vertices: B×V×3 posed (world). faces: F×3. layout: the UV layout. root_rotation: B×3×3.
        root_position: B×3.
    """
    points = normalise_by_root(body_points(vertices, faces, layout), root_rotation, root_position)
    frames = normalise_frames(local_frames(vertices, faces, layout, mode=frame_mode), root_rotation)
    return BodyInputs(posmap_image(points, layout), points, frames)


@dataclass
class ScaleOutput:
    """Decoded patches (root-normalised frame).

    Attributes:
        points: B×K×M×3. normals: B×K×M×3 unit (None without the normal head).
        colors: B×K×M×3 in [0, 1] (None without the colour head). residuals: B×K×M×3 (local).
    """

    points: torch.Tensor
    normals: torch.Tensor | None
    colors: torch.Tensor | None
    residuals: torch.Tensor

    def flat(self) -> "ScaleOutput":
        """The same with the patch and point axes merged: B×(K·M)×3."""

        def f(x):
            return None if x is None else x.reshape(x.shape[0], -1, 3)

        return ScaleOutput(f(self.points), f(self.normals), f(self.colors), f(self.residuals))

    def float(self) -> "ScaleOutput":
        """The same fields in float32 (after a bfloat16 forward)."""

        def f(x):
            return None if x is None else x.float()

        return ScaleOutput(f(self.points), f(self.normals), f(self.colors), f(self.residuals))


class ScaleModel(nn.Module):
    """The SCALE network for one UV layout.

    Args:
        config: architecture and ablation flags. layout: the valid pixels (patches) of the UV map.
    """

    def __init__(self, config: ScaleModelConfig, layout: UVLayout):
        super().__init__()
        self.config = config
        self.register_buffer("pixel_uv", torch.tensor(layout.uv, dtype=torch.float32), persistent=False)
        self.register_buffer("grid", patch_grid(config.patch_points), persistent=False)
        self.layout = layout
        c = config
        if c.encoder == "unet":
            self.encoder = PosmapUNet(3, c.feature_dim, c.unet_width, c.uv_res)
        elif c.encoder == "pointnet":
            self.encoder = PointNetEncoder(c.feature_dim)
        else:
            self.encoder = GlobalPoseEncoder(c.feature_dim, c.unet_width, c.uv_res)
        head_colors = c.predict_colors and c.color == "mlp"
        self.decoder = PatchDecoder(
            c.feature_dim, c.mlp_width, c.use_uv_coords, c.predict_normals, head_colors, c.decoder_norm
        )
        num_outfits = len(c.outfits)
        self.color = (
            build_color_model(c.color, c.uv_res, c.color_texels, c.color_octaves, num_outfits)
            if c.predict_colors
            else None
        )
        # built last, and only with outfits: a single-outfit model draws the same initial
        # weights from its seed and has the same state dict as before outfit codes existed
        self.outfit_codes = (
            OutfitCodes(num_outfits, c.outfit_code, c.code_dim, c.feature_dim, self.num_patches)
            if num_outfits
            else None
        )
        self.fitting_outfit: int | None = None  # set by freeze_all_but_outfit

    @property
    def num_patches(self) -> int:
        return int(self.pixel_uv.shape[0])

    def encode(self, inputs: BodyInputs) -> torch.Tensor:
        """Local pose features z_k: B×K×C."""
        if self.config.encoder == "unet":
            return gather_pixels(self.encoder(inputs.posmap), self.layout)
        if self.config.encoder == "pointnet":
            return self.encoder(inputs.body_points)
        code = self.encoder(inputs.posmap)
        return code[:, None, :].expand(-1, self.num_patches, -1)

    def features(self, inputs: BodyInputs) -> torch.Tensor:
        """What the decoder reads per patch: z_k, plus the projected outfit code with outfits. B×K×C."""
        features = self.encode(inputs)
        if self.outfit_codes is None:
            if inputs.outfit_weights is not None:
                raise ValueError("outfit weights given to a single-outfit model (it has no outfit codes)")
            return features
        if inputs.outfit_weights is not None:
            check_outfit_weights(inputs.outfit_weights, features.shape[0], self.outfit_codes.num_outfits)
        return self.outfit_codes(features, inputs.outfit_weights)

    def outfit_weights(self, inputs: BodyInputs) -> torch.Tensor:
        """The B×O outfit weights of the inputs (None there: one-hot outfit 0)."""
        if inputs.outfit_weights is not None:
            return inputs.outfit_weights
        weights = inputs.posmap.new_zeros(inputs.posmap.shape[0], len(self.config.outfits))
        weights[:, 0] = 1.0
        return weights

    def outfit_parameters(self, index: int) -> dict[str, nn.Parameter]:
        """The parameters that belong to outfit ``index`` alone (its code, its texture), by state-dict name."""
        if self.outfit_codes is None:
            return {}
        own = {f"outfit_codes.codes.{index}": self.outfit_codes.codes[index]}
        if isinstance(self.color, OutfitTextures):
            own[f"color.textures.{index}.logits"] = self.color.textures[index].logits
        return own

    def start_outfit_as_mean(self, index: int) -> None:
        """Start outfit ``index`` at the mean of the others: its code the mean code, its texture
        the mean texture (of the colours, not the logits). A new outfit starts as the model's
        average garment, the point its code and print are then fitted from."""
        others = [o for o in range(len(self.config.outfits)) if o != index]
        if self.outfit_codes is None or not others:
            raise ValueError("start_outfit_as_mean: needs a multi-outfit model with another outfit")
        with torch.no_grad():
            codes = self.outfit_codes.codes
            codes[index].copy_(torch.stack([codes[o] for o in others]).mean(0))
            if isinstance(self.color, OutfitTextures):
                textures = self.color.textures
                mean = torch.stack([torch.sigmoid(textures[o].logits) for o in others]).mean(0)
                textures[index].logits.copy_(torch.logit(mean, eps=1e-4))

    def freeze_all_but_outfit(self, index: int) -> list[nn.Parameter]:
        """Freeze every tensor but outfit ``index``'s own parameters; returns those (to optimise).

        The shared network then also stays in eval mode while training (:meth:`train`): its
        BatchNorms use and keep their running statistics, so every frozen tensor of the state
        dict stays bit-identical and the outfit is fitted to the function inference computes.
        """
        own = self.outfit_parameters(index)
        if not own:
            raise ValueError("freeze_all_but_outfit: a single-outfit model has no outfit parameters")
        keep = {id(t) for t in own.values()}
        for parameter in self.parameters():
            parameter.requires_grad_(id(parameter) in keep)
        self.fitting_outfit = index
        self.train(self.training)
        return list(own.values())

    def train(self, mode: bool = True) -> "ScaleModel":
        super().train(mode)
        if mode and self.fitting_outfit is not None:
            self.encoder.eval()
            self.decoder.eval()
        return self

    def forward(
        self,
        inputs: BodyInputs,
        grid: torch.Tensor | None = None,
        pairs: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> ScaleOutput:
        """Decode every patch at the points ``grid`` (M×2 in [0, 1]²; default the training grid):
        B×K×M×3 fields. With ``pairs`` (patch index P, positions P×2; any number of points per
        patch) instead: :meth:`decode_points`, B×P×3 fields (a training step that is not a grid
        still runs through ``forward``, as DistributedDataParallel requires)."""
        if pairs is not None:
            return self.decode_points(inputs, *pairs)
        grid = self.grid if grid is None else grid
        patch_index, positions = grid_pairs(self.num_patches, grid.to(inputs.posmap.device))
        out = self.decode_points(inputs, patch_index, positions)
        shape = (out.points.shape[0], self.num_patches, grid.shape[0], 3)

        def unflat(x):
            return None if x is None else x.reshape(shape)

        return ScaleOutput(unflat(out.points), unflat(out.normals), unflat(out.colors), unflat(out.residuals))

    def decode_points(self, inputs: BodyInputs, patch_index: torch.Tensor, positions: torch.Tensor) -> ScaleOutput:
        """Decode arbitrary points: ``patch_index`` P long, ``positions`` P×2 → B×P×3 fields."""
        decoded = self.decoder(self.features(inputs), self.pixel_uv, patch_index, positions)
        residuals = decoded["residuals"]
        normals = decoded.get("normals")
        t = inputs.body_points[:, patch_index]
        if self.config.articulation:
            frames = inputs.frames[:, patch_index]  # B×P×3×3
            # elementwise rather than P batched 3×3 products: ~10× faster on CPU, same values
            points = (frames * residuals[..., None, :]).sum(-1) + t
            if normals is not None:
                normals = F.normalize((frames * normals[..., None, :]).sum(-1), dim=-1)
        else:
            points = residuals + t
        colors = decoded.get("colors")
        if isinstance(self.color, OutfitTextures):  # pose-independent, the blend of each body's outfits
            uv = surface_uv(self.pixel_uv, patch_index, positions, self.config.uv_res)
            colors = self.color(uv, self.outfit_weights(inputs))
        elif self.color is not None:  # pose-independent: one colour per point, shared by the batch
            uv = surface_uv(self.pixel_uv, patch_index, positions, self.config.uv_res)
            colors = self.color(uv)[None].expand(points.shape[0], -1, -1)
        return ScaleOutput(points, normals, colors, residuals)
