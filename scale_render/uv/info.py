"""The UV layout of a body model, native or area-balanced, and the ``body-info`` report."""

from __future__ import annotations

import numpy as np
import torch

from scale_render.body.base import BODY_PARTS, BodyModel
from scale_render.errors import InputError
from scale_render.geometry import face_areas
from scale_render.uv.atlas import atlas_stats, balance_atlas, uv_coverage
from scale_render.uv.posmap import UVLayout, rasterise_uv_layout

ATLASES = ("native", "balanced")


def body_uv(body: BodyModel, atlas: str = "native") -> tuple[np.ndarray, np.ndarray]:
    """The body's UV coordinates T×2 and per-face UV indices F×3 for an atlas.

    ``balanced`` cuts the charts along body-part borders (Anny's body chart spans torso and all
    limbs, so chart-level rescaling alone would leave the limbs starved), rescales each piece by
    sqrt(3D area / UV area) and repacks them: every part then gets pixels in proportion to its
    surface area.
    """
    if body.uvs.shape[0] == 0:
        raise InputError(f"--body {body.name}", "the model file has no UV layout (keys 'vt' and 'ft')")
    if atlas == "native":
        return body.uvs.numpy(), body.face_uv_indices.numpy()
    if atlas == "balanced":
        balanced = balance_atlas(
            body.rest_vertices.numpy(),
            body.faces.numpy(),
            body.uvs.numpy(),
            body.face_uv_indices.numpy(),
            face_mask=~body.internal_face_mask.numpy(),
            face_group=body.face_parts.numpy(),
        )
        return balanced.uvs, balanced.face_uv_indices
    raise InputError("--atlas", f"unknown atlas '{atlas}': expected one of {', '.join(ATLASES)}")


def body_uv_layout(body: BodyModel, resolution: int, atlas: str = "native") -> UVLayout:
    """The valid pixels of the body's UV map at R×R, internal faces excluded."""
    uvs, face_uv_indices = body_uv(body, atlas)
    return rasterise_uv_layout(uvs, face_uv_indices, resolution, face_mask=~body.internal_face_mask.numpy())


def part_table(body: BodyModel, resolutions=(32, 64)) -> str:
    """Markdown table: pixels per body part, native vs balanced, with each part's share of the area."""
    areas = face_areas(body.rest_vertices, body.faces).numpy() * (~body.internal_face_mask.numpy())
    part_area = np.bincount(body.face_parts.numpy(), weights=areas, minlength=len(BODY_PARTS))
    counts = {
        (r, a): atlas_stats(body_uv_layout(body, r, a), body.face_parts, BODY_PARTS)
        for r in resolutions
        for a in ATLASES
    }
    header = "| part | area share | " + " | ".join(f"native {r}² | balanced {r}²" for r in resolutions) + " |"
    lines = [header, "|" + "---|" * (2 + 2 * len(resolutions))]
    for i, part in enumerate(BODY_PARTS):
        cells = [f"{counts[(r, a)][part]}" for r in resolutions for a in ATLASES]
        lines.append(f"| {part} | {100 * part_area[i] / part_area.sum():.1f} % | " + " | ".join(cells) + " |")
    totals = [f"**{sum(counts[(r, a)].values())}**" for r in resolutions for a in ATLASES]
    lines.append("| **K (all)** | 100 % | " + " | ".join(totals) + " |")
    return "\n".join(lines)


def body_info_text(body: BodyModel, resolution: int = 32, atlas: str = "native") -> str:
    """What ``scale-render body-info`` prints."""
    layout = body_uv_layout(body, resolution, atlas)
    uvs, face_uv_indices = body_uv(body, atlas)
    coverage = uv_coverage(uvs, face_uv_indices, ~body.internal_face_mask.numpy())
    per_part = atlas_stats(layout, body.face_parts, BODY_PARTS)
    lines = [
        f"body model    {body.name}",
        f"vertices      {body.num_vertices}",
        f"faces         {body.num_faces} ({int(body.internal_face_mask.sum())} internal, excluded from the UV map)",
        f"bones         {len(body.bone_names)}",
        f"UV map        {resolution}×{resolution}, {atlas} atlas, {100 * coverage:.1f} % of the square covered",
        f"K             {layout.num_pixels} valid pixels (patches)",
        "pixels per body part:",
    ]
    width = max(len(p) for p in BODY_PARTS)
    lines += [f"  {part:<{width}}  {count}" for part, count in per_part.items()]
    return "\n".join(lines)


def normalised_posmap(body: BodyModel, layout: UVLayout, posed) -> torch.Tensor:
    """The SCALE pose input of a posed batch: B×R×R×3 positional map, root-normalised.

    Args:
        posed: :class:`~scale_render.body.base.PosedBody` (B bodies).
    """
    from scale_render.uv.posmap import body_points, normalise_by_root, posmap_image

    points = normalise_by_root(
        body_points(posed.vertices, body.faces, layout), posed.root_rotation, posed.root_position
    )
    return posmap_image(points, layout).permute(0, 2, 3, 1)
