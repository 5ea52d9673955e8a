"""Point rasterisation to RGB-D images: the CPU z-buffer (torch).

Interface shared by every backend: points N×3 (world), colours N×3 in [0, 1], a
:class:`~smplpix.camera.Camera` and a splat size in pixels → :class:`RasterOutput`. The nearest
point wins each pixel; ties go to the lowest index (the first point OpenGL would draw).

This backend reproduces what Mesa's llvmpipe does with the same points (``docs/raster.md``), so that the
GL backend (:mod:`smplpix.raster_gl`) agrees pixel for pixel:

* projection through the GL matrix of :func:`gl_projection` in float32, as the vertex pipeline
  does it, and GL's clipping: a point whose centre leaves the view volume (behind the camera,
  nearer than ``near``, past ``far`` or outside the image) is dropped whole, even where its
  splat would reach into the image;
* llvmpipe's square point rule in GL window coordinates: with snapped width
  fw = max(256, snap(256·s)) and X0 = snap(256·(x − 0.5)) − fw//2, pixel i is covered when
  X0 ≤ 256·i < X0 + fw, where snap rounds to the nearest integer, halves away from zero;
* depth compared as GL's 24-bit depth buffer does, so points whose depths differ by less than
  one 24-bit step tie (and the lower index wins) here exactly as they do in GL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.nn import functional as F

from smplpix.camera import Camera

DEFAULT_NEAR = 0.01
"""Near clipping distance in metres shared by both backends (points nearer are dropped)."""
DEFAULT_FAR = 100.0
"""Far clipping distance in metres."""
MAX_POINT_SIZE = 255.0
"""llvmpipe's GL_POINT_SIZE_RANGE upper end; larger sizes are clamped to it by GL."""
DEPTH_BITS = 24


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


@dataclass
class WindowPoints:
    """Points after GL's vertex pipeline.

    Attributes:
        x, y: N float32 GL window coordinates (pixels; equal to OpenCV u, v, see gl_projection).
        z_window: N float32 window depth in [0, 1].
        depth: N float32 camera z (metres along the view axis).
        inside: N bool, the point survives clipping.
    """

    x: torch.Tensor
    y: torch.Tensor
    z_window: torch.Tensor
    depth: torch.Tensor
    inside: torch.Tensor


def gl_projection(camera: Camera, near: float = DEFAULT_NEAR, far: float = DEFAULT_FAR) -> torch.Tensor:
    """4×4 float32 matrix from OpenCV camera coordinates to GL clip coordinates.

    After the divide by w (= camera z) and the viewport transform to W×H, GL's window coordinates
    equal the OpenCV pixel coordinates (u, v); both put pixel centres at half-integers, so no
    half-pixel shift is needed. GL's y is not flipped: its window row j (the j-th row
    ``fbo.read`` returns, "bottom-up" in GL's terms) is image row j counted from the top, so the
    readback needs no flip. Points have no winding, so the mirrored y changes nothing else.
    """
    K = camera.K.double()
    width, height = camera.width, camera.height
    P = torch.zeros(4, 4, dtype=torch.float64)
    P[0, 0] = 2 * K[0, 0] / width
    P[0, 1] = 2 * K[0, 1] / width
    P[0, 2] = 2 * K[0, 2] / width - 1
    P[1, 1] = 2 * K[1, 1] / height
    P[1, 2] = 2 * K[1, 2] / height - 1
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2 * far * near / (far - near)
    P[3, 2] = 1.0
    return P.float()


def window_points(
    points: torch.Tensor, camera: Camera, near: float = DEFAULT_NEAR, far: float = DEFAULT_FAR
) -> WindowPoints:
    """World points N×3 → :class:`WindowPoints`, in float32 in the order GL's pipeline computes.

    Matching GL's rounding matters only at the 1/256-pixel snapping ties and the 24-bit depth
    steps; the operations here (camera transform and clip matrix summed column by column,
    multiply by the reciprocal of w, viewport as a fused multiply-add) are llvmpipe's, which
    makes those disagreements rare (none in the agreement tests).
    """
    cam = _affine_like_glsl(points.float(), camera.R.float(), camera.t.float())
    P = gl_projection(camera, near, far)
    clip = _affine_like_glsl(cam, P[:, :3], P[:, 3])
    w = clip[:, 3]
    inside = ((clip[:, :3] <= w[:, None]) & (clip[:, :3] >= -w[:, None])).all(dim=1)
    inv_w = 1.0 / torch.where(w == 0, torch.ones_like(w), w)
    ndc = clip[:, :3] * inv_w[:, None]
    # llvmpipe applies the viewport with a fused multiply-add (measured at 1/256-pixel ties); the
    # float64 product of two float32 values is exact, so this rounds (almost always) once, as FMA.
    half = torch.tensor([camera.width / 2, camera.height / 2, 0.5], dtype=torch.float64)
    win = (ndc.double() * half + half).float()
    return WindowPoints(win[:, 0], win[:, 1], win[:, 2], cam[:, 2], inside)


def _affine_like_glsl(x: torch.Tensor, M: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """N×k points → N×m ``M x + b``, summed column by column in float32 without fused multiply-adds.

    That is how llvmpipe evaluates ``M * v + b`` in GLSL (measured bit for bit); a BLAS matmul
    rounds differently in up to a quarter of the coordinates.
    """
    acc = x[:, 0:1] * M[:, 0]
    for j in range(1, x.shape[1]):
        acc = acc + x[:, j : j + 1] * M[:, j]
    return acc + b


def quantise_depth(z_window: torch.Tensor) -> torch.Tensor:
    """Window depth N float32 in [0, 1] → N long, the value GL's 24-bit depth buffer stores.

    llvmpipe multiplies by 2^24 − 1 in float32 and rounds to nearest (measured: it reproduces
    every tie/no-tie outcome of pairs of points one to three steps apart).
    """
    scaled = z_window.float().clamp(0.0, 1.0) * float(2**DEPTH_BITS - 1)
    return torch.round(scaled).long()


def subpixel_snap(value: torch.Tensor) -> torch.Tensor:
    """float32 pixels → long 1/256-pixel units, rounding halves away from zero as llvmpipe does.

    (Measured: 256·(x − 0.5) = 1152.5 snaps to 1153 and −127.5 to −128; ``torch.round`` would
    round both to even.) The multiply by 256 is exact in float32; adding ½ is done in float64 so
    that values just under a half do not round up.
    """
    scaled = 256 * value.float()
    return (torch.sign(scaled) * torch.floor(scaled.abs().double() + 0.5)).long()


def covered_pixel_span(
    window_coord: torch.Tensor, size_px: float | torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Pixels covered along one axis under llvmpipe's point rule.

    Args:
        window_coord: N continuous window coordinates of the point centres.
        size_px: splat size s in pixels, one for all points or N (one per point).
    Returns:
        (first covered pixel N long, end N long such that pixel i is covered while 256·i < end,
        the most pixels any point covers).
    """
    size = torch.as_tensor(size_px, dtype=torch.float32)
    fw = subpixel_snap(size).clamp(min=256)
    fw = fw.expand_as(window_coord) if fw.dim() == 0 else fw
    x0 = subpixel_snap(window_coord - 0.5) - fw // 2
    first = torch.div(x0 + 255, 256, rounding_mode="floor")  # smallest i with 256·i ≥ X0
    # [X0, X0 + fw) holds ceil(fw / 256) multiples of 256 at most (exactly fw / 256 when whole).
    span = (int(fw.max()) + 255) // 256 if fw.numel() else 1
    return first, x0 + fw, span


def constant_splat_size(point_size: float) -> float:
    """A fixed splat size as GL uses it: clamped to the point size range."""
    return min(float(point_size), MAX_POINT_SIZE)


def depth_splat_scale(camera: Camera, radius_m: float) -> float:
    """2·r·fx in float32: dividing it by a point's z gives its splat size in pixels."""
    return float(torch.tensor(2.0 * radius_m, dtype=torch.float32) * camera.K[0, 0].float())


def splat_sizes(depth: torch.Tensor, camera: Camera, point_size: float, radius_m: float | None) -> torch.Tensor | float:
    """Splat size in pixels: ``point_size`` for all, or 2·r·fx/z per point (N) when ``radius_m`` is set.

    The GL vertex shader evaluates the same float32 quotient and clamp.
    """
    if radius_m is None:
        return constant_splat_size(point_size)
    return (depth_splat_scale(camera, radius_m) / depth.float()).clamp(max=MAX_POINT_SIZE)


def rasterise_points(
    points: torch.Tensor,
    colors: torch.Tensor,
    camera: Camera,
    point_size: float = 1.0,
    background: tuple[float, float, float] = (0.0, 0.0, 0.0),
    *,
    radius_m: float | None = None,
    near: float = DEFAULT_NEAR,
    far: float = DEFAULT_FAR,
) -> RasterOutput:
    """Z-buffer the points into an image with one ``scatter_reduce(amin)`` per splat offset.

    Args:
        points: N×3 world positions. colors: N×3 in [0, 1]. camera: where to look from.
        point_size: square splat size in pixels (1 = one pixel per point).
        background: RGB of empty pixels.
        radius_m: when set, each point's splat is 2·radius_m·fx/z pixels instead of point_size.
        near, far: clipping distances in metres (points outside are dropped, as in GL).
    Returns:
        :class:`RasterOutput` at the camera's size.
    """
    width, height = camera.width, camera.height
    win = window_points(points, camera, near, far)
    sizes = splat_sizes(win.depth, camera, point_size, radius_m)
    first_x, end_x, span = covered_pixel_span(win.x, sizes)
    first_y, end_y, _ = covered_pixel_span(win.y, sizes)
    # 24-bit depth << 32 | index sorts by GL's stored depth first and by index on ties.
    order = torch.arange(points.shape[0], dtype=torch.long)
    key = (quantise_depth(win.z_window) << 32) | order
    sentinel = torch.iinfo(torch.long).max
    zbuffer = torch.full((height * width,), sentinel, dtype=torch.long)
    for dy in range(span):
        for dx in range(span):
            px, py = first_x + dx, first_y + dy
            inside = (
                win.inside
                & (256 * px < end_x)
                & (256 * py < end_y)
                & (px >= 0)
                & (px < width)
                & (py >= 0)
                & (py < height)
            )
            zbuffer.scatter_reduce_(0, (py * width + px)[inside], key[inside], reduce="amin")
    mask = zbuffer != sentinel
    index = torch.where(mask, zbuffer & 0xFFFFFFFF, torch.full_like(zbuffer, -1))
    rgb = torch.tensor(background, dtype=torch.float32).repeat(height * width, 1)
    rgb[mask] = colors.float()[index[mask]]
    depth = torch.zeros(height * width)
    depth[mask] = win.depth[index[mask]]
    return RasterOutput(
        rgb.reshape(height, width, 3),
        depth.reshape(height, width),
        mask.reshape(height, width),
        index.reshape(height, width),
    )


def splat_size_for_spacing(spacing_m: float, camera: Camera, depth_m: float) -> float:
    """Splat size in pixels that covers a surface sampled every ``spacing_m`` metres at ``depth_m``."""
    return max(1.0, math.ceil(spacing_m * float(camera.K[0, 0]) / depth_m))


def supersampled_splat(
    rasteriser, points: torch.Tensor, colours: torch.Tensor, camera: Camera, radius_m: float, factor: int = 1
) -> RasterOutput:
    """Points N×3 with colours N×3 splatted by ``rasteriser`` (GL or CPU) as discs of
    ``radius_m``, rendered ``factor`` times larger and averaged down over each pixel's covered
    sub-pixels: an H×W :class:`RasterOutput` with ``index`` −1 (no single winning point).

    One splat sample per pixel shows one point's colour, a noisy draw of a print finer than a
    pixel; the average of ``factor``² sub-pixels is the colour the pixel sees. A pixel counts
    as covered when at least half of its sub-pixels are (its depth: the nearest sub-pixel's).
    """
    if factor <= 1:
        return rasteriser.rasterise(points, colours, camera, radius_m=radius_m)
    fine = rasteriser.rasterise(
        points, colours, camera.resized(camera.width * factor, camera.height * factor), radius_m=radius_m
    )
    covered = fine.mask.float()[None, None]
    coverage = F.avg_pool2d(covered, factor)[0, 0]
    colour_sum = F.avg_pool2d((fine.rgb.permute(2, 0, 1) * covered[0])[None], factor)[0].permute(1, 2, 0)
    mask = coverage >= 0.5
    rgb = torch.where(mask[..., None], colour_sum / coverage.clamp(min=1e-6)[..., None], torch.zeros_like(colour_sum))
    far = torch.where(fine.mask, fine.depth, torch.full_like(fine.depth, float("inf")))
    depth = -F.max_pool2d(-far[None, None], factor)[0, 0]
    depth = torch.where(mask, depth, torch.zeros_like(depth))
    index = torch.full(mask.shape, -1, dtype=torch.long)  # no single winning point per pixel
    return RasterOutput(rgb=rgb, depth=depth, mask=mask, index=index)
