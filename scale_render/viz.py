"""Pictures for people: shaded bodies and contact sheets of motions."""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image, ImageDraw

from scale_render.geometry import face_normals, interpolate, sample_surface
from smplpix.camera import Camera, frame_bounds
from smplpix.pairs import to_uint8
from smplpix.raster import rasterise_points

SKIN = torch.tensor([0.80, 0.66, 0.56])
LIGHT_DIRECTION = torch.tensor([0.35, -0.8, 0.5])


def shade_lambert(normals: torch.Tensor, albedo: torch.Tensor, camera: Camera) -> torch.Tensor:
    """Two-light Lambert shading (a key light and a head light). normals N×3 unit, albedo 3 or N×3 → N×3 in [0, 1]."""
    key = LIGHT_DIRECTION / LIGHT_DIRECTION.norm()
    head = -camera.R[2]  # towards the camera
    intensity = 0.25 + 0.55 * (normals @ key).clamp_min(0) + 0.35 * (normals @ head).clamp_min(0)
    return (albedo * intensity[:, None]).clamp(0, 1)


def ground_points(
    center_xy: torch.Tensor, half_size: float, spacing: float = 0.01
) -> tuple[torch.Tensor, torch.Tensor]:
    """A checkerboard floor at z = 0 around ``center_xy``: (points N×3, colours N×3)."""
    ticks = torch.arange(-half_size, half_size, spacing)
    x, y = torch.meshgrid(ticks + center_xy[0], ticks + center_xy[1], indexing="ij")
    check = ((torch.floor(x / 0.25) + torch.floor(y / 0.25)) % 2).reshape(-1)
    colors = torch.where(check[:, None] > 0, torch.tensor([0.72, 0.74, 0.78]), torch.tensor([0.58, 0.60, 0.65]))
    points = torch.stack([x.reshape(-1), y.reshape(-1), torch.zeros(x.numel())], dim=-1)
    return points, colors


def shaded_surface_points(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    samples: tuple[torch.Tensor, torch.Tensor],
    albedo: torch.Tensor,
    camera: Camera,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Lambert-shaded surface samples of a mesh, to draw it with a point rasteriser.

    Args:
        vertices: V×3. faces: F×3. samples: (face ids N, barycentrics N×3) from
            :func:`~scale_render.geometry.sample_surface` (reuse them across frames: no flicker).
        albedo: 3, or V×3 per-vertex colours (interpolated). camera: for the head light.
    Returns:
        (points N×3, colours N×3 in [0, 1]).
    """
    face_ids, bary = samples
    points = interpolate(vertices, faces, face_ids, bary)
    if albedo.dim() == 2:
        albedo = interpolate(albedo, faces, face_ids, bary)
    return points, shade_lambert(face_normals(vertices, faces)[face_ids], albedo, camera)


def render_shaded_mesh(
    vertices: torch.Tensor,
    faces: torch.Tensor,
    camera: Camera,
    num_points: int = 400_000,
    floor: bool = True,
    seed: int = 0,
) -> np.ndarray:
    """A shaded picture of a mesh, drawn as dense oriented surface samples through the point z-buffer.

    Args:
        vertices: V×3 world. faces: F×3. camera: the view. num_points: surface samples.
    Returns:
        H×W×3 uint8.
    """
    samples = sample_surface(vertices, faces, num_points, torch.Generator().manual_seed(seed))
    points, colors = shaded_surface_points(vertices, faces, samples, SKIN, camera)
    if floor:
        center = vertices.mean(0)[:2]
        floor_points, floor_colors = ground_points(center, 1.5, 0.008)
        points = torch.cat([points, floor_points])
        colors = torch.cat([colors, floor_colors])
    out = rasterise_points(points, colors, camera, point_size=2.0, background=(1.0, 1.0, 1.0))
    return to_uint8(out.rgb).numpy()


def contact_sheet(
    images: list[np.ndarray], labels: list[str], columns: int = 4, title: str | None = None
) -> Image.Image:
    """Tile equally sized H×W×3 uint8 images into one picture with a caption under each."""
    height, width = images[0].shape[:2]
    rows = (len(images) + columns - 1) // columns
    top = 24 if title else 0
    sheet = Image.new("RGB", (columns * width, top + rows * (height + 18)), "white")
    draw = ImageDraw.Draw(sheet)
    if title:
        draw.text((6, 5), title, fill=(0, 0, 0))
    for i, (image, label) in enumerate(zip(images, labels)):
        x, y = (i % columns) * width, top + (i // columns) * (height + 18)
        sheet.paste(Image.fromarray(image), (x, y))
        draw.text((x + 6, y + height + 3), label, fill=(0, 0, 0))
    return sheet


def motion_contact_sheet(
    body, motion, num_frames: int = 8, size: tuple[int, int] = (240, 320), azimuth_degrees: float = 35.0
) -> Image.Image:
    """Evenly spaced frames of a motion on the shaded body.

    One camera direction and distance for all frames (so sizes compare), following the body
    across the floor; the floor's checks (25 cm) show how far it travelled.
    """
    from pathlib import Path

    frames = np.linspace(0, motion.num_frames - 1, num_frames).round().astype(int)
    posed = body.pose_numpy(motion.poses[frames], motion.trans[frames])
    vertices = posed.vertices
    lo, hi = vertices.min(1).values, vertices.max(1).values  # per frame, F×3
    lo[:, 2] = lo[:, 2].clamp(max=0.0)
    half = ((hi - lo) / 2).max(0).values  # the largest extent of any frame, per axis
    images = []
    for f, v in enumerate(vertices):
        centre = (lo[f] + hi[f]) / 2
        camera = frame_bounds(
            centre - half,
            centre + half,
            size[0],
            size[1],
            azimuth_degrees=azimuth_degrees,
            elevation_degrees=12.0,
            margin=1.02,
        )
        images.append(render_shaded_mesh(v, body.surface_faces, camera))
    labels = [
        f"frame {f}  t={f / motion.fps:.2f}s  pelvis ({motion.trans[f, 0]:+.2f}, {motion.trans[f, 1]:+.2f}) m"
        for f in frames
    ]
    title = f"{Path(motion.source).name}: {motion.num_frames} frames at {motion.fps:g} fps, {body.name} body"
    return contact_sheet(images, labels, columns=4, title=title)
