"""The OpenGL and CPU point rasterisers give the same images (docs/raster.md), and the backend choice.

These run the real GL path: without an EGL context (Debian: libegl1 libgl1) they fail, they do
not skip.
"""

from __future__ import annotations

import math

import moderngl
import numpy as np
import pytest
import torch

from smplpix.camera import Camera, frame_bounds, intrinsics, look_at
from smplpix.raster import RasterOutput, quantise_depth, rasterise_points, window_points
from smplpix.raster_gl import GLPointRasteriser
from smplpix.raster_select import CPURasteriser, RasteriserUnavailable, make_rasteriser

SPLAT_SIZES = (1.0, 2.0, 3.0, 4.5)
IMAGE_SIZES = ((256, 256), (320, 200))


@pytest.fixture(scope="module")
def gl():
    rasteriser = GLPointRasteriser()
    yield rasteriser
    rasteriser.release()


def agreement(cpu: RasterOutput, gl_out: RasterOutput) -> dict[str, float]:
    """Coverage IoU, share of pixels covered by both with the same winner and colour, worst depth error."""
    both = cpu.mask & gl_out.mask
    union = int((cpu.mask | gl_out.mask).sum())
    same = both & (cpu.index == gl_out.index) & (cpu.rgb == gl_out.rgb).all(dim=-1)
    rel = (cpu.depth[same] - gl_out.depth[same]).abs() / cpu.depth[same]
    return {
        "iou": int(both.sum()) / union if union else 1.0,
        "same": int(same.sum()) / int(both.sum()) if int(both.sum()) else 1.0,
        "depth_rel": float(rel.max()) if rel.numel() else 0.0,
        "covered": union,
    }


def assert_agree(cpu: RasterOutput, gl_out: RasterOutput, background=(0.0, 0.0, 0.0)) -> dict[str, float]:
    assert cpu.rgb.shape == gl_out.rgb.shape and cpu.index.dtype == gl_out.index.dtype == torch.long
    stats = agreement(cpu, gl_out)
    assert stats["iou"] >= 0.999, stats
    assert stats["same"] >= 0.999, stats
    assert stats["depth_rel"] <= 1e-4, stats
    for out in (cpu, gl_out):
        assert (out.index[~out.mask] == -1).all() and (out.depth[~out.mask] == 0).all()
        assert (out.rgb[~out.mask] == torch.tensor(background)).all()
    return stats


def sphere(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(n, 3, generator=g)
    return 0.5 * p / p.norm(dim=1, keepdim=True)


def colours(n: int, seed: int) -> torch.Tensor:
    return torch.rand(n, 3, generator=torch.Generator().manual_seed(seed))


def off_centre_camera(width: int, height: int, eye=(0.3, -2.2, 0.4)) -> Camera:
    """Principal point off the image centre, so the projection's offsets are exercised too."""
    K = intrinsics(width, height, 45.0)
    K[0, 2] += 7.3
    K[1, 2] -= 4.6
    R, t = look_at(torch.tensor(eye), torch.zeros(3))
    return Camera(K, R, t, width, height)


@pytest.mark.parametrize("size", SPLAT_SIZES)
@pytest.mark.parametrize("width,height", IMAGE_SIZES)
def test_dense_sphere_agrees(gl, size, width, height):
    points = sphere(13_000, seed=int(10 * size) + width)
    cam = frame_bounds(points.min(0).values, points.max(0).values, width, height, azimuth_degrees=25.0 * size)
    cols = colours(len(points), 1)
    assert_agree(rasterise_points(points, cols, cam, size), gl.rasterise(points, cols, cam, size))


@pytest.mark.parametrize("size", SPLAT_SIZES)
@pytest.mark.parametrize("width,height", IMAGE_SIZES)
def test_random_cloud_with_points_behind_and_too_near_agrees(gl, size, width, height):
    g = torch.Generator().manual_seed(int(size * 7) + height)
    # A cube around the origin seen from 2.3 m away; the camera is inside the cloud's far end,
    # so points lie behind it, nearer than the near plane and beyond the image edges.
    points = torch.rand(13_000, 3, generator=g) * torch.tensor([3.0, 5.0, 3.0]) - torch.tensor([1.5, 2.5, 1.5])
    cam = off_centre_camera(width, height)
    cam_z = cam.to_camera(points)[:, 2]
    assert (cam_z < 0).sum() > 300 and ((cam_z > 0) & (cam_z < 0.01)).sum() >= 1
    cols = colours(len(points), 2)
    cpu = rasterise_points(points, cols, cam, size, background=(0.2, 0.4, 0.6))
    gl_out = gl.rasterise(points, cols, cam, size, background=(0.2, 0.4, 0.6))
    assert_agree(cpu, gl_out, background=(0.2, 0.4, 0.6))
    assert int(cpu.mask.sum()) > 1000


def pixel_grid_points(cam: Camera, offsets: tuple[float, float], depth: float, step: int = 4) -> torch.Tensor:
    """Points whose pixel coordinates are (i + offsets[0], j + offsets[1]) for a grid of pixels.

    Built in camera space (R = I, t = 0) so the projection lands on the intended coordinates up
    to float32 rounding, which both backends now share.
    """
    fx, fy, cx, cy = (float(cam.K[0, 0]), float(cam.K[1, 1]), float(cam.K[0, 2]), float(cam.K[1, 2]))
    u = torch.arange(-2, cam.width + 2, step, dtype=torch.float64) + offsets[0]
    v = torch.arange(-2, cam.height + 2, step, dtype=torch.float64) + offsets[1]
    uu, vv = torch.meshgrid(u, v, indexing="xy")
    z = torch.full_like(uu, depth)
    return torch.stack([(uu - cx) / fx * z, (vv - cy) / fy * z, z], dim=-1).reshape(-1, 3).float()


@pytest.mark.parametrize("size", SPLAT_SIZES)
@pytest.mark.parametrize("width,height", IMAGE_SIZES)
def test_points_at_pixel_centres_edges_and_snapping_ties_with_duplicates_agree(gl, size, width, height):
    cam = Camera(intrinsics(width, height, 40.0), torch.eye(3), torch.zeros(3), width, height)
    groups = [
        pixel_grid_points(cam, (0.5, 0.5), 3.0),  # pixel centres
        pixel_grid_points(cam, (0.0, 0.0), 3.0),  # pixel corners (edges both ways)
        pixel_grid_points(cam, (0.5 + 1 / 512, 1 / 512), 2.9),  # 1/256-snapping ties
        pixel_grid_points(cam, (0.25, 0.75), 3.1),
    ]
    originals = torch.cat(groups)
    points = torch.cat([originals, originals, originals[::7]])  # exact duplicates: the first copy wins
    cols = colours(len(points), 3)
    cpu = rasterise_points(points, cols, cam, size)
    gl_out = gl.rasterise(points, cols, cam, size)
    assert_agree(cpu, gl_out)
    for out in (cpu, gl_out):
        assert int(out.index.max()) < len(originals)


def test_depth_ties_follow_the_24_bit_depth_buffer(gl):
    """A later point nearer by less than one 24-bit depth step ties (the first wins); one a step
    or more nearer wins. Float depths differ in both pairs, so an unquantised key would differ."""
    cam = Camera(intrinsics(16, 16, 40.0), torch.eye(3), torch.zeros(3), 16, 16)
    z = torch.tensor(3.0)
    nearer = z - 2.4e-7 * torch.arange(1, 200)  # 1 float32 ulp of 3 m at a time
    along_axis = torch.stack([torch.zeros_like(nearer), torch.zeros_like(nearer), nearer], dim=1)
    steps = quantise_depth(window_points(along_axis, cam).z_window)
    step_of_z = quantise_depth(window_points(torch.tensor([[0.0, 0.0, 3.0]]), cam).z_window)
    # Near 1 a float32 window depth is as coarse as the 24-bit step, and its rounding is not
    # monotonic in z, so pick the pairs by their stored step rather than by distance.
    z_tie = float(nearer[steps == step_of_z][0])
    z_next = float(nearer[steps < step_of_z][0])
    points = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, z_tie], [0.2, 0.0, 3.0], [0.2, 0.0, z_next]])
    cols = colours(4, 4)
    for out in (rasterise_points(points, cols, cam), gl.rasterise(points, cols, cam)):
        winners = sorted(int(i) for i in out.index[out.mask])
        assert winners == [0, 3]


def test_splat_sizes_from_depth_agree(gl):
    points = sphere(20_000, seed=5)
    cam = frame_bounds(points.min(0).values, points.max(0).values, 256, 256, margin=0.7)
    cols = colours(len(points), 5)
    for radius in (0.004, 0.02):
        cpu = rasterise_points(points, cols, cam, radius_m=radius)
        gl_out = gl.rasterise(points, cols, cam, radius_m=radius)
        assert_agree(cpu, gl_out)
    # a 2 cm splat at ~1.5 m covers several pixels per point
    assert float(cpu.mask.float().mean()) > 0.5


def test_gl_output_geometry_matches_the_camera_convention(gl):
    """Top-down rows, +Z up, +X right, the centre pixel for the optical axis (as the CPU tests)."""
    R, t = look_at(torch.tensor([0.0, -5.0, 0.0]), torch.zeros(3))
    cam = Camera(intrinsics(33, 25, 40.0), R, t, 33, 25)
    out = gl.rasterise(
        torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.0, 0.5]]), torch.tensor([[1.0, 0.5, 0.25], [1.0] * 3]), cam
    )
    assert int(out.index[12, 16]) == 0 and math.isclose(float(out.depth[12, 16]), 5.0, rel_tol=1e-6)
    assert torch.equal(out.rgb[12, 16], torch.tensor([1.0, 0.5, 0.25]))
    row, col = torch.nonzero(out.index == 1)[0].tolist()
    assert row < 12 and col > 16


def test_drawn_upright_into_a_screen_region_is_the_read_back_picture(gl):
    """draw() puts rasterise()'s picture into a viewport of a framebuffer (a window's screen),
    upright, leaving the rest of it alone; None redraws the last upload."""
    points = sphere(20_000, seed=9)
    cols = colours(len(points), 9)
    cam = off_centre_camera(96, 96)
    background = (0.2, 0.3, 0.4)
    expected = gl.rasterise(points, cols, cam, radius_m=0.01, background=background).rgb
    ctx = gl.ctx
    screen = ctx.framebuffer(
        color_attachments=[ctx.renderbuffer((160, 120), 4, dtype="f4")],
        depth_attachment=ctx.depth_renderbuffer((160, 120)),
    )
    try:
        screen.clear(1.0, 0.0, 1.0, 1.0)
        for uploaded in (points, None):
            gl.draw(
                uploaded,
                cols if uploaded is not None else None,
                cam,
                screen,
                (40, 24, 96, 96),
                radius_m=0.01,
                background=background,
            )
            pixels = torch.from_numpy(
                np.frombuffer(screen.read(components=3, dtype="f4"), np.float32).reshape(120, 160, 3).copy()
            )
            upright = pixels.flip(0)  # GL rows go up; the picture's top row is the screen's
            region = upright[120 - 24 - 96 : 120 - 24, 40:136]
            # flipped, a point on a row's edge may snap to the other row: at most a few pixels
            assert ((region != expected).any(-1)).float().mean() < 0.005
            outside = torch.ones(120, 160, dtype=torch.bool)
            outside[120 - 24 - 96 : 120 - 24, 40:136] = False
            assert (upright[outside] == torch.tensor([1.0, 0.0, 1.0])).all()
        assert ctx.error == "GL_NO_ERROR"
    finally:
        screen.release()


def test_many_calls_reuse_buffers_and_bound_the_framebuffer_cache():
    with GLPointRasteriser(max_cached_sizes=2) as rasteriser:
        position_buffer = rasteriser._positions.glo
        sizes = [(64, 48), (32, 32), (48, 64), (64, 48)]
        for i in range(40):
            n = 100 * (i + 1)  # grows past the initial capacity several times
            points = sphere(n, seed=i)
            cam = frame_bounds(points.min(0).values, points.max(0).values, *sizes[i % len(sizes)])
            out = rasteriser.rasterise(points, colours(n, i), cam, 2.0)
            assert out.rgb.shape == (cam.height, cam.width, 3) and out.mask.any()
            assert len(rasteriser._targets) <= 2
        assert rasteriser._positions.glo == position_buffer and rasteriser._capacity >= 4000
        assert rasteriser.ctx.error == "GL_NO_ERROR"
        empty = rasteriser.rasterise(torch.zeros(0, 3), torch.zeros(0, 3), cam, background=(1.0, 0.0, 0.0))
        assert not empty.mask.any() and (empty.rgb == torch.tensor([1.0, 0.0, 0.0])).all()


def test_a_borrowed_context_outlives_the_rasteriser():
    ctx = moderngl.create_standalone_context(backend="egl")
    try:
        points = sphere(500, seed=9)
        cam = frame_bounds(points.min(0).values, points.max(0).values, 40, 30)
        first = GLPointRasteriser(ctx)
        a = first.rasterise(points, colours(500, 9), cam)
        first.release()
        first.release()  # idempotent
        with GLPointRasteriser(ctx) as second:  # the context still works after the first let go
            b = second.rasterise(points, colours(500, 9), cam)
        assert torch.equal(a.index, b.index)
    finally:
        ctx.release()


def test_make_rasteriser_kinds(gl):
    cpu = make_rasteriser("cpu")
    assert isinstance(cpu, CPURasteriser) and cpu.kind == "cpu"
    with make_rasteriser("gl") as rasteriser:
        assert rasteriser.kind == "gl"
    with make_rasteriser("auto") as rasteriser:
        assert rasteriser.kind == "gl"
    with pytest.raises(ValueError):
        make_rasteriser("vulkan")


def _no_context(**kwargs):
    raise Exception("libEGL.so.1: cannot open shared object file")


def test_auto_falls_back_to_cpu_with_one_notice_line(monkeypatch, capsys):
    monkeypatch.setattr(moderngl, "create_standalone_context", _no_context)
    rasteriser = make_rasteriser("auto", program="scale-render")
    assert rasteriser.kind == "cpu"
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        "scale-render: no OpenGL context (Exception: libEGL.so.1: cannot open shared object file), "
        "using the CPU rasteriser"
    ]
    points = sphere(300, seed=3)
    cam = frame_bounds(points.min(0).values, points.max(0).values, 32, 32)
    out = rasteriser.rasterise(points, colours(300, 3), cam)
    assert torch.equal(out.index, rasterise_points(points, colours(300, 3), cam).index)


def test_gl_kind_raises_a_clear_error_without_a_context(monkeypatch):
    monkeypatch.setattr(moderngl, "create_standalone_context", _no_context)
    with pytest.raises(RasteriserUnavailable, match=r"no OpenGL context \(.*libEGL.*libegl1 libgl1"):
        make_rasteriser("gl")
