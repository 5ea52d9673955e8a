"""What an outfit is: per frame, the visible surfaces of a clothed body, as textured triangle pieces.

An outfit turns a posed body into a list of :class:`SurfacePiece` (garment meshes and the
uncovered skin), each with *material coordinates* fixed to the cloth (metres, so a pattern keeps
its size) and a pattern function that colours any point from them. Ground truth is then sampled
uniformly by area over all pieces together (:func:`sample_pieces`), so colours stay crisp at any
point density and every visible surface is part of the ground truth.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

import torch

from scale_render.body.base import BodyModel, PosedBody
from scale_render.geometry import face_areas, face_normals, random_barycentrics


def standing_pose(num_frames: int = 1, height: float = 0.93) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference pose garments are built in: all joints at rest, root turned to Z up.
    → (poses F×24×3, trans F×3 with the pelvis ``height`` m above the origin: 0.93 puts the
    feet on the floor, 0 the pelvis at the origin)."""
    poses = torch.zeros(num_frames, 24, 3)
    poses[:, 0, 0] = math.pi / 2
    trans = torch.zeros(num_frames, 3)
    trans[:, 2] = height
    return poses, trans


Pattern = Callable[[torch.Tensor], torch.Tensor]
"""Material coordinates N×2 (metres) → colours N×3 in [0, 1]."""


@dataclass
class SurfacePiece:
    """One visible surface of the clothed body at one frame.

    Attributes:
        name: e.g. ``"skin"``, ``"shirt"``, ``"skirt"``.
        vertices: V×3 world positions. faces: F×3 triangles, oriented outwards (counter-clockwise
            seen from outside, so ``face_normals`` points away from the body).
        material_uv: V×2 coordinates fixed to the material (metres).
        pattern: colours from material coordinates.
    """

    name: str
    vertices: torch.Tensor
    faces: torch.Tensor
    material_uv: torch.Tensor
    pattern: Pattern


class Outfit(ABC):
    """A garment set on a body. Stateful outfits (simulated cloth) reset per sequence.

    Args:
        body: the body model it dresses (rest data is read once in ``__init__``).
    """

    name: str

    def __init__(self, body: BodyModel):
        self.body = body

    def start_sequence(self, poses: torch.Tensor, trans: torch.Tensor, fps: float) -> None:  # noqa: B027 (optional hook)
        """Called before the first frame of a sequence with all its frames (F×24×3, F×3):
        simulated garments settle here (and may look ahead to pre-roll the motion)."""

    @abstractmethod
    def dress(self, posed: PosedBody, frame: int) -> list[SurfacePiece]:
        """The visible surfaces for frame ``frame`` of the current sequence (``posed`` holds one body)."""


def sample_pieces(
    pieces: list[SurfacePiece], num_points: int, generator: torch.Generator | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Points uniformly distributed by area over all pieces.

    Returns:
        (points N×3, unit normals N×3, colours N×3 in [0, 1], piece index N long).
    """
    areas = torch.cat([face_areas(p.vertices, p.faces) for p in pieces])
    owner = torch.cat([torch.full((p.faces.shape[0],), i, dtype=torch.long) for i, p in enumerate(pieces)])
    local = torch.cat([torch.arange(p.faces.shape[0]) for p in pieces])
    chosen = torch.multinomial(areas / areas.sum(), num_points, replacement=True, generator=generator)
    bary = random_barycentrics(num_points, generator)
    points = torch.empty(num_points, 3)
    normals = torch.empty(num_points, 3)
    colors = torch.empty(num_points, 3)
    for i, piece in enumerate(pieces):
        mine = owner[chosen] == i
        if not mine.any():
            continue
        faces = piece.faces[local[chosen[mine]]]
        b = bary[mine][..., None]
        points[mine] = (b * piece.vertices[faces]).sum(1)
        normals[mine] = face_normals(piece.vertices, piece.faces)[local[chosen[mine]]]
        colors[mine] = piece.pattern((b * piece.material_uv[faces]).sum(1)).clamp(0, 1)
    return points, normals, colors, owner[chosen]
