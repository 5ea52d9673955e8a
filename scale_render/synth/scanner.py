"""What a body scanner sees: the part of a clothed body's surfaces visible from around it.

A scan (CAPE's 4D scans, a user's photogrammetry) holds only the outer surface: the legs under a
skirt or the trousers under a jacket's hem are never seen. Sampling every piece of an outfit by
area would put those hidden layers into the ground truth, and SCALE would learn to paint leg
points where the picture shows a skirt. :func:`scanned_points` keeps the samples that a ring of
orthographic cameras (like a scanner's) sees: each view z-buffers the outfit's triangles and
keeps the points within a few millimetres of the nearest one.
"""

from __future__ import annotations

import math

import torch

SCAN_ELEVATIONS_DEG = (-10.0, 35.0)
"""Camera heights of the virtual scanner (degrees above the horizon); one camera looks straight down."""

SCAN_AZIMUTHS = 8
"""Cameras per height, evenly around the body."""

SCAN_CELL = 0.004
"""Z-buffer pixel (m), under half a triangle of the clothed body's meshes."""

SCAN_TOLERANCE = 0.002
"""How far behind the surface nearest the camera a point still counts as that surface (m): well
under the gap between a skirt and the thigh under it."""

SCAN_GRAZING_COS = 0.2
"""A view more than ~78° from a point's normal does not count as seeing it."""


def scanner_directions(
    azimuths: int = SCAN_AZIMUTHS, elevations_deg: tuple[float, ...] = SCAN_ELEVATIONS_DEG
) -> torch.Tensor:
    """Viewing directions of the virtual scanner (from each camera towards the body, Z up).

    Returns:
        D×3 unit vectors, D = azimuths × len(elevations_deg) + 1 (the last looks straight down).
    """
    views = []
    for elevation in elevations_deg:
        e = math.radians(elevation)
        for k in range(azimuths):
            a = 2 * math.pi * k / azimuths
            # a camera above the horizon looks down: its view direction has a negative z
            views.append((-math.cos(e) * math.cos(a), -math.cos(e) * math.sin(a), -math.sin(e)))
    views.append((0.0, 0.0, -1.0))
    return torch.tensor(views)


def view_basis(direction: torch.Tensor) -> torch.Tensor:
    """An orthonormal frame whose third axis is ``direction`` (3,) → 3×3 rows (right, up, forward)."""
    helper = torch.tensor([0.0, 0.0, 1.0]) if abs(float(direction[2])) < 0.9 else torch.tensor([1.0, 0.0, 0.0])
    right = torch.linalg.cross(helper, direction)
    right = right / right.norm()
    up = torch.linalg.cross(direction, right)
    return torch.stack([right, up, direction])


def rasterise_depth(projected: torch.Tensor, faces: torch.Tensor, cell: float) -> tuple[torch.Tensor, ...]:
    """A z-buffer of triangles seen orthographically: per pixel the nearest triangle's plane.

    Args:
        projected: V×3 vertices in view coordinates (x, y on the image, depth; all ≥ 0, m).
        faces: F×3 triangles. cell: pixel size (m).
    Returns:
        (depth H×W at the pixel centres, inf where no triangle covers one; gradient H×W×2, the
        depth's slope across the image of the triangle seen there).
    """
    height, width = (projected[:, :2].max(0).values / cell).long().tolist()
    height, width = height + 2, width + 2
    corners = projected[faces]  # F×3×3
    a, ab, ac = corners[:, 0], corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    det = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]
    keep = det.abs() > 1e-12  # edge-on triangles cover no pixel centre
    a, ab, ac, det = a[keep], ab[keep], ac[keep], det[keep]
    # the plane's depth slope: [ab; ac]_xy · g = (Δz_ab, Δz_ac)
    gradient = torch.stack(
        [(ab[:, 2] * ac[:, 1] - ac[:, 2] * ab[:, 1]) / det, (ac[:, 2] * ab[:, 0] - ab[:, 2] * ac[:, 0]) / det], 1
    )
    xy = corners[keep][..., :2]
    low = torch.floor(xy.min(1).values / cell - 0.5).long() + 1  # first pixel whose centre may be inside
    extent = torch.floor(xy.max(1).values / cell - 0.5).long() - low + 1
    depth = torch.full((height * width,), math.inf)
    pixels, depths, owners = [], [], []
    longest = extent.max(1).values
    for k in (2**i for i in range(max(1, int(longest.max())).bit_length() + 1)):
        # triangles in buckets of their pixel extent, so big ones do not make small ones scan far
        mine = torch.nonzero((longest <= k) & (longest > k // 2)).squeeze(1)
        if mine.numel() == 0:
            continue
        steps = torch.arange(k)
        offsets = torch.cartesian_prod(steps, steps)  # O×2
        pixel = low[mine, None, :] + offsets[None]  # m×O×2
        centre = (pixel.to(projected.dtype) + 0.5) * cell - a[mine, None, :2]
        u = (centre[..., 0] * ac[mine, None, 1] - centre[..., 1] * ac[mine, None, 0]) / det[mine, None]
        v = (centre[..., 1] * ab[mine, None, 0] - centre[..., 0] * ab[mine, None, 1]) / det[mine, None]
        inside = (u >= 0) & (v >= 0) & (u + v <= 1) & (pixel[..., 0] < height) & (pixel[..., 1] < width)
        z = a[mine, None, 2] + (centre * gradient[mine, None]).sum(-1)
        pixels.append((pixel[..., 0] * width + pixel[..., 1])[inside])
        depths.append(z[inside])
        owners.append(mine[:, None].expand_as(z)[inside])
    pixel, z, owner = torch.cat(pixels), torch.cat(depths), torch.cat(owners)
    depth.scatter_reduce_(0, pixel, z, "amin")
    nearest_gradient = torch.zeros(height * width, 2)
    at_min = z == depth[pixel]
    nearest_gradient[pixel[at_min]] = gradient[owner[at_min]]
    return depth.view(height, width), nearest_gradient.view(height, width, 2)


def visible_in_view(
    points: torch.Tensor,
    normals: torch.Tensor,
    vertices: torch.Tensor,
    faces: torch.Tensor,
    direction: torch.Tensor,
    cell: float = SCAN_CELL,
    tolerance: float = SCAN_TOLERANCE,
) -> torch.Tensor:
    """Which points on a set of triangles an orthographic camera looking along ``direction`` sees.

    A point is seen when it faces the camera and lies within ``tolerance`` of the nearest
    triangle's plane at the point (the z-buffer's pixel holds that plane, so a surface seen at an
    angle does not hide itself across a pixel).

    Args:
        points, normals: N×3 points on the surfaces and their unit normals (outwards, m).
        vertices, faces: V×3, F×3 every surface of the scene, one mesh.
        direction: 3 unit view direction.
    Returns:
        N bool.
    """
    basis = view_basis(direction)
    projected = vertices @ basis.T
    origin = projected.min(0).values - cell
    depth, gradient = rasterise_depth(projected - origin, faces, cell)
    query = points @ basis.T - origin
    ij = torch.floor(query[:, :2] / cell).long()
    ij[:, 0].clamp_(0, depth.shape[0] - 1)
    ij[:, 1].clamp_(0, depth.shape[1] - 1)
    centre = (ij.to(query.dtype) + 0.5) * cell
    surface = depth[ij[:, 0], ij[:, 1]] + ((query[:, :2] - centre) * gradient[ij[:, 0], ij[:, 1]]).sum(1)
    facing = -(normals @ direction)  # cos of the angle between the normal and the way to the camera
    return (facing > SCAN_GRAZING_COS) & ~(query[:, 2] > surface + tolerance)


def visible_from_scanner(
    points: torch.Tensor,
    normals: torch.Tensor,
    vertices: torch.Tensor,
    faces: torch.Tensor,
    directions: torch.Tensor | None = None,
    tolerance: float = SCAN_TOLERANCE,
) -> torch.Tensor:
    """Which points (N×3, normals N×3) on a scene of triangles (V×3, F×3) at least one of the
    scanner's views (D×3, :func:`scanner_directions` by default) sees → N bool."""
    directions = scanner_directions() if directions is None else directions
    seen = torch.zeros(points.shape[0], dtype=torch.bool)
    for direction in directions:
        seen |= visible_in_view(points, normals, vertices, faces, direction, tolerance=tolerance)
    return seen


def scene_mesh(pieces) -> tuple[torch.Tensor, torch.Tensor]:
    """The pieces of an outfit as one mesh: (vertices V×3, faces F×3)."""
    vertices, faces, offset = [], [], 0
    for piece in pieces:
        vertices.append(piece.vertices)
        faces.append(piece.faces + offset)
        offset += piece.vertices.shape[0]
    return torch.cat(vertices), torch.cat(faces)


def scanned_points(pieces, num_points: int, generator: torch.Generator | None = None) -> tuple[torch.Tensor, ...]:
    """``num_points`` samples uniform by area over what the scanner sees of an outfit's pieces.

    Four times as many candidates as needed are drawn over all surfaces (a clothed body hides
    well under half of its surface), and ``num_points`` of those seen are kept at random.

    Returns:
        Like :func:`~scale_render.synth.outfit.sample_pieces`: (points, normals, colours, piece
        index), ``num_points`` rows each.
    """
    from scale_render.synth.outfit import sample_pieces

    candidates = sample_pieces(pieces, 4 * num_points, generator)
    seen = torch.nonzero(visible_from_scanner(candidates[0], candidates[1], *scene_mesh(pieces))).squeeze(1)
    if seen.numel() < num_points:
        raise ValueError(
            f"the scanner sees {seen.numel()} of {4 * num_points} candidate points, fewer than {num_points}"
        )
    chosen = seen[torch.randperm(seen.numel(), generator=generator)[:num_points]]
    return tuple(t[chosen] for t in candidates)
