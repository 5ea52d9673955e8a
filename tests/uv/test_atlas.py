"""UV charts, the balanced atlas and per-part pixel statistics on synthetic meshes."""

from __future__ import annotations

import numpy as np
import pytest

from scale_render.errors import InputError
from scale_render.uv import (
    atlas_stats,
    balance_atlas,
    chart_texel_density,
    find_uv_charts,
    rasterise_uv_layout,
    split_uv_vertices,
    uv_coverage,
)
from scale_render.uv.atlas import shelf_pack
from scale_render.uv.posmap import signed_area_2d


def grid_chart(n: int, m: int, uv_lo, uv_hi, scale_3d: float, offset_3d: float, aspect: float = 0.8):
    """An n×m-cell wavy sheet: UV fills the box [uv_lo, uv_hi], 3D is a 1×aspect sheet × scale_3d.

    Returns vertices (V×3), faces (F×3), uvs (V×2); UV indices = vertex indices.
    """
    s, t = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, m + 1), indexing="xy")
    s, t = s.reshape(-1), t.reshape(-1)
    idx = np.arange((n + 1) * (m + 1)).reshape(m + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    sheet = np.stack([s, aspect * t, 0.15 * np.sin(4 * s) * np.cos(3 * t)], axis=1)
    uvs = np.asarray(uv_lo) + (np.asarray(uv_hi) - np.asarray(uv_lo)) * np.stack([s, t], axis=1)
    return scale_3d * sheet + offset_3d, faces, uvs


def merge(*charts):
    """Concatenate (vertices, faces, uvs) meshes into one, with UV indices = vertex indices."""
    vertices, faces, uvs, base = [], [], [], 0
    for v, f, uv in charts:
        vertices.append(v)
        faces.append(f + base)
        uvs.append(uv)
        base += v.shape[0]
    return np.concatenate(vertices), np.concatenate(faces), np.concatenate(uvs)


@pytest.fixture(scope="module")
def two_charts():
    """Same UV size, 3D area ratio 9 (the first chart is 3× larger in every direction)."""
    big = grid_chart(12, 10, (0.05, 0.05), (0.45, 0.45), 3.0, 0.0)
    small = grid_chart(12, 10, (0.55, 0.05), (0.95, 0.45), 1.0, 5.0)
    return merge(big, small)


def chart_pixels(layout, chart):
    return np.bincount(chart[layout.face_ids], minlength=chart.max() + 1)


# --------------------------------------------------------------------------------------------
# Charts
# --------------------------------------------------------------------------------------------


def test_charts_are_uv_connected_components(two_charts):
    _, faces, _ = two_charts
    chart = find_uv_charts(faces)
    half = faces.shape[0] // 2
    np.testing.assert_array_equal(chart, np.r_[np.zeros(half, int), np.ones(half, int)])


def test_chart_numbering_follows_the_lowest_face_and_masked_faces_have_none(two_charts):
    _, faces, _ = two_charts
    half = faces.shape[0] // 2
    swapped = np.r_[faces[half:], faces[:half]]
    mask = np.ones(faces.shape[0], bool)
    mask[-3:] = False
    chart = find_uv_charts(swapped, mask)
    assert chart[0] == 0 and chart[half] == 1
    assert (chart[-3:] == -1).all() and (chart[:-3] >= 0).all()


def test_charts_split_where_uv_vertices_are_split():
    # One 3D strip whose UV is cut in two: same 3D vertices, separate UV vertex indices.
    face_uv = np.array([[0, 1, 2], [1, 3, 2], [4, 5, 6], [5, 7, 6]])
    assert find_uv_charts(face_uv).tolist() == [0, 0, 1, 1]


# --------------------------------------------------------------------------------------------
# Balancing
# --------------------------------------------------------------------------------------------


def test_balancing_gives_pixels_in_proportion_to_3d_area(two_charts):
    vertices, faces, uvs = two_charts
    native = rasterise_uv_layout(uvs, faces, 64)
    chart = find_uv_charts(faces)
    native_px = chart_pixels(native, chart)
    assert abs(native_px[0] / native_px[1] - 1) < 0.05  # equal UV size

    atlas = balance_atlas(vertices, faces, uvs, faces)
    balanced = rasterise_uv_layout(atlas.uvs, atlas.face_uv_indices, 64)
    px = chart_pixels(balanced, chart)
    tri = vertices[faces]
    face_area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    area = np.bincount(chart, face_area)
    assert area[0] / area[1] == pytest.approx(9.0, rel=0.02)
    assert px[0] / px[1] == pytest.approx(area[0] / area[1], rel=0.15)
    density = chart_texel_density(vertices, faces, atlas.uvs, atlas.face_uv_indices)
    np.testing.assert_allclose(density, 1.0, rtol=1e-9)
    np.testing.assert_allclose(atlas.chart_scale[0] / atlas.chart_scale[1], 3.0, rtol=1e-9)


def test_balanced_charts_fit_the_square_apart_and_unmirrored(two_charts):
    vertices, faces, uvs = two_charts
    padding = 1 / 32
    atlas = balance_atlas(vertices, faces, uvs, faces, padding=padding)
    chart = atlas.chart
    boxes = []
    for c in range(atlas.num_charts):
        pts = atlas.uvs[np.unique(atlas.face_uv_indices[chart == c])]
        lo, hi = pts.min(0), pts.max(0)
        assert (lo >= padding / 2 - 1e-12).all() and (hi <= 1 - padding / 2 + 1e-12).all()
        boxes.append((lo, hi))
    (lo0, hi0), (lo1, hi1) = boxes
    gap = np.maximum(lo1 - hi0, lo0 - hi1).max()  # separating axis
    assert gap >= padding - 1e-12
    assert (np.sign(signed_area_2d(atlas.uvs[atlas.face_uv_indices])) == np.sign(signed_area_2d(uvs[faces]))).all()
    assert atlas.coverage == pytest.approx(uv_coverage(atlas.uvs, atlas.face_uv_indices))
    assert 0.2 < atlas.coverage < 1.0


def test_rotation_stands_charts_up_when_that_packs_better():
    # Balanced sizes 1×0.5 and 0.5×1: side by side only once the first one stands up.
    flat = grid_chart(8, 4, (0.05, 0.05), (0.45, 0.25), 1.0, 0.0, aspect=0.5)
    tall = grid_chart(4, 8, (0.55, 0.05), (0.75, 0.45), 0.5, 3.0, aspect=2.0)
    vertices, faces, uvs = merge(flat, tall)
    fixed = balance_atlas(vertices, faces, uvs, faces, allow_rotation=False)
    free = balance_atlas(vertices, faces, uvs, faces, allow_rotation=True)
    assert not fixed.rotated.any()
    assert free.rotated.tolist() == [True, False]
    assert free.packing_scale > 1.3 * fixed.packing_scale
    # Quarter turns keep every triangle's orientation (no mirrored charts).
    assert (signed_area_2d(free.uvs[free.face_uv_indices]) > 0).all()
    density = chart_texel_density(vertices, faces, free.uvs, free.face_uv_indices)
    np.testing.assert_allclose(density, 1.0, rtol=1e-9)


def test_masked_faces_get_no_uv_area_in_the_balanced_atlas(two_charts):
    vertices, faces, uvs = two_charts
    internal = grid_chart(3, 3, (0.6, 0.6), (0.8, 0.8), 0.1, 9.0)  # e.g. an eye
    vertices, faces, uvs = merge((vertices, faces, uvs), internal)
    mask = np.r_[np.ones(faces.shape[0] - 18, bool), np.zeros(18, bool)]
    atlas = balance_atlas(vertices, faces, uvs, faces, mask)
    assert atlas.num_charts == 2 and atlas.uvs.shape[0] == uvs.shape[0] + 1
    np.testing.assert_allclose(signed_area_2d(atlas.uvs[atlas.face_uv_indices[~mask]]), 0.0)
    with_mask = rasterise_uv_layout(atlas.uvs, atlas.face_uv_indices, 64, mask)
    without_mask = rasterise_uv_layout(atlas.uvs, atlas.face_uv_indices, 64)
    np.testing.assert_array_equal(with_mask.face_ids, without_mask.face_ids)
    np.testing.assert_array_equal(atlas.face_uv_indices[mask], faces[mask])


def test_balancing_is_deterministic(two_charts):
    vertices, faces, uvs = two_charts
    a = balance_atlas(vertices, faces, uvs, faces)
    b = balance_atlas(vertices.copy(), faces.copy(), uvs.copy(), faces.copy())
    np.testing.assert_array_equal(a.uvs, b.uvs)
    np.testing.assert_array_equal(a.rotated, b.rotated)


def test_balancing_rejects_impossible_requests(two_charts):
    vertices, faces, uvs = two_charts
    with pytest.raises(InputError, match="padding"):
        balance_atlas(vertices, faces, uvs, faces, padding=0.6)
    with pytest.raises(InputError, match="no unmasked"):
        balance_atlas(vertices, faces, uvs, faces, np.zeros(faces.shape[0], bool))


def test_split_uv_vertices_cuts_seams_between_groups():
    # A 2×1 strip of four triangles sharing UV vertices 1 and 4 across the middle.
    face_uv = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]])
    assert find_uv_charts(face_uv).tolist() == [0, 0, 0, 0]
    split, source = split_uv_vertices(face_uv, np.array([7, 7, 2, 2]))
    assert find_uv_charts(split).tolist() == [0, 0, 1, 1]
    np.testing.assert_array_equal(source[split], face_uv)  # same places
    assert source.shape[0] == 8  # 1 and 4 doubled


def test_face_groups_balance_parts_inside_one_chart():
    # One connected chart whose left half is 4× larger in 3D than its right half.
    s, t = np.meshgrid(np.linspace(0, 1, 17), np.linspace(0, 1, 9), indexing="xy")
    s, t = s.reshape(-1), t.reshape(-1)
    x = np.where(s <= 0.5, 4 * s, 2 + (s - 0.5))  # stretched left half
    vertices = np.stack([x, t, np.zeros_like(s)], axis=1)
    idx = np.arange(17 * 9).reshape(9, 17)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    uvs = 0.1 + 0.8 * np.stack([s, t], axis=1)
    group = (uvs[faces].mean(axis=1)[:, 0] > 0.5).astype(int)  # 0 = left half
    whole = balance_atlas(vertices, faces, uvs, faces)
    parts = balance_atlas(vertices, faces, uvs, faces, face_group=group)
    assert whole.num_charts == 1 and parts.num_charts == 2
    for atlas, expected in ((whole, 1.0), (parts, 4.0)):
        layout = rasterise_uv_layout(atlas.uvs, atlas.face_uv_indices, 64)
        px = np.bincount(group[layout.face_ids], minlength=2)
        assert px[0] / px[1] == pytest.approx(expected, rel=0.15)


def test_shelf_pack_fills_rows_first_fit():
    corners = shelf_pack(np.full((4, 2), 0.5), 0.0)
    np.testing.assert_allclose(corners, [[0, 0], [0.5, 0], [0, 0.5], [0.5, 0.5]])
    assert shelf_pack(np.full((5, 2), 0.5), 0.0) is None
    # A short box slots into the first shelf that still has room.
    corners = shelf_pack(np.array([[0.6, 0.6], [0.6, 0.3], [0.3, 0.2]]), 0.0)
    np.testing.assert_allclose(corners[2], [0.6, 0.0])


def test_coverage_of_the_unit_square_is_one():
    uvs = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    assert uv_coverage(uvs, faces) == pytest.approx(1.0)
    assert uv_coverage(uvs, faces, np.array([True, False])) == pytest.approx(0.5)


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def test_atlas_stats_counts_pixels_per_part(two_charts):
    _, faces, uvs = two_charts
    layout = rasterise_uv_layout(uvs, faces, 32)
    chart = find_uv_charts(faces)
    stats = atlas_stats(layout, chart, ["big", "small", "unused"])
    assert list(stats) == ["big", "small", "unused"]
    assert stats["big"] + stats["small"] == layout.num_pixels and stats["unused"] == 0
    assert stats["big"] == int((chart[layout.face_ids] == 0).sum())
    with pytest.raises(InputError):
        atlas_stats(layout, chart, ["only one"])
