"""UV charts, and a rebalanced atlas that gives every body part pixels in proportion to its area.

A body's native UV layout is drawn for texturing, not for SCALE: Anny's is head-heavy (at 32²
the head gets 171 pixels and each forearm 8), so patches are small on the face and large on
the limbs. :func:`balance_atlas` keeps every chart's shape but rescales it to a common texel
density (UV area ∝ 3D area) and repacks the charts into the unit square, so the valid pixels
— SCALE's patches — spread evenly over the body surface.

Charts are the connected components of the faces through shared UV vertex indices (a seam
splits UV vertices, so charts never share one). Masked (internal) faces belong to no chart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from scale_render.errors import InputError
from scale_render.uv.posmap import UVLayout, _as_numpy, check_uv_inputs, signed_area_2d

ROTATION_STRATEGIES = ("none", "tall", "flat")
"""Chart orientations tried by the packer: as drawn, every chart standing (height ≥ width),
every chart lying (width ≥ height). Rotations are by 90° (no mirroring)."""


# --------------------------------------------------------------------------------------------
# Charts
# --------------------------------------------------------------------------------------------


def _keep_mask(num_faces: int, face_mask) -> np.ndarray:
    return np.ones(num_faces, dtype=bool) if face_mask is None else _as_numpy(face_mask, np.bool_)


def find_uv_charts(face_uv_indices, face_mask=None) -> np.ndarray:
    """The UV chart of every face.

    Args:
        face_uv_indices: F×3 int UV vertex indices per face.
        face_mask: F bool, False for faces that belong to no chart (internal faces); None = all.

    Returns:
        F int64 chart id, −1 for masked faces. Charts are numbered 0..C−1 in order of their
        lowest face id, so the numbering depends only on the inputs.
    """
    face_uv_indices = _as_numpy(face_uv_indices, np.int64)
    keep = _keep_mask(face_uv_indices.shape[0], face_mask)
    chart = np.full(face_uv_indices.shape[0], -1, dtype=np.int64)
    idx = face_uv_indices[keep]
    if idx.shape[0] == 0:
        return chart
    n = int(face_uv_indices.max()) + 1
    src = np.concatenate([idx[:, 0], idx[:, 1]])
    dst = np.concatenate([idx[:, 1], idx[:, 2]])
    graph = coo_matrix((np.ones(src.shape[0], dtype=np.int8), (src, dst)), shape=(n, n))
    _, vertex_label = connected_components(graph, directed=False)
    face_label = vertex_label[idx[:, 0]]
    labels, first_face = np.unique(face_label, return_index=True)
    renumber = np.empty(vertex_label.max() + 1, dtype=np.int64)
    renumber[labels[np.argsort(first_face)]] = np.arange(labels.shape[0])
    chart[keep] = renumber[face_label]
    return chart


def split_uv_vertices(face_uv_indices, face_group) -> tuple[np.ndarray, np.ndarray]:
    """Cut the UV layout along the borders of face groups (new seams), so charts never span two groups.

    Args:
        face_uv_indices: F×3 int.
        face_group: F int group per face (e.g. a body part).

    Returns:
        (F×3 new UV indices, T' int64 source UV index of each new UV vertex): a UV vertex
        used by faces of g groups becomes g vertices at the same place.
    """
    face_uv_indices = _as_numpy(face_uv_indices, np.int64)
    face_group = _as_numpy(face_group, np.int64)
    if face_group.shape != (face_uv_indices.shape[0],):
        raise InputError("UV atlas", f"face_group: expected {face_uv_indices.shape[0]} entries, got {face_group.shape}")
    group = np.unique(face_group, return_inverse=True)[1].reshape(-1)
    num_groups = int(group.max()) + 1 if group.size else 1
    key = face_uv_indices * num_groups + group[:, None]
    unique_key, new_index = np.unique(key.reshape(-1), return_inverse=True)
    return new_index.reshape(-1, 3), unique_key // num_groups


def triangle_areas_3d(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas of 3D triangles.

    Args:
        vertices: V×3.
        faces: F×3 int.

    Returns:
        F.
    """
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def chart_areas(area_3d: np.ndarray, area_uv: np.ndarray, chart: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-chart sums of 3D and UV face areas.

    Args:
        area_3d: F 3D face areas.
        area_uv: F unsigned UV face areas.
        chart: F chart ids (−1 = no chart).

    Returns:
        (C 3D areas, C UV areas).
    """
    keep = chart >= 0
    C = int(chart.max()) + 1 if keep.any() else 0
    return (np.bincount(chart[keep], area_3d[keep], minlength=C), np.bincount(chart[keep], area_uv[keep], minlength=C))


def chart_boxes(uvs: np.ndarray, face_uv_indices: np.ndarray, chart: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned UV bounding box of each chart.

    Args:
        uvs: T×2.
        face_uv_indices: F×3.
        chart: F chart ids (−1 = no chart).

    Returns:
        (C×2 lower corners, C×2 upper corners).
    """
    keep = chart >= 0
    C = int(chart.max()) + 1 if keep.any() else 0
    tri = uvs[face_uv_indices[keep]]  # F'×3×2
    lo = np.full((C, 2), np.inf)
    hi = np.full((C, 2), -np.inf)
    np.minimum.at(lo, chart[keep], tri.min(axis=1))
    np.maximum.at(hi, chart[keep], tri.max(axis=1))
    return lo, hi


def uv_coverage(uvs, face_uv_indices, face_mask=None) -> float:
    """Fraction of the unit square covered by the (unmasked) UV triangles, assuming no overlaps.

    Args:
        uvs: T×2.
        face_uv_indices: F×3.
        face_mask: F bool or None.

    Returns:
        Σ |UV area| of the kept faces.
    """
    uvs = _as_numpy(uvs, np.float64)
    face_uv_indices = _as_numpy(face_uv_indices, np.int64)
    keep = _keep_mask(face_uv_indices.shape[0], face_mask)
    return float(np.abs(signed_area_2d(uvs[face_uv_indices[keep]])).sum())


def chart_texel_density(vertices, faces, uvs, face_uv_indices, face_mask=None) -> np.ndarray:
    """Texel density of each chart relative to the whole body.

    Args:
        vertices: V×3 rest mesh; faces: F×3; uvs: T×2; face_uv_indices: F×3; face_mask: F bool.

    Returns:
        C: (UV area / 3D area) of the chart over the same ratio for all charts together; 1
        everywhere after :func:`balance_atlas`, > 1 where a part gets more pixels than its
        share of the surface.
    """
    vertices = _as_numpy(vertices, np.float64)
    faces = _as_numpy(faces, np.int64)
    uvs = _as_numpy(uvs, np.float64)
    face_uv_indices = _as_numpy(face_uv_indices, np.int64)
    chart = find_uv_charts(face_uv_indices, face_mask)
    a3, auv = chart_areas(triangle_areas_3d(vertices, faces), np.abs(signed_area_2d(uvs[face_uv_indices])), chart)
    return (auv / a3) / (auv.sum() / a3.sum())


# --------------------------------------------------------------------------------------------
# Packing: first-fit decreasing-height shelves, global scale by bisection
# --------------------------------------------------------------------------------------------


def shelf_pack(sizes: np.ndarray, padding: float) -> np.ndarray | None:
    """Pack boxes into the unit square on shelves (first fit, decreasing height).

    Each box is grown by ``padding`` (half on each side), so neighbouring charts end up at
    least ``padding`` apart and half of it away from the border.

    Args:
        sizes: C×2 box (width, height).
        padding: gap between boxes, in UV units.

    Returns:
        C×2 lower-left corner of each padded box, or None when they do not fit.
    """
    boxes = sizes + padding
    order = sorted(range(boxes.shape[0]), key=lambda c: (-boxes[c, 1], c))
    corners = np.zeros_like(boxes)
    shelves: list[list[float]] = []  # [y, height, x_used]
    for c in order:
        w, h = boxes[c]
        if w > 1.0:
            return None
        shelf = next((s for s in shelves if s[2] + w <= 1.0), None)
        if shelf is None:
            y = shelves[-1][0] + shelves[-1][1] if shelves else 0.0
            if y + h > 1.0:
                return None
            shelf = [y, h, 0.0]
            shelves.append(shelf)
        corners[c] = (shelf[2], shelf[0])
        shelf[2] += w
    return corners


def largest_packing_scale(sizes: np.ndarray, padding: float, iterations: int = 60) -> tuple[float, np.ndarray]:
    """The largest global scale g at which the boxes g·sizes still shelf-pack into the unit square.

    Args:
        sizes: C×2 box sizes at scale 1.
        padding: gap between boxes (not scaled).
        iterations: bisection steps.

    Returns:
        (g, C×2 padded-box corners at g).
    """
    corners = shelf_pack(np.zeros_like(sizes), padding)
    if corners is None:
        raise InputError("UV atlas", f"padding {padding:g} leaves no room for {sizes.shape[0]} charts")
    # Area bound (padding ignored): no packing can beat it.
    lo, hi = 0.0, 1.0 / np.sqrt(max(float((sizes[:, 0] * sizes[:, 1]).sum()), 1e-300))
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        packed = shelf_pack(sizes * mid, padding)
        if packed is None:
            hi = mid
        else:
            lo, corners = mid, packed
    return lo, corners


def rotate_quarter(points: np.ndarray) -> np.ndarray:
    """Rotate 2D points by +90° about the origin (keeps orientation: no mirroring).

    Args:
        points: N×2.

    Returns:
        N×2 (−y, x).
    """
    return np.stack([-points[:, 1], points[:, 0]], axis=1)


def rotation_choice(sizes: np.ndarray, strategy: str) -> np.ndarray:
    """Which charts a rotation strategy turns by 90°.

    Args:
        sizes: C×2 (width, height).
        strategy: one of :data:`ROTATION_STRATEGIES`.

    Returns:
        C bool.
    """
    if strategy == "tall":
        return sizes[:, 0] > sizes[:, 1]
    if strategy == "flat":
        return sizes[:, 1] > sizes[:, 0]
    return np.zeros(sizes.shape[0], dtype=bool)


# --------------------------------------------------------------------------------------------
# Balancing
# --------------------------------------------------------------------------------------------


@dataclass(eq=False)
class BalancedAtlas:
    """A UV layout with one texel density for every chart.

    Attributes:
        uvs: (T+1)×2 new UV coordinates (T grows where ``face_group`` cut new seams). The
            extra last vertex, at (0, 0), is where every masked face now points, so masked
            faces have zero UV area and get no pixels even if the atlas is later rasterised
            without the mask. UV vertices used by no chart are at (0, 0).
        face_uv_indices: F×3 new UV indices (unmasked faces unchanged unless ``face_group`` cut
            seams; masked faces → the last vertex).
        chart: F chart id per face (−1 for masked faces).
        chart_scale: C density factor sqrt(3D area / UV area) applied to each chart before packing.
        rotated: C bool, charts turned by 90°.
        packing_scale: the global scale g that made the packed charts fit the unit square.
        coverage: fraction of the unit square covered by triangles.
    """

    uvs: np.ndarray
    face_uv_indices: np.ndarray
    chart: np.ndarray
    chart_scale: np.ndarray
    rotated: np.ndarray
    packing_scale: float
    coverage: float

    @property
    def num_charts(self) -> int:
        return int(self.chart_scale.shape[0])


def balance_atlas(
    vertices,
    faces,
    uvs,
    face_uv_indices,
    face_mask=None,
    padding: float = 1.0 / 64,
    allow_rotation: bool = True,
    face_group=None,
) -> BalancedAtlas:
    """Rescale every UV chart to the same texel density and repack them into the unit square.

    Args:
        vertices: V×3 rest mesh (the 3D areas are measured on it).
        faces: F×3 int.
        uvs: T×2 native UV coordinates.
        face_uv_indices: F×3 int.
        face_mask: F bool, False for internal faces (excluded from charts and areas); None = all.
        padding: gap between charts (and half of it to the border) in UV units; k/R is k
            pixels at resolution R, so no two charts touch at resolutions up to k·R.
        allow_rotation: also try packing with charts turned by 90° and keep the best.
        face_group: optional F int group per face (e.g. body part): charts are first cut along
            group borders (:func:`split_uv_vertices`). Balancing works per chart, so a chart
            spanning torso and limbs keeps its internal imbalance unless it is cut; the cuts
            are new seams in the positional map.

    Returns:
        The :class:`BalancedAtlas`; pixels per chart are then ∝ its 3D area, up to the space
        the packing wastes and the pixel quantisation of small charts.
    """
    vertices = _as_numpy(vertices, np.float64)
    faces = _as_numpy(faces, np.int64)
    uvs = _as_numpy(uvs, np.float64)
    face_uv_indices = _as_numpy(face_uv_indices, np.int64)
    face_mask = None if face_mask is None else _as_numpy(face_mask, np.bool_)
    check_uv_inputs(uvs, face_uv_indices, face_mask)
    if faces.shape != face_uv_indices.shape:
        raise InputError("UV atlas", f"faces {faces.shape} and face_uv_indices {face_uv_indices.shape} differ")

    if face_group is not None:
        face_uv_indices, source = split_uv_vertices(face_uv_indices, face_group)
        uvs = uvs[source]
    chart = find_uv_charts(face_uv_indices, face_mask)
    if not (chart >= 0).any():
        raise InputError("UV atlas", "no unmasked faces to pack")
    area_uv = np.abs(signed_area_2d(uvs[face_uv_indices]))
    area_3d, chart_uv_area = chart_areas(triangle_areas_3d(vertices, faces), area_uv, chart)
    if (chart_uv_area <= 0).any():
        empty = np.flatnonzero(chart_uv_area <= 0).tolist()
        raise InputError("UV atlas", f"chart(s) {empty} have zero UV area")
    chart_scale = np.sqrt(area_3d / chart_uv_area)

    lo, hi = chart_boxes(uvs, face_uv_indices, chart)
    centre = 0.5 * (lo + hi)
    sizes = (hi - lo) * chart_scale[:, None]

    strategies = ROTATION_STRATEGIES if allow_rotation else ROTATION_STRATEGIES[:1]
    best = None
    for strategy in strategies:
        rotated = rotation_choice(sizes, strategy)
        oriented = np.where(rotated[:, None], sizes[:, ::-1], sizes)
        g, corners = largest_packing_scale(oriented, padding)
        if best is None or g > best[0] * (1 + 1e-9):
            best = (g, corners, rotated, oriented)
    g, corners, rotated, oriented = best

    new_uvs = place_charts(
        uvs, face_uv_indices, chart, centre, chart_scale * g, rotated, corners + 0.5 * padding + 0.5 * g * oriented
    )
    new_indices = face_uv_indices.copy()
    new_indices[chart < 0] = new_uvs.shape[0] - 1
    return BalancedAtlas(
        uvs=new_uvs,
        face_uv_indices=new_indices,
        chart=chart,
        chart_scale=chart_scale,
        rotated=rotated,
        packing_scale=float(g),
        coverage=uv_coverage(new_uvs, new_indices, chart >= 0),
    )


def place_charts(
    uvs: np.ndarray,
    face_uv_indices: np.ndarray,
    chart: np.ndarray,
    centre: np.ndarray,
    scale: np.ndarray,
    rotated: np.ndarray,
    target: np.ndarray,
) -> np.ndarray:
    """Move every chart's UV vertices: scale about its centre, optionally turn, then translate.

    Args:
        uvs: T×2 native UVs.
        face_uv_indices: F×3.
        chart: F chart ids (−1 = none).
        centre: C×2 native chart box centres.
        scale: C total scale per chart.
        rotated: C bool.
        target: C×2 new chart box centres.

    Returns:
        (T+1)×2 new UVs; vertices of no chart, and the extra last one, at (0, 0).
    """
    keep = chart >= 0
    vertex_chart = np.full(uvs.shape[0], -1, dtype=np.int64)
    vertex_chart[face_uv_indices[keep].reshape(-1)] = np.repeat(chart[keep], 3)
    used = np.flatnonzero(vertex_chart >= 0)
    c = vertex_chart[used]
    local = (uvs[used] - centre[c]) * scale[c, None]
    local = np.where(rotated[c, None], rotate_quarter(local), local)
    out = np.zeros((uvs.shape[0] + 1, 2))
    out[used] = local + target[c]
    return out


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------


def atlas_stats(layout: UVLayout, face_part, part_names) -> dict[str, int]:
    """Valid pixels per body part.

    Args:
        layout: the UV layout.
        face_part: F int part index per face (e.g. the chart, or a body-part label).
        part_names: the name of each part index.

    Returns:
        part name → pixel count, in ``part_names`` order (parts with no pixel included as 0).
    """
    face_part = _as_numpy(face_part, np.int64)
    part = face_part[layout.face_ids]
    if part.size and (part.min() < 0 or part.max() >= len(part_names)):
        raise InputError("atlas stats", f"face_part of valid pixels must lie in [0, {len(part_names)})")
    counts = np.bincount(part, minlength=len(part_names))
    return {name: int(n) for name, n in zip(part_names, counts)}
