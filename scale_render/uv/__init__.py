"""The body-side input of SCALE: the UV positional map, local frames, and a balanced UV atlas."""

from scale_render.uv.atlas import (
    BalancedAtlas,
    atlas_stats,
    balance_atlas,
    chart_texel_density,
    find_uv_charts,
    split_uv_vertices,
    uv_coverage,
)
from scale_render.uv.posmap import (
    FRAME_MODES,
    UVLayout,
    body_points,
    denormalise_by_root,
    denormalise_frames,
    gather_pixels,
    local_frames,
    normalise_by_root,
    normalise_frames,
    patch_areas,
    pixel_centre_uv,
    posmap_image,
    rasterise_uv_layout,
)

__all__ = [
    "BalancedAtlas",
    "atlas_stats",
    "balance_atlas",
    "chart_texel_density",
    "find_uv_charts",
    "split_uv_vertices",
    "uv_coverage",
    "FRAME_MODES",
    "UVLayout",
    "body_points",
    "denormalise_by_root",
    "denormalise_frames",
    "gather_pixels",
    "local_frames",
    "normalise_by_root",
    "normalise_frames",
    "patch_areas",
    "pixel_centre_uv",
    "posmap_image",
    "rasterise_uv_layout",
]
