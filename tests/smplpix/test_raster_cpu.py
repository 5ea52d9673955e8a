"""The CPU point z-buffer: projection, nearest-wins, ties, splat sizes."""

import math

import torch

from smplpix.camera import Camera, frame_bounds, intrinsics, look_at
from smplpix.raster import rasterise_points


def front_camera(width=33, height=25) -> Camera:
    """Odd sizes put the principal point on a pixel centre: (row 12, col 16)."""
    R, t = look_at(torch.tensor([0.0, -5.0, 0.0]), torch.zeros(3))
    return Camera(intrinsics(width, height, 40.0), R, t, width, height)


def test_a_point_on_the_axis_lands_on_the_centre_pixel_with_its_depth():
    cam = front_camera()
    out = rasterise_points(torch.tensor([[0.0, 0.0, 0.0]]), torch.tensor([[1.0, 0.5, 0.25]]), cam)
    assert out.mask.sum() == 1
    row, col = torch.nonzero(out.mask)[0].tolist()
    assert (row, col) == (12, 16)
    assert math.isclose(float(out.depth[row, col]), 5.0, rel_tol=1e-6)
    assert torch.allclose(out.rgb[row, col], torch.tensor([1.0, 0.5, 0.25]))
    assert int(out.index[row, col]) == 0 and int(out.index.max()) == 0


def test_up_in_the_world_is_up_in_the_image_and_right_is_right():
    cam = front_camera()
    out = rasterise_points(torch.tensor([[0.5, 0.0, 0.5]]), torch.ones(1, 3), cam)
    row, col = torch.nonzero(out.mask)[0].tolist()
    assert row < 12 and col > 16  # +Z is up (smaller row); +X is to the right seen from −Y


def test_the_nearest_point_wins_and_ties_go_to_the_lowest_index():
    cam = front_camera()
    points = torch.tensor([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, -1.0, 0.0]])  # far, near, near twin
    colors = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    out = rasterise_points(points, colors, cam)
    assert out.mask.sum() == 1
    assert int(out.index[12, 16]) == 1
    assert math.isclose(float(out.depth[12, 16]), 4.0, rel_tol=1e-6)


def test_splat_size_covers_size_squared_pixels_and_points_behind_are_dropped():
    cam = front_camera()
    for size, expected in ((1.0, 1), (2.0, 4), (3.0, 9)):
        out = rasterise_points(torch.tensor([[0.013, 0.0, 0.011]]), torch.ones(1, 3), cam, point_size=size)
        assert int(out.mask.sum()) == expected
    behind = rasterise_points(torch.tensor([[0.0, -6.0, 0.0]]), torch.ones(1, 3), cam)
    assert int(behind.mask.sum()) == 0


def test_frame_bounds_keeps_the_whole_box_in_view():
    lo, hi = torch.tensor([-0.5, -0.3, 0.0]), torch.tensor([0.5, 0.3, 1.8])
    corners = torch.tensor([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    for azimuth in (0.0, 90.0, 215.0):
        cam = frame_bounds(lo, hi, 64, 96, azimuth_degrees=azimuth)
        uv, z = cam.project(corners)
        assert (z > 0).all()
        assert (uv[:, 0] >= 0).all() and (uv[:, 0] <= 64).all() and (uv[:, 1] >= 0).all() and (uv[:, 1] <= 96).all()
