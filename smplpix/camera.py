"""Pinhole cameras: intrinsics, look-at extrinsics, turntable orbits, framing a bounding box.

Convention (OpenCV): camera x right, y down, z forward; a world point X maps to camera
coordinates ``R X + t`` and to pixels ``K (R X + t)`` after division by z. Continuous pixel
coordinates: pixel column i covers [i, i + 1), so its centre is at i + 0.5 (row 0 at the top).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass
class Camera:
    """A pinhole camera.

    Attributes:
        K: 3×3 intrinsics (fx, fy, cx, cy in pixels). R: 3×3 world→camera rotation.
        t: 3 world→camera translation. width, height: image size in pixels.
    """

    K: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    width: int
    height: int

    def to_camera(self, points: torch.Tensor) -> torch.Tensor:
        """World points N×3 → camera coordinates N×3 (z = depth along the view axis)."""
        return points @ self.R.T + self.t

    def project(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """World points N×3 → (pixel coordinates N×2 continuous, depth N). Depth ≤ 0 is behind."""
        cam = self.to_camera(points)
        z = cam[:, 2]
        safe = torch.where(z.abs() < 1e-9, torch.full_like(z, 1e-9), z)
        uv = (cam[:, :2] / safe[:, None]) @ self.K[:2, :2].T + self.K[:2, 2]
        return uv, z

    def resized(self, width: int, height: int) -> "Camera":
        """The same view at another image size (intrinsics scaled; pixel centres stay consistent)."""
        scale = torch.tensor([[width / self.width], [height / self.height], [1.0]])
        return Camera(self.K * scale, self.R, self.t, width, height)

    @property
    def center(self) -> torch.Tensor:
        """Camera position in the world (3)."""
        return -self.R.T @ self.t


def normal_colors(normals: torch.Tensor, camera: "Camera", viewer_frame: bool = False) -> torch.Tensor:
    """Unit normals N×3 (world) → colours (n + 1) / 2 of the normals in the camera frame: OpenCV's
    axes (x right, y down, z forward; the renderer's ``normals`` colour source), or with
    ``viewer_frame`` the usual normal-map look (x right → red, y up → green, towards the camera →
    blue)."""
    n_cam = normals @ camera.R.T
    if viewer_frame:
        n_cam = n_cam * torch.tensor([1.0, -1.0, -1.0])
    return (n_cam + 1) / 2


def intrinsics(width: int, height: int, fov_y_degrees: float = 30.0) -> torch.Tensor:
    """3×3 intrinsics with square pixels and the principal point at the image centre."""
    f = 0.5 * height / math.tan(math.radians(fov_y_degrees) / 2)
    return torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


def look_at(
    eye: torch.Tensor, target: torch.Tensor, up: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """World→camera (R 3×3, t 3) for a camera at ``eye`` looking at ``target``; ``up`` defaults to +Z."""
    up = torch.tensor([0.0, 0.0, 1.0]) if up is None else up
    forward = target - eye
    forward = forward / forward.norm()
    right = torch.linalg.cross(forward, up)
    right = right / right.norm()
    down = torch.linalg.cross(forward, right)
    R = torch.stack([right, down, forward])
    return R, -R @ eye


def orbit_camera(
    center: torch.Tensor,
    distance: float,
    width: int,
    height: int,
    azimuth_degrees: float = 0.0,
    elevation_degrees: float = 5.0,
    fov_y_degrees: float = 30.0,
) -> Camera:
    """A camera ``distance`` from ``center`` (3), looking at it from an azimuth and elevation.

    Azimuth 0 looks at the front of a body facing −Y (the camera sits on −Y); positive azimuth
    turns the camera counter-clockwise seen from above.
    """
    az, el = math.radians(azimuth_degrees), math.radians(elevation_degrees)
    direction = torch.tensor([math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
    R, t = look_at(center + distance * direction, center)
    return Camera(intrinsics(width, height, fov_y_degrees), R, t, width, height)


def frame_bounds(
    bounds_min: torch.Tensor,
    bounds_max: torch.Tensor,
    width: int,
    height: int,
    azimuth_degrees: float = 0.0,
    elevation_degrees: float = 5.0,
    fov_y_degrees: float = 30.0,
    margin: float = 1.1,
) -> Camera:
    """A camera that orbits the box centre and fits the whole box in view (see :func:`orbit_camera`).

    The distance makes the box's bounding sphere fit the narrower field of view, times ``margin``.
    """
    center = (bounds_min + bounds_max) / 2
    radius = float((bounds_max - bounds_min).norm() / 2)
    K = intrinsics(width, height, fov_y_degrees)
    fov_x = 2 * math.atan(width / (2 * float(K[0, 0])))
    half_fov = min(math.radians(fov_y_degrees), fov_x) / 2
    return orbit_camera(
        center, margin * radius / math.sin(half_fov), width, height, azimuth_degrees, elevation_degrees, fov_y_degrees
    )


def turntable(
    bounds_min: torch.Tensor, bounds_max: torch.Tensor, width: int, height: int, num_views: int, **kwargs
) -> list[Camera]:
    """``num_views`` cameras evenly spaced over a full turn around the box."""
    return [
        frame_bounds(bounds_min, bounds_max, width, height, azimuth_degrees=360.0 * i / num_views, **kwargs)
        for i in range(num_views)
    ]
