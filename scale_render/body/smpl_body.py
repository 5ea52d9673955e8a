"""SMPL from a model file the user supplies (never shipped: the SMPL licence forbids it).

Reads ``SMPL_*.pkl`` (legacy chumpy pickles, through the restricted unpickler) or ``.npz``
(``np.load(allow_pickle=False)``) and poses it with the project's own LBS (``lbs.py``), including
SMPL's shape and pose blend shapes. No ``smplx`` code is used (it is non-commercial).

Required keys: ``v_template`` V×3, ``f`` F×3, ``weights`` V×24, ``J_regressor`` 24×V (dense or
sparse), ``kintree_table`` 2×24, ``shapedirs`` V×3×S, ``posedirs`` V×3×207. Optional UV keys
(``vt`` T×2 and ``ft`` F×3, as in an SMPL UV ``.obj``) give the UV layout SCALE needs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from scale_render.body.base import BODY_PARTS, BodyModel, PosedBody
from scale_render.body.lbs import pose_skeleton
from scale_render.body.retarget import smpl_world_rotations
from scale_render.errors import InputError
from scale_render.motion.skeleton import NUM_JOINTS, SMPL_JOINTS, SMPL_PARENTS

_JOINT_PART = {
    "pelvis": "torso",
    "spine1": "torso",
    "spine2": "torso",
    "spine3": "torso",
    "neck": "head",
    "head": "head",
    "left_hip": "thigh.L",
    "right_hip": "thigh.R",
    "left_knee": "shin.L",
    "right_knee": "shin.R",
    "left_ankle": "foot.L",
    "right_ankle": "foot.R",
    "left_foot": "foot.L",
    "right_foot": "foot.R",
    "left_collar": "shoulder.L",
    "right_collar": "shoulder.R",
    "left_shoulder": "upperarm.L",
    "right_shoulder": "upperarm.R",
    "left_elbow": "forearm.L",
    "right_elbow": "forearm.R",
    "left_wrist": "hand.L",
    "right_wrist": "hand.R",
    "left_hand": "hand.L",
    "right_hand": "hand.R",
}


def read_smpl_file(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of an SMPL model file, checked for the keys and shapes posing needs."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "SMPL model file not found")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as npz:
                raw = {k: npz[k] for k in npz.files}
        except (ValueError, OSError, EOFError) as err:
            raise InputError(path, f"not a readable .npz without pickled objects ({err})") from None
    elif path.suffix == ".pkl":
        from scale_render.safe_pickle import safe_load_pickle

        raw = safe_load_pickle(path)
        if not isinstance(raw, dict):
            raise InputError(path, f"expected a dict of arrays, got {type(raw).__name__}")
    else:
        raise InputError(path, f"unknown SMPL model format '{path.suffix}': expected .pkl or .npz")
    arrays = {}
    for key in ("v_template", "f", "weights", "J_regressor", "kintree_table", "shapedirs", "posedirs"):
        if key not in raw:
            raise InputError(path, f"missing key '{key}' (not an SMPL model file?)")
        arrays[key] = np.asarray(raw[key])
    for key in ("vt", "ft"):
        if key in raw:
            arrays[key] = np.asarray(raw[key])
    num_vertices = arrays["v_template"].shape[0]
    expected = {
        "v_template": (num_vertices, 3),
        "weights": (num_vertices, NUM_JOINTS),
        "J_regressor": (NUM_JOINTS, num_vertices),
        "kintree_table": (2, NUM_JOINTS),
    }
    for key, shape in expected.items():
        if arrays[key].shape != shape:
            raise InputError(path, f"'{key}': expected shape {shape}, got {arrays[key].shape}")
    if arrays["f"].ndim != 2 or arrays["f"].shape[1] != 3:
        raise InputError(path, f"'f': expected F×3 triangles, got {arrays['f'].shape}")
    if arrays["shapedirs"].shape[:2] != (num_vertices, 3) or arrays["posedirs"].shape != (
        num_vertices,
        3,
        9 * (NUM_JOINTS - 1),
    ):
        raise InputError(path, "'shapedirs'/'posedirs': expected V×3×S and V×3×207")
    parents = arrays["kintree_table"][0].astype(np.int64)
    parents[0] = -1
    if tuple(parents.tolist()) != SMPL_PARENTS:
        raise InputError(path, "'kintree_table': not the SMPL 24-joint tree")
    for key, value in arrays.items():
        if np.issubdtype(value.dtype, np.floating) and not np.isfinite(value).all():
            raise InputError(path, f"'{key}': contains NaN or infinite values")
    return arrays


def pose_feature(local_rotations: torch.Tensor) -> torch.Tensor:
    """SMPL's pose-corrective input: (R_j − I) of the 23 non-root joints, flattened.

    Args:
        local_rotations: B×24×3×3.
    Returns:
        B×207.
    """
    eye = torch.eye(3, dtype=local_rotations.dtype, device=local_rotations.device)
    return (local_rotations[:, 1:] - eye).reshape(local_rotations.shape[0], -1)


class SMPLBody(BodyModel):
    """SMPL posed by the project's LBS.

    Args:
        model_path: the user's SMPL model file. betas: S shape coefficients (default zeros).
    """

    name = "smpl"

    def __init__(self, model_path: str | Path, betas: np.ndarray | None = None):
        arrays = read_smpl_file(model_path)
        self.model_path = str(model_path)
        shapedirs = torch.as_tensor(arrays["shapedirs"], dtype=torch.float32)
        betas_t = torch.zeros(shapedirs.shape[-1]) if betas is None else torch.as_tensor(betas, dtype=torch.float32)
        template = torch.as_tensor(arrays["v_template"], dtype=torch.float32)
        self.rest_vertices = template + shapedirs[..., : betas_t.shape[0]] @ betas_t
        regressor = torch.as_tensor(arrays["J_regressor"], dtype=torch.float32)
        self.rest_joints = regressor @ self.rest_vertices
        self.skin_weights = torch.as_tensor(arrays["weights"], dtype=torch.float32)
        self.posedirs = torch.as_tensor(arrays["posedirs"], dtype=torch.float32).reshape(-1, 207)
        self.faces = torch.as_tensor(arrays["f"].astype(np.int64))
        if "vt" in arrays and "ft" in arrays:
            self.uvs = torch.as_tensor(arrays["vt"], dtype=torch.float32)
            self.face_uv_indices = torch.as_tensor(arrays["ft"].astype(np.int64))
        else:
            self.uvs = torch.zeros(0, 2)
            self.face_uv_indices = torch.zeros(0, 3, dtype=torch.long)
        self.internal_face_mask = torch.zeros(self.faces.shape[0], dtype=torch.bool)
        self.bone_names = list(SMPL_JOINTS)
        joint_parts = torch.tensor([BODY_PARTS.index(_JOINT_PART[j]) for j in SMPL_JOINTS])
        self.face_parts = joint_parts[self.skin_weights[self.faces].sum(1).argmax(1)]

    @property
    def has_uv(self) -> bool:
        return self.uvs.shape[0] > 0

    def pose(self, poses: torch.Tensor, trans: torch.Tensor) -> PosedBody:
        from scale_render.body.lbs import axis_angle_to_rotmat

        local = axis_angle_to_rotmat(poses)
        world = smpl_world_rotations(poses)
        corrected = self.rest_vertices + (pose_feature(local) @ self.posedirs.T).reshape(poses.shape[0], -1, 3)
        vertices, joints = pose_skeleton(world, self.rest_joints, SMPL_PARENTS, trans, corrected, self.skin_weights)
        return PosedBody(vertices=vertices, joints=joints, root_rotation=world[:, 0], root_position=trans)
