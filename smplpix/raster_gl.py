"""Point rasterisation with OpenGL (moderngl): the same images as :func:`smplpix.raster.rasterise_points`.

GL_POINTS with ``gl_PointSize`` into a framebuffer of three colour attachments (RGBA32F colour,
R32F linear camera depth, R32I point index) and a 24-bit depth buffer tested with LESS, so the
nearest point wins and on equal stored depth the first drawn (lowest index) wins. The projection
is :func:`smplpix.raster.gl_projection`, which the CPU backend uses too (it maps OpenCV pixels
to GL window coordinates without a y flip, so readback rows are already top-down); headless it
runs on Mesa llvmpipe through EGL (``docs/raster.md``).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import moderngl
import numpy as np
import torch

from smplpix.camera import Camera
from smplpix.errors import UserError
from smplpix.raster import (
    DEFAULT_FAR,
    DEFAULT_NEAR,
    MAX_POINT_SIZE,
    RasterOutput,
    constant_splat_size,
    depth_splat_scale,
    gl_projection,
)

_VERTEX_SHADER = """
#version 330
in vec3 in_position;
in vec3 in_color;
uniform mat3 rotation;
uniform vec3 translation;
uniform mat4 projection;
uniform float point_size;
uniform float size_scale;  // 2·r·fx when splat sizes follow depth, else 0
uniform float max_point_size;
uniform float y_sign;  // 1: image rows go up GL's y (read back top-down); -1: drawn upright on a screen
flat out vec3 v_color;
flat out float v_depth;
flat out int v_index;

void main() {
    // Camera transform first, then the clip matrix: the CPU backend computes in the same order,
    // which keeps float32 rounding differences at the 1/256-pixel snapping ties rare.
    vec3 cam = rotation * in_position + translation;
    gl_Position = projection * vec4(cam, 1.0);
    gl_Position.y *= y_sign;
    gl_PointSize = size_scale > 0.0 ? min(size_scale / cam.z, max_point_size) : point_size;
    v_color = in_color;
    v_depth = cam.z;
    v_index = gl_VertexID;
}
"""

_FRAGMENT_SHADER = """
#version 330
flat in vec3 v_color;
flat in float v_depth;
flat in int v_index;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
layout(location = 2) out int out_index;

void main() {
    out_color = vec4(v_color, 1.0);
    out_depth = v_depth;
    out_index = v_index;
}
"""


class GLUnavailable(UserError, RuntimeError):
    """No usable OpenGL ≥ 3.3 context could be made."""


def create_context(backend: str | None = "egl") -> moderngl.Context:
    """A standalone (headless) moderngl context, GL ≥ 3.3; raises :class:`GLUnavailable`."""
    try:
        kwargs = {"backend": backend} if backend else {}
        ctx = moderngl.create_standalone_context(require=330, **kwargs)
    except Exception as exc:  # moderngl raises bare Exception for missing libEGL/libGL or no display
        raise GLUnavailable(f"{type(exc).__name__}: {exc}".strip()) from exc
    return ctx


@dataclass
class _Target:
    """Framebuffer of one size and its attachments."""

    fbo: moderngl.Framebuffer
    attachments: list[moderngl.Renderbuffer]

    def release(self) -> None:
        self.fbo.release()
        for attachment in self.attachments:
            attachment.release()


class GLPointRasteriser:
    """Rasterises point clouds with OpenGL; reuses its program, vertex buffers and framebuffers.

    Args:
        ctx: a moderngl context to draw with (e.g. a window's); by default an EGL standalone
            context is made and owned (released by :meth:`release`).
        near, far: clipping distances in metres; keep the CPU backend's defaults to agree with it.
        max_cached_sizes: framebuffers kept for this many image sizes (least recently used go).
    Raises:
        GLUnavailable: when no context can be made.

    With a borrowed context, each call binds its own framebuffer and enable flags inside a
    ``ctx.scope`` (restored afterwards) but leaves ``depth_func`` at ``'<'``, GL's default, since
    moderngl cannot read the previous value back.
    """

    kind = "gl"

    def __init__(
        self,
        ctx: moderngl.Context | None = None,
        *,
        near: float = DEFAULT_NEAR,
        far: float = DEFAULT_FAR,
        max_cached_sizes: int = 4,
    ):
        self._owns_ctx = ctx is None
        self.ctx = create_context() if ctx is None else ctx
        self.near, self.far = near, far
        self.max_cached_sizes = max_cached_sizes
        try:
            self.program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
        except Exception as exc:  # e.g. a borrowed context older than GL 3.3
            if self._owns_ctx:
                self.ctx.release()
            raise GLUnavailable(f"cannot build the point shaders: {exc}") from exc
        self.program["max_point_size"].value = MAX_POINT_SIZE
        self.program["y_sign"].value = 1.0
        self._capacity = 1024
        self._positions = self.ctx.buffer(reserve=self._capacity * 12)
        self._colors = self.ctx.buffer(reserve=self._capacity * 12)
        self._vao = self.ctx.vertex_array(
            self.program, [(self._positions, "3f", "in_position"), (self._colors, "3f", "in_color")]
        )
        self._targets: OrderedDict[tuple[int, int], _Target] = OrderedDict()
        self._drawn = 0  # points uploaded by the last draw()
        self._released = False

    @property
    def renderer(self) -> str:
        """The GL renderer string (e.g. ``llvmpipe (LLVM 15.0.6, 256 bits)``)."""
        return str(self.ctx.info["GL_RENDERER"])

    def rasterise(
        self,
        points: torch.Tensor,
        colors: torch.Tensor,
        camera: Camera,
        point_size: float = 1.0,
        background: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        radius_m: float | None = None,
    ) -> RasterOutput:
        """Draw the points; same arguments and result as :func:`smplpix.raster.rasterise_points`.

        Args:
            points: N×3 world positions. colors: N×3 in [0, 1]. camera: where to look from.
            point_size: square splat size in pixels. background: RGB of empty pixels.
            radius_m: when set, each point's splat is 2·radius_m·fx/z pixels instead.
        Returns:
            :class:`~smplpix.raster.RasterOutput` (CPU tensors) at the camera's size.
        """
        if self._released:
            raise RuntimeError("GLPointRasteriser used after release()")
        n = int(points.shape[0])
        if points.shape != (n, 3) or colors.shape != (n, 3):
            # GL would silently read stale colours past a short buffer.
            raise ValueError(f"points and colors must both be N×3, got {tuple(points.shape)} and {tuple(colors.shape)}")
        width, height = camera.width, camera.height
        target = self._target(width, height)
        self._upload(points, colors)
        self._set_uniforms(camera, point_size, radius_m)
        # A fresh scope per call: moderngl records the framebuffer to restore when the scope is
        # made, so a cached one would rebind whatever a borrowing window had bound back then.
        scope = self.ctx.scope(target.fbo, enable_only=moderngl.DEPTH_TEST | moderngl.PROGRAM_POINT_SIZE)
        try:
            with scope:
                self.ctx.depth_func = "<"
                # Zero everywhere: depth 0 marks empty pixels (every drawn point has z ≥ near > 0);
                # the background is composited after readback because one clear colour would also
                # land in the depth and index attachments.
                target.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
                if n:
                    self._vao.render(moderngl.POINTS, vertices=n)
                # The projection keeps GL's window y equal to the image row, so the rows fbo.read
                # returns first ("bottom" in GL terms) are the image's top rows: no flip needed.
                rgb = np.empty((height, width, 3), np.float32)
                depth = np.empty((height, width), np.float32)
                index = np.empty((height, width), np.int32)
                target.fbo.read_into(rgb, components=3, attachment=0, dtype="f4")
                target.fbo.read_into(depth, components=1, attachment=1, dtype="f4")
                target.fbo.read_into(index, components=1, attachment=2, dtype="i4")
        finally:
            scope.release()
        depth_t = torch.from_numpy(depth)
        mask = depth_t > 0
        index_t = torch.from_numpy(index).long().masked_fill_(~mask, -1)
        rgb_t = torch.from_numpy(rgb)
        if any(background):
            rgb_t[~mask] = torch.tensor(background, dtype=torch.float32)
        return RasterOutput(rgb_t, depth_t, mask, index_t)

    def draw(
        self,
        points: torch.Tensor | None,
        colors: torch.Tensor | None,
        camera: Camera,
        framebuffer: moderngl.Framebuffer,
        viewport: tuple[int, int, int, int],
        point_size: float = 1.0,
        background: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        radius_m: float | None = None,
    ) -> None:
        """Draw the points upright into a region of a framebuffer (a window's screen), with no
        read-back: the picture :meth:`rasterise` returns, straight where it is shown.

        Args:
            points, colors: N×3 as for :meth:`rasterise`; ``None`` draws the last uploaded ones
                again (a window redrawing an unchanged picture uploads nothing).
            camera: where to look from. framebuffer: where to draw; it needs a depth buffer.
            viewport: (x, y, width, height) in the framebuffer's pixels, GL's y up; a viewport
                larger than the camera's image scales the picture up.
            point_size, background, radius_m: as for :meth:`rasterise`.
        """
        if self._released:
            raise RuntimeError("GLPointRasteriser used after release()")
        if points is not None:
            if colors is None or points.shape != colors.shape or points.ndim != 2 or points.shape[1] != 3:
                raise ValueError("points and colors must both be N×3")
            self._upload(points, colors)
        scope = self.ctx.scope(framebuffer, enable_only=moderngl.DEPTH_TEST | moderngl.PROGRAM_POINT_SIZE)
        try:
            with scope:
                self.ctx.depth_func = "<"
                # a splat's size is in the camera's pixels: scale it to the viewport's
                scale = viewport[2] / camera.width
                self._set_uniforms(camera, point_size * scale, None if radius_m is None else radius_m * scale)
                self.program["y_sign"].value = -1.0
                framebuffer.clear(*background, 1.0, depth=1.0, viewport=viewport)
                framebuffer.viewport = viewport
                if self._drawn:
                    self._vao.render(moderngl.POINTS, vertices=self._drawn)
        finally:
            self.program["y_sign"].value = 1.0
            scope.release()

    def _upload(self, points: torch.Tensor, colors: torch.Tensor) -> None:
        n = int(points.shape[0])
        if n > self._capacity:
            # Grow geometrically by re-specifying the same buffer objects: the vertex array keeps
            # pointing at them, and a long run of frames settles on one allocation.
            self._capacity = max(n, 2 * self._capacity)
            self._positions.orphan(self._capacity * 12)
            self._colors.orphan(self._capacity * 12)
        if n:
            self._positions.write(_float32_array(points))
            self._colors.write(_float32_array(colors))
        self._drawn = n

    def _set_uniforms(self, camera: Camera, point_size: float, radius_m: float | None) -> None:
        # GLSL matrices are column-major: upload transposes.
        self.program["rotation"].write(_float32_array(camera.R.T))
        self.program["translation"].write(_float32_array(camera.t))
        self.program["projection"].write(_float32_array(gl_projection(camera, self.near, self.far).T))
        self.program["point_size"].value = constant_splat_size(point_size)
        self.program["size_scale"].value = 0.0 if radius_m is None else depth_splat_scale(camera, radius_m)

    def _target(self, width: int, height: int) -> _Target:
        key = (width, height)
        if key in self._targets:
            self._targets.move_to_end(key)
            return self._targets[key]
        while len(self._targets) >= self.max_cached_sizes:
            self._targets.popitem(last=False)[1].release()
        size = (width, height)
        attachments = [
            self.ctx.renderbuffer(size, 4, dtype="f4"),
            self.ctx.renderbuffer(size, 1, dtype="f4"),
            self.ctx.renderbuffer(size, 1, dtype="i4"),
        ]
        depth_buffer = self.ctx.depth_renderbuffer(size)
        fbo = self.ctx.framebuffer(color_attachments=attachments, depth_attachment=depth_buffer)
        target = _Target(fbo, attachments + [depth_buffer])
        self._targets[key] = target
        return target

    def release(self) -> None:
        """Free every GL object made here, and the context when it was made here. Idempotent."""
        if self._released:
            return
        self._released = True
        for target in self._targets.values():
            target.release()
        self._targets.clear()
        self._vao.release()
        self._positions.release()
        self._colors.release()
        self.program.release()
        if self._owns_ctx:
            self.ctx.release()

    def __enter__(self) -> GLPointRasteriser:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _float32_array(tensor: torch.Tensor) -> np.ndarray:
    """A C-contiguous float32 numpy view (or copy) of a CPU tensor, for buffer writes."""
    return np.ascontiguousarray(tensor.detach().to("cpu", torch.float32).numpy())
