"""UV rasterisation, body points, local frames, images and root normalisation on synthetic meshes."""

from __future__ import annotations

import time

import numpy as np
import pytest
import roma
import torch

from scale_render.errors import InputError
from scale_render.uv import (
    UVLayout,
    body_points,
    denormalise_by_root,
    denormalise_frames,
    gather_pixels,
    local_frames,
    normalise_by_root,
    normalise_frames,
    patch_areas,
    posmap_image,
    rasterise_uv_layout,
)

# --------------------------------------------------------------------------------------------
# Synthetic meshes
# --------------------------------------------------------------------------------------------


def unit_square():
    """Two triangles covering the unit square, UV = xy, z = 0."""
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    vertices = torch.tensor(np.c_[uvs, np.zeros(4)], dtype=torch.float64)
    return vertices, faces, uvs


def grid_mesh(n: int, m: int, surface):
    """An n×m-cell parametric grid: UV = (s, t) inset into the unit square, 3D = surface(s, t).

    Returns vertices (V×3 float64 tensor), faces (F×3), uvs (V×2); the UV indices are the
    vertex indices.
    """
    s, t = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, m + 1), indexing="xy")
    s, t = s.reshape(-1), t.reshape(-1)
    idx = np.arange((n + 1) * (m + 1)).reshape(m + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    uvs = 0.03 + 0.94 * np.stack([s, t], axis=1)
    return torch.tensor(surface(s, t), dtype=torch.float64), faces, uvs


def sphere_band(s, t):
    """A sphere without its polar caps (no degenerate triangles), radius 0.3."""
    phi, theta = 2 * np.pi * s, np.pi * (0.1 + 0.8 * t)
    return 0.3 * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), -np.cos(theta)], axis=1)


def wavy_sheet(s, t):
    return np.stack([s * 1.3, t * 0.7, 0.2 * np.sin(5 * s) * np.cos(3 * t)], axis=1)


@pytest.fixture(scope="module")
def sphere():
    vertices, faces, uvs = grid_mesh(24, 12, sphere_band)
    return vertices, faces, uvs, rasterise_uv_layout(uvs, faces, 32)


# --------------------------------------------------------------------------------------------
# Rasterisation
# --------------------------------------------------------------------------------------------


def test_unit_square_all_pixels_valid_and_points_are_pixel_centres():
    vertices, faces, uvs = unit_square()
    layout = rasterise_uv_layout(uvs, faces, 4)
    assert layout.num_pixels == 16 and layout.valid_mask.all()
    rows, cols = np.meshgrid(np.arange(4), np.arange(4), indexing="ij")
    np.testing.assert_array_equal(layout.pixel_index, np.stack([rows.ravel(), cols.ravel()], 1))
    expected_uv = np.stack([(cols.ravel() + 0.5) / 4, 1 - (rows.ravel() + 0.5) / 4], 1)
    np.testing.assert_allclose(layout.uv, expected_uv, atol=1e-7)
    points = body_points(vertices[None], faces, layout)[0]
    np.testing.assert_allclose(points[:, :2].numpy(), expected_uv, atol=1e-6)
    np.testing.assert_allclose(points[:, 2].numpy(), 0.0)


def test_pixel_centres_on_the_shared_diagonal_go_to_the_first_face():
    _, faces, uvs = unit_square()
    layout = rasterise_uv_layout(uvs, faces, 4)
    on_diagonal = layout.pixel_index.sum(axis=1) == 3  # u == v there
    assert on_diagonal.sum() == 4
    assert (layout.face_ids[on_diagonal] == 0).all()
    # Either face alone claims the diagonal too, so the tie-break is what kept it single.
    assert rasterise_uv_layout(uvs, faces[1:], 4).num_pixels == 10


def test_row_zero_is_the_top_of_uv_space():
    uvs = np.array([[0.0, 0.8], [0.2, 1.0], [0.0, 1.0]])  # top-left corner
    layout = rasterise_uv_layout(uvs, np.array([[0, 1, 2]]), 8)
    np.testing.assert_array_equal(layout.pixel_index, [[0, 0]])
    np.testing.assert_allclose(layout.uv, [[1 / 16, 1 - 1 / 16]])


def test_barycentrics_are_a_partition_of_unity_and_reproduce_the_uv(sphere):
    _, faces, uvs, layout = sphere
    bary = layout.barycentrics
    assert layout.num_pixels > 500
    assert bary.min() >= -1e-6
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-6)
    uv_from_bary = np.einsum("kc,kcx->kx", bary, uvs[faces[layout.face_ids]])
    np.testing.assert_allclose(uv_from_bary, layout.uv, atol=1e-6)


def test_each_pixel_has_one_face_and_the_raster_is_deterministic(sphere):
    _, faces, uvs, layout = sphere
    flat = layout.flat_index
    assert np.unique(flat).shape[0] == flat.shape[0]
    assert (np.diff(flat) > 0).all()  # row-major order
    again = rasterise_uv_layout(uvs.copy(), faces.copy(), 32)
    for name in ("pixel_index", "face_ids", "barycentrics", "valid_mask", "uv"):
        np.testing.assert_array_equal(getattr(again, name), getattr(layout, name))


def test_overlapping_triangles_resolve_to_the_lowest_face_id():
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 1, 2], [0, 1, 2]])
    mask = np.array([False, True, True])
    layout = rasterise_uv_layout(uvs, faces, 8, mask)
    assert layout.num_pixels == 36 and (layout.face_ids == 1).all()


def test_masked_faces_get_no_pixels_and_leave_the_others_alone(sphere):
    _, faces, uvs, full = sphere
    mask = np.arange(faces.shape[0]) % 3 != 0
    masked = rasterise_uv_layout(uvs, faces, 32, mask)
    assert not np.isin(masked.face_ids, np.flatnonzero(~mask)).any()
    kept = mask[full.face_ids]
    np.testing.assert_array_equal(masked.pixel_index, full.pixel_index[kept])
    np.testing.assert_array_equal(masked.face_ids, full.face_ids[kept])


def test_accepts_torch_inputs_and_skips_degenerate_uv_triangles():
    _, faces, uvs = unit_square()
    degenerate = np.array([[0, 1, 1]])
    layout = rasterise_uv_layout(torch.tensor(uvs), torch.tensor(np.r_[degenerate, faces]), 4)
    assert layout.num_pixels == 16 and layout.face_ids.min() == 1


def test_rejects_bad_inputs():
    _, faces, uvs = unit_square()
    with pytest.raises(InputError):
        rasterise_uv_layout(uvs[:, :1], faces, 4)
    with pytest.raises(InputError):
        rasterise_uv_layout(uvs, faces + 10, 4)
    with pytest.raises(InputError):
        rasterise_uv_layout(uvs, faces, 0)
    with pytest.raises(InputError):
        rasterise_uv_layout(uvs, faces, 4, np.ones(3, bool))


def test_rasterise_27k_triangles_at_128_is_fast():
    _, faces, uvs = grid_mesh(117, 117, wavy_sheet)
    assert faces.shape[0] > 27_000
    rasterise_uv_layout(uvs, faces, 128)
    start = time.perf_counter()
    layout = rasterise_uv_layout(uvs, faces, 128)
    assert time.perf_counter() - start < 1.0
    assert (
        layout.num_pixels
        == int(((np.arange(128) + 0.5) / 128 >= 0.03).sum() - ((np.arange(128) + 0.5) / 128 > 0.97).sum()) ** 2
    )


def test_chunked_rasterisation_matches_one_pass(sphere, monkeypatch):
    _, faces, uvs, layout = sphere
    import scale_render.uv.posmap as posmap

    monkeypatch.setattr(posmap, "_CANDIDATES_PER_CHUNK", 37)
    chunked = rasterise_uv_layout(uvs, faces, 32)
    np.testing.assert_array_equal(chunked.face_ids, layout.face_ids)
    np.testing.assert_array_equal(chunked.barycentrics, layout.barycentrics)


def test_layout_save_load_round_trip(tmp_path, sphere):
    layout = sphere[3]
    layout.save(tmp_path / "layout.npz")
    loaded = UVLayout.load(tmp_path / "layout.npz")
    assert loaded.resolution == layout.resolution
    for name in ("pixel_index", "face_ids", "barycentrics", "valid_mask", "uv"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(layout, name))
        assert getattr(loaded, name).dtype == getattr(layout, name).dtype


def test_layout_load_rejects_other_files(tmp_path):
    np.savez(tmp_path / "other.npz", poses=np.zeros(3))
    with pytest.raises(InputError, match="missing key"):
        UVLayout.load(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(InputError):
        UVLayout.load(tmp_path / "junk.npz")


# --------------------------------------------------------------------------------------------
# Body points and frames
# --------------------------------------------------------------------------------------------


def test_body_points_lie_on_their_triangles(sphere):
    vertices, faces, _, layout = sphere
    points = body_points(vertices[None], faces, layout)[0].numpy()
    tri = vertices.numpy()[faces[layout.face_ids]]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    np.testing.assert_allclose(np.einsum("kx,kx->k", points - tri[:, 0], normal), 0.0, atol=1e-12)
    # Barycentrics recovered from the 3D point by least squares lie in the triangle.
    basis = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], axis=2)  # K×3×2
    normal_eq = basis.transpose(0, 2, 1)
    w = np.linalg.solve(normal_eq @ basis, normal_eq @ (points - tri[:, 0])[..., None])[..., 0]
    assert w.min() >= -1e-9 and (w.sum(axis=1) <= 1 + 1e-9).all()


def test_body_points_are_batched_and_differentiable(sphere):
    vertices, faces, _, layout = sphere
    batch = torch.stack([vertices, 2 * vertices]).requires_grad_(True)
    points = body_points(batch, faces, layout)
    assert points.shape == (2, layout.num_pixels, 3)
    torch.testing.assert_close(points[1], 2 * points[0])
    points.sum().backward()
    # Each pixel's weights sum to 1, so the gradient per batch item sums to K per coordinate.
    expected = torch.full((2, 3), float(layout.num_pixels), dtype=torch.float64)
    torch.testing.assert_close(batch.grad.sum(dim=1), expected)


def test_paper_frames_are_unit_edges_and_the_unit_normal(sphere):
    vertices, faces, _, layout = sphere
    frames = local_frames(vertices[None].float(), faces, layout)[0].double()
    tri = vertices[faces[layout.face_ids]]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    normal = torch.nn.functional.normalize(torch.linalg.cross(e1, e2), dim=-1)
    torch.testing.assert_close(frames[..., 0], e1 / e1.norm(dim=-1, keepdim=True), atol=1e-6, rtol=0)
    torch.testing.assert_close(frames[..., 1], e2 / e2.norm(dim=-1, keepdim=True), atol=1e-6, rtol=0)
    torch.testing.assert_close(frames[..., 2], normal, atol=1e-6, rtol=0)
    # Not orthonormal: e1·e2 is the triangle's corner angle, the normal is orthogonal to both.
    assert (frames[..., 0] * frames[..., 1]).sum(-1).abs().max() > 0.3
    torch.testing.assert_close(
        (frames[..., 2:].transpose(-1, -2) @ frames[..., :2]).squeeze(-2),
        torch.zeros(layout.num_pixels, 2, dtype=torch.float64),
        atol=1e-6,
        rtol=0,
    )


def test_the_sphere_normal_points_outward_like_the_mesh(sphere):
    vertices, faces, _, layout = sphere
    frames = local_frames(vertices[None], faces, layout)[0]
    points = body_points(vertices[None], faces, layout)[0]
    outward = (frames[..., 2] * points).sum(-1)
    assert (outward > 0).all() or (outward < 0).all()  # consistent winding


def test_official_frames_keep_edges_and_scale_the_normal(sphere):
    vertices, faces, _, layout = sphere
    batch = torch.stack([vertices, 3 * vertices])
    paper = local_frames(batch, faces, layout, mode="paper")
    official = local_frames(batch, faces, layout, mode="official")
    tri = batch[:, faces[layout.face_ids]]
    e1, e2 = tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0]
    torch.testing.assert_close(official[..., 0], e1)
    torch.testing.assert_close(official[..., 1], e2)
    mean_edge = 0.5 * (e1.norm(dim=-1).mean(-1) + e2.norm(dim=-1).mean(-1))  # B
    torch.testing.assert_close(official[..., 2].norm(dim=-1), mean_edge[:, None].expand(2, layout.num_pixels))
    torch.testing.assert_close(official[..., 2] / mean_edge[:, None, None], paper[..., 2])
    torch.testing.assert_close(mean_edge[1], 3 * mean_edge[0])


def test_unknown_frame_mode_is_an_input_error(sphere):
    vertices, faces, _, layout = sphere
    with pytest.raises(InputError, match="paper"):
        local_frames(vertices[None], faces, layout, mode="orthonormal")


# --------------------------------------------------------------------------------------------
# Images
# --------------------------------------------------------------------------------------------


def test_posmap_image_and_gather_pixels_round_trip(sphere):
    vertices, faces, _, layout = sphere
    points = body_points(torch.stack([vertices, -vertices]).float(), faces, layout)
    image = posmap_image(points, layout)
    R = layout.resolution
    assert image.shape == (2, 3, R, R) and image.dtype == torch.float32
    assert (image[:, :, ~torch.tensor(layout.valid_mask)] == 0).all()
    torch.testing.assert_close(gather_pixels(image, layout), points)
    row, col = layout.pixel_index[5]
    torch.testing.assert_close(image[1, :, row, col], points[1, 5])


def test_posmap_image_is_differentiable_and_takes_any_channel_count(sphere):
    layout = sphere[3]
    values = torch.randn(3, layout.num_pixels, 7, requires_grad=True)
    image = posmap_image(values, layout)
    assert image.shape == (3, 7, layout.resolution, layout.resolution)
    (image * 2).sum().backward()
    torch.testing.assert_close(values.grad, torch.full_like(values, 2.0))
    feature_map = torch.randn(3, 7, layout.resolution, layout.resolution)
    torch.testing.assert_close(
        posmap_image(gather_pixels(feature_map, layout), layout), feature_map * torch.tensor(layout.valid_mask)
    )


# --------------------------------------------------------------------------------------------
# Root normalisation
# --------------------------------------------------------------------------------------------


def test_normalise_denormalise_round_trip():
    torch.manual_seed(0)
    points, frames = torch.randn(4, 50, 3), torch.randn(4, 50, 3, 3)
    rotation, position = roma.random_rotmat(4), torch.randn(4, 3)
    local = normalise_by_root(points, rotation, position)
    torch.testing.assert_close(denormalise_by_root(local, rotation, position), points)
    torch.testing.assert_close(local, torch.einsum("bji,bnj->bni", rotation, points - position[:, None]))
    torch.testing.assert_close(denormalise_frames(normalise_frames(frames, rotation), rotation), frames)


def test_rigidly_moved_body_normalises_back_to_rest(sphere):
    vertices, faces, _, layout = sphere
    torch.manual_seed(1)
    rotation, position = roma.random_rotmat(3, dtype=torch.float64), torch.randn(3, 3, dtype=torch.float64)
    moved = vertices[None] @ rotation.transpose(-1, -2) + position[:, None]  # B×V×3
    rest_points = body_points(vertices[None], faces, layout)
    rest_frames = local_frames(vertices[None], faces, layout)
    torch.testing.assert_close(
        normalise_by_root(body_points(moved, faces, layout), rotation, position), rest_points.expand(3, -1, -1)
    )
    for mode in ("paper", "official"):
        torch.testing.assert_close(
            normalise_frames(local_frames(moved, faces, layout, mode=mode), rotation),
            local_frames(vertices[None], faces, layout, mode=mode).expand(3, -1, -1, -1),
        )
    torch.testing.assert_close(rest_frames[0, :, :, 2].norm(dim=-1), torch.ones(layout.num_pixels, dtype=torch.float64))


# --------------------------------------------------------------------------------------------
# Patch areas
# --------------------------------------------------------------------------------------------


def test_patch_areas_of_flat_grids():
    lin = torch.linspace(0, 1, 4)
    grid = torch.stack(torch.meshgrid(lin, lin, indexing="ij"), -1).reshape(-1, 2)  # 16×2
    flat = torch.cat([grid, torch.zeros(16, 1)], -1)
    patches = torch.stack([flat, 2 * flat, flat * torch.tensor([3.0, 1.0, 0.0])])[None]  # 1×3×16×3
    torch.testing.assert_close(patch_areas(patches), torch.tensor([[1.0, 4.0, 3.0]]))
    with pytest.raises(InputError):
        patch_areas(torch.zeros(1, 2, 5, 3))
