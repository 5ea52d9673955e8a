"""Triangle-mesh geometry on tensors: areas, normals, area-uniform surface samples."""

from __future__ import annotations

import torch


def face_vertices(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Corners of each triangle. vertices: ...×V×3, faces: F×3 → ...×F×3(corner)×3(xyz)."""
    return vertices[..., faces, :]


def face_normals(vertices: torch.Tensor, faces: torch.Tensor, unit: bool = True) -> torch.Tensor:
    """Triangle normals (v1 − v0) × (v2 − v0). ...×V×3 → ...×F×3, unit length unless ``unit=False``
    (then twice the area long)."""
    corners = face_vertices(vertices, faces)
    normals = torch.linalg.cross(corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 0, :])
    return normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12) if unit else normals


def face_areas(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Triangle areas. ...×V×3 → ...×F."""
    return 0.5 * face_normals(vertices, faces, unit=False).norm(dim=-1)


def vertex_normals(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Area-weighted vertex normals. V×3 → V×3 unit."""
    weighted = face_normals(vertices, faces, unit=False)
    normals = torch.zeros_like(vertices)
    for corner in range(3):
        normals.index_add_(0, faces[:, corner], weighted)
    return normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def sample_surface(
    vertices: torch.Tensor, faces: torch.Tensor, num_points: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Points uniformly distributed by area over a mesh.

    Args:
        vertices: V×3. faces: F×3. num_points: N. generator: for reproducible samples.
    Returns:
        (face_ids N long, barycentrics N×3); the points are
        ``(barycentrics[..., None] * vertices[faces[face_ids]]).sum(1)``.
    """
    areas = face_areas(vertices, faces)
    face_ids = torch.multinomial(areas / areas.sum(), num_points, replacement=True, generator=generator)
    return face_ids, random_barycentrics(num_points, generator)


def random_barycentrics(num_points: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """N×3 barycentric coordinates uniformly distributed over a triangle (the square-root trick)."""
    r1 = torch.rand(num_points, generator=generator).sqrt()
    r2 = torch.rand(num_points, generator=generator)
    return torch.stack([1 - r1, r1 * (1 - r2), r1 * r2], dim=-1)


def interpolate(
    values: torch.Tensor, faces: torch.Tensor, face_ids: torch.Tensor, barycentrics: torch.Tensor
) -> torch.Tensor:
    """Barycentric interpolation of per-vertex values. values: ...×V×C → ...×N×C."""
    corners = values[..., faces[face_ids], :]  # ...×N×3×C
    return (barycentrics[..., None] * corners).sum(-2)
