"""Point rasterisation to RGB-D images: the CPU z-buffer (torch).

Interface shared by every backend: points N×3 (world), colours N×3 in [0, 1], a
:class:`~smplpix.camera.Camera` and a splat size in pixels → :class:`RasterOutput`. The nearest
point wins each pixel; ties go to the lowest index (the first point OpenGL would draw).
Square splats follow llvmpipe's point rule (SPEC §11) so that a GL backend can match pixel for
pixel: with snapped width fw = max(256, rint(256·s)) and X0 = rint(256·(x − 0.5)) − fw//2,
pixel i is covered when X0 ≤ 256·i < X0 + fw.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from smplpix.camera import Camera


@dataclass
class RasterOutput:
    """An RGB-D image.

    Attributes:
        rgb: H×W×3 float in [0, 1] (background 0 unless a background colour was given).
        depth: H×W camera z of the winning point, 0 where empty.
        mask: H×W bool, covered pixels.
        index: H×W long, index of the winning point, −1 where empty.
    """

    rgb: torch.Tensor
    depth: torch.Tensor
    mask: torch.Tensor
    index: torch.Tensor


def covered_pixel_span(window_coord: torch.Tensor, size_px: float) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Pixels covered along one axis under llvmpipe's point rule.

    Args:
        window_coord: N continuous window coordinates of the point centres.
        size_px: splat size s in pixels.
    Returns:
        (first covered pixel N long, end N long such that pixel i is covered while 256·i < end,
        the most pixels any point covers).
    """
    fw = max(256, int(round(256 * size_px)))
    x0 = torch.round(256 * (window_coord - 0.5)).long() - fw // 2
    first = torch.div(x0 + 255, 256, rounding_mode="floor")  # smallest i with 256·i ≥ X0
    return first, x0 + fw, fw // 256 + 1


def rasterise_points(points: torch.Tensor, colors: torch.Tensor, camera: Camera, point_size: float = 1.0,
                     background: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> RasterOutput:
    """Z-buffer the points into an image with one ``scatter_reduce(amin)`` on a packed key.

    Args:
        points: N×3 world positions. colors: N×3 in [0, 1]. camera: where to look from.
        point_size: square splat size in pixels (1 = one pixel per point).
        background: RGB of empty pixels.
    Returns:
        :class:`RasterOutput` at the camera's size.
    """
    width, height = camera.width, camera.height
    uv, z = camera.project(points.float())
    # OpenCV pixel coordinates already match GL window coordinates with y flipped: row = y.
    first_x, end_x, span = covered_pixel_span(uv[:, 0], point_size)
    first_y, end_y, _ = covered_pixel_span(uv[:, 1], point_size)
    visible = z > 1e-6
    # Positive float32 depths order like their bit patterns, so depth bits << 32 | index sorts by
    # depth first and by index on ties.
    depth_bits = z.float().view(torch.int32).long()
    order = torch.arange(points.shape[0], dtype=torch.long)
    key = (depth_bits << 32) | order
    sentinel = torch.iinfo(torch.long).max
    zbuffer = torch.full((height * width,), sentinel, dtype=torch.long)
    for dy in range(span):
        for dx in range(span):
            px, py = first_x + dx, first_y + dy
            inside = (visible & (256 * px < end_x) & (256 * py < end_y)
                      & (px >= 0) & (px < width) & (py >= 0) & (py < height))
            zbuffer.scatter_reduce_(0, (py * width + px)[inside], key[inside], reduce="amin")
    mask = zbuffer != sentinel
    index = torch.where(mask, zbuffer & 0xFFFFFFFF, torch.full_like(zbuffer, -1))
    rgb = torch.tensor(background, dtype=torch.float32).repeat(height * width, 1)
    rgb[mask] = colors.float()[index[mask]]
    depth = torch.zeros(height * width)
    depth[mask] = z[index[mask]]
    return RasterOutput(rgb.reshape(height, width, 3), depth.reshape(height, width),
                        mask.reshape(height, width), index.reshape(height, width))


def splat_size_for_spacing(spacing_m: float, camera: Camera, depth_m: float) -> float:
    """Splat size in pixels that covers a surface sampled every ``spacing_m`` metres at ``depth_m``."""
    return max(1.0, math.ceil(spacing_m * float(camera.K[0, 0]) / depth_m))
