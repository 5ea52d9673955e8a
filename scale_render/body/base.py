"""The one interface every body model offers: canonical pose → posed mesh.

A body model holds rest data (mesh, UV layout, which faces are internal, which body part each
face belongs to) and poses it from the canonical motion format of ``scale_render.motion``
(SMPL 24 joints × axis-angle, pelvis position in a Z-up world).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch

BODY_PARTS: tuple[str, ...] = (
    "head",
    "torso",
    "shoulder.L",
    "shoulder.R",
    "upperarm.L",
    "upperarm.R",
    "forearm.L",
    "forearm.R",
    "hand.L",
    "hand.R",
    "thigh.L",
    "thigh.R",
    "shin.L",
    "shin.R",
    "foot.L",
    "foot.R",
)
"""Coarse body parts used for per-part statistics (pixels per part, point density)."""


@dataclass
class PosedBody:
    """A batch of posed bodies.

    Attributes:
        vertices: B×V×3 posed vertices, world (Z up, metres).
        joints: B×24×3 positions of the SMPL joints on this body.
        root_rotation: B×3×3, the root joint's global rotation as it acts on the model's own rest
            frame; ``R_rootᵀ (x − root_position)`` brings a posed point back to a frame that
            carries no global orientation or translation (the normalisation of the posmap).
        root_position: B×3 world position of the root joint.
    """

    vertices: torch.Tensor
    joints: torch.Tensor
    root_rotation: torch.Tensor
    root_position: torch.Tensor


class BodyModel(ABC):
    """Rest data plus a pose function.

    Attributes (set by subclasses):
        name: ``"anny"`` or ``"smpl"``.
        rest_vertices: V×3 float32 rest mesh in the model's own frame.
        faces: F×3 int64 triangles.
        uvs: T×2 float32 texture coordinates in [0, 1].
        face_uv_indices: F×3 int64 indices into ``uvs`` per triangle corner.
        internal_face_mask: F bool, True for faces inside the body (eyes, mouth cavity, tongue)
            that no camera sees and that the UV map and ground truth must skip.
        face_parts: F int64 index into :data:`BODY_PARTS`.
        bone_names: names of the model's bones (for ``body-info``).
    """

    name: str
    rest_vertices: torch.Tensor
    faces: torch.Tensor
    uvs: torch.Tensor
    face_uv_indices: torch.Tensor
    internal_face_mask: torch.Tensor
    face_parts: torch.Tensor
    bone_names: list[str]

    @abstractmethod
    def pose(self, poses: torch.Tensor, trans: torch.Tensor) -> PosedBody:
        """Pose a batch.

        Args:
            poses: B×24×3 axis-angle (canonical SMPL joints, radians).
            trans: B×3 pelvis world position (metres).
        """

    def root_rotation(self, poses: torch.Tensor) -> torch.Tensor:
        """The root joint's global rotation on the model's rest frame, from poses B×24×3 → B×3×3
        (equals ``pose(...).root_rotation`` without posing the mesh)."""
        from scale_render.rotations import rotvec_to_rotmat

        return rotvec_to_rotmat(poses[:, 0]) @ self.rest_frame_alignment.to(poses)

    rest_frame_alignment: torch.Tensor = torch.eye(3)
    """Rotation from the model's rest frame to SMPL's rest frame (Anny: Aᵀ; SMPL: identity)."""

    def pose_numpy(self, poses: np.ndarray, trans: np.ndarray) -> PosedBody:
        """:meth:`pose` for numpy input (e.g. frames of a :class:`~scale_render.motion.Motion`)."""
        with torch.no_grad():
            return self.pose(torch.as_tensor(poses, dtype=torch.float32), torch.as_tensor(trans, dtype=torch.float32))

    @property
    def num_vertices(self) -> int:
        return int(self.rest_vertices.shape[0])

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def surface_faces(self) -> torch.Tensor:
        """F'×3 faces without the internal ones."""
        return self.faces[~self.internal_face_mask]
