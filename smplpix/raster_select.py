"""Pick a point rasteriser: OpenGL when a context can be made, else the CPU z-buffer.

Both expose ``rasterise(points, colors, camera, point_size=1.0, background=(0, 0, 0), *,
radius_m=None) -> RasterOutput`` with the same images (``docs/raster.md``), plus ``kind`` and ``release()``.
moderngl is imported only when a GL rasteriser is asked for.
"""

from __future__ import annotations

import os
import sys

import torch

from smplpix.camera import Camera
from smplpix.errors import UserError
from smplpix.raster import DEFAULT_FAR, DEFAULT_NEAR, RasterOutput, rasterise_points

KINDS = ("auto", "gl", "cpu")


class CPURasteriser:
    """:func:`smplpix.raster.rasterise_points` behind the GL backend's method."""

    kind = "cpu"

    def __init__(self, *, near: float = DEFAULT_NEAR, far: float = DEFAULT_FAR):
        self.near, self.far = near, far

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
        """Same arguments and result as :meth:`smplpix.raster_gl.GLPointRasteriser.rasterise`."""
        return rasterise_points(
            points, colors, camera, point_size, background, radius_m=radius_m, near=self.near, far=self.far
        )

    def release(self) -> None:
        """Nothing to free; here so callers can treat both backends alike."""

    def __enter__(self) -> CPURasteriser:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


class RasteriserUnavailable(UserError, RuntimeError):
    """``kind="gl"`` was asked for and no OpenGL context could be made."""


def make_rasteriser(kind: str = "auto", *, ctx=None, program: str | None = None):
    """A rasteriser of the given kind.

    Args:
        kind: ``"gl"`` (OpenGL, raise :class:`RasteriserUnavailable` if impossible), ``"cpu"``
            (torch) or ``"auto"`` (GL, else CPU with one notice line on stderr).
        ctx: a moderngl context for the GL backend to borrow (e.g. a window's); default: its own
            headless EGL context.
        program: name prefixed to the notice; default: the running program's name (argv[0]).
    Returns:
        a :class:`~smplpix.raster_gl.GLPointRasteriser` or a :class:`CPURasteriser`; both have
        ``kind`` (``"gl"``/``"cpu"``), ``rasterise(...)`` and ``release()``.
    """
    if kind not in KINDS:
        raise ValueError(f"rasteriser kind must be one of {KINDS}, not {kind!r}")
    if kind == "cpu":
        return CPURasteriser()
    try:
        from smplpix.raster_gl import GLPointRasteriser, GLUnavailable
    except ImportError as exc:  # moderngl missing or its extension not loadable
        reason = f"{type(exc).__name__}: {exc}"
    else:
        try:
            return GLPointRasteriser(ctx)
        except GLUnavailable as exc:
            reason = str(exc)
    if kind == "gl":
        raise RasteriserUnavailable(
            f"no OpenGL context ({reason}); headless rendering needs EGL and Mesa "
            "(Debian: apt-get install libegl1 libgl1), or use the CPU rasteriser"
        )
    name = program or os.path.basename(sys.argv[0] or "") or "smplpix"
    print(f"{name}: no OpenGL context ({reason}), using the CPU rasteriser", file=sys.stderr)
    return CPURasteriser()
