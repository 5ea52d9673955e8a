"""Retargeting the canonical SMPL 24-joint pose onto Anny's 104-bone rig.

The canonical pose lives in SMPL's rest frame (Y up, facing +Z, T-pose). Anny's rest mesh is
Z up, facing −Y, with arms in an A-pose. A posed Anny bone therefore gets the global rotation

    G_bone = W_s · Aᵀ · C_bone

where W_s is the world rotation of the SMPL joint driving the bone, A the fixed change of axes
(SMPL rest frame → Anny frame: +90° about X) and C_bone the *rest alignment* that turns Anny's
A-pose into a T-pose (identity except along the arms).
"""

from __future__ import annotations

import math

import torch

from scale_render.body.lbs import axis_angle_to_rotmat, chain_rotations, rotation_between
from scale_render.motion.skeleton import JOINT_INDEX, SMPL_PARENTS

SMPL_TO_ANNY: dict[str, tuple[str, ...]] = {
    "pelvis": ("root",),
    "left_hip": ("upperleg01.L",),
    "right_hip": ("upperleg01.R",),
    "spine1": ("spine04",),
    "spine2": ("spine02",),
    "spine3": ("spine01",),
    "left_knee": ("lowerleg01.L",),
    "right_knee": ("lowerleg01.R",),
    "left_ankle": ("foot.L",),
    "right_ankle": ("foot.R",),
    "left_foot": tuple(f"toe{i}-1.L" for i in range(1, 6)),
    "right_foot": tuple(f"toe{i}-1.R" for i in range(1, 6)),
    "neck": ("neck01",),
    "head": ("head",),
    "left_collar": ("clavicle.L",),
    "right_collar": ("clavicle.R",),
    "left_shoulder": ("upperarm01.L",),
    "right_shoulder": ("upperarm01.R",),
    "left_elbow": ("lowerarm01.L",),
    "right_elbow": ("lowerarm01.R",),
    "left_wrist": ("wrist.L",),
    "right_wrist": ("wrist.R",),
    # SMPL's hand joint bends the four fingers; the thumb (finger1) stays with the wrist.
    "left_hand": tuple(f"finger{i}-1.L" for i in range(2, 6)),
    "right_hand": tuple(f"finger{i}-1.R" for i in range(2, 6)),
}
"""SMPL joint → the Anny bones it drives. Other Anny bones follow their parent."""

SMPL_JOINT_ON_ANNY: dict[str, str] = {
    **{joint: bones[0] for joint, bones in SMPL_TO_ANNY.items()},
    "left_foot": "toe3-1.L",
    "right_foot": "toe3-1.R",
    "left_hand": "finger3-1.L",
    "right_hand": "finger3-1.R",
}
"""The Anny bone whose head is the position of each SMPL joint on the Anny body."""

SMPL_REST_TO_ANNY_AXES = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""A: +90° about X. Takes SMPL's rest frame (Y up, facing +Z) to Anny's (Z up, facing −Y)."""

STANDING_ROOT = torch.tensor([math.pi / 2, 0.0, 0.0])
"""Root axis-angle of a person standing upright in the Z-up world (equals A)."""


def driving_joints(bone_names: list[str], bone_parents: list[int]) -> torch.Tensor:
    """The SMPL joint that drives each Anny bone.

    Args:
        bone_names, bone_parents: the Anny rig (parents listed before children).
    Returns:
        J long tensor of SMPL joint indices: a mapped bone takes its joint, any other bone its
        parent's.
    """
    bone_to_joint = {bone: JOINT_INDEX[joint] for joint, bones in SMPL_TO_ANNY.items() for bone in bones}
    drivers: list[int] = []
    for j, name in enumerate(bone_names):
        if name in bone_to_joint:
            drivers.append(bone_to_joint[name])
        elif bone_parents[j] < 0:
            drivers.append(0)
        else:
            drivers.append(drivers[bone_parents[j]])
    return torch.tensor(drivers, dtype=torch.long)


def tpose_alignment(rest_heads: torch.Tensor, bone_names: list[str], bone_parents: list[int]) -> torch.Tensor:
    """Global rotations C that turn Anny's rest A-pose into SMPL's T-pose.

    The upper arm swings up to horizontal (±X) by the smallest rotation; the elbow straightens
    about its own hinge axis (so the forearm's twist is kept); descendants inherit the rotation
    of their nearest aligned ancestor.

    Args:
        rest_heads: J×3 rest positions of the bone heads (Anny frame).
    Returns:
        J×3×3 rotations acting on rest-frame vectors.
    """
    index = {name: j for j, name in enumerate(bone_names)}
    alignment: list[torch.Tensor | None] = [None] * len(bone_names)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        shoulder, elbow, wrist = (index[f"{b}.{side}"] for b in ("upperarm01", "lowerarm01", "wrist"))
        upper = rest_heads[elbow] - rest_heads[shoulder]
        fore = rest_heads[wrist] - rest_heads[elbow]
        lift = rotation_between(upper, torch.tensor([sign, 0.0, 0.0], dtype=rest_heads.dtype))
        alignment[shoulder] = lift
        alignment[elbow] = lift @ rotation_between(fore, upper)
    identity = torch.eye(3, dtype=rest_heads.dtype)
    for j, parent in enumerate(bone_parents):
        if alignment[j] is None:
            alignment[j] = identity if parent < 0 else alignment[parent]
    return torch.stack(alignment)  # type: ignore[arg-type]


def smpl_world_rotations(poses: torch.Tensor) -> torch.Tensor:
    """World rotations W of the 24 SMPL joints.

    Args:
        poses: B×24×3 canonical axis-angle.
    Returns:
        B×24×3×3, each acting on vectors of SMPL's rest frame.
    """
    return chain_rotations(axis_angle_to_rotmat(poses), SMPL_PARENTS)


def anny_global_rotations(
    world_rotations: torch.Tensor, drivers: torch.Tensor, alignment: torch.Tensor
) -> torch.Tensor:
    """G_bone = W_driver · Aᵀ · C_bone.

    Args:
        world_rotations: B×24×3×3 from :func:`smpl_world_rotations`. drivers: J long.
        alignment: J×3×3 from :func:`tpose_alignment`.
    Returns:
        B×J×3×3 global rotations acting on Anny rest-frame vectors.
    """
    axes = SMPL_REST_TO_ANNY_AXES.to(world_rotations)
    return world_rotations[:, drivers] @ (axes.T @ alignment)[None]
