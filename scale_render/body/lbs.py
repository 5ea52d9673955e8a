"""Linear blend skinning, one small step per function (the smplx ``lbs.py`` layout).

Every body model of the project (Anny, SMPL) is posed by these functions: the models differ only
in how they turn a canonical pose into per-bone *global* rotations (see ``retarget.py``).
Shapes: B batch, J bones/joints, V vertices.
"""

from __future__ import annotations

import torch

from scale_render import rotations


def axis_angle_to_rotmat(axis_angle: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula.

    Args:
        axis_angle: ...×3 rotation vectors (radians).
    Returns:
        ...×3×3 rotation matrices.
    """
    return rotations.rotvec_to_rotmat(axis_angle)


def chain_rotations(local_rotations: torch.Tensor, parents: list[int] | tuple[int, ...]) -> torch.Tensor:
    """Compose local rotations down a kinematic tree into global ones.

    Args:
        local_rotations: B×J×3×3, each relative to its parent. parents: J ints, -1 for the root,
            every parent listed before its children.
    Returns:
        B×J×3×3 global rotations G_j = G_parent(j) · R_j.
    """
    globals_ = [local_rotations[:, 0]]
    for j in range(1, len(parents)):
        globals_.append(globals_[parents[j]] @ local_rotations[:, j])
    return torch.stack(globals_, dim=1)


def posed_joint_positions(
    global_rotations: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: list[int] | tuple[int, ...],
    root_position: torch.Tensor,
) -> torch.Tensor:
    """Forward kinematics for joint positions: each joint hangs off its parent's posed frame.

    Args:
        global_rotations: B×J×3×3. rest_joints: J×3 (or B×J×3) rest positions of the joints.
        parents: J ints. root_position: B×3 where the root joint goes.
    Returns:
        B×J×3 posed joint positions p_j = p_parent + G_parent (r_j − r_parent).
    """
    batch = global_rotations.shape[0]
    rest = rest_joints.expand(batch, -1, -1) if rest_joints.dim() == 3 else rest_joints[None].expand(batch, -1, -1)
    posed = [root_position]
    for j in range(1, len(parents)):
        p = parents[j]
        offset = rest[:, j] - rest[:, p]
        posed.append(posed[p] + (global_rotations[:, p] @ offset[..., None])[..., 0])
    return torch.stack(posed, dim=1)


def skinning_transforms(
    global_rotations: torch.Tensor, rest_joints: torch.Tensor, posed_joints: torch.Tensor
) -> torch.Tensor:
    """Per-joint rigid transforms that carry rest-space points to posed space.

    Args:
        global_rotations: B×J×3×3. rest_joints: J×3 or B×J×3. posed_joints: B×J×3.
    Returns:
        B×J×3×4 transforms [G_j | p_j − G_j r_j].
    """
    rest = rest_joints if rest_joints.dim() == 3 else rest_joints[None]
    translation = posed_joints - (global_rotations @ rest[..., None])[..., 0]
    return torch.cat([global_rotations, translation[..., None]], dim=-1)


def blend_vertices(rest_vertices: torch.Tensor, skin_weights: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning.

    Args:
        rest_vertices: V×3 or B×V×3. skin_weights: V×J dense, rows summing to 1.
        transforms: B×J×3×4 from :func:`skinning_transforms`.
    Returns:
        B×V×3 posed vertices Σ_j w_vj (A_j · [v; 1]).
    """
    batch, num_joints = transforms.shape[:2]
    blended = (skin_weights @ transforms.reshape(batch, num_joints, 12)).reshape(batch, -1, 3, 4)
    rest = rest_vertices if rest_vertices.dim() == 3 else rest_vertices[None]
    return (blended[..., :3] @ rest[..., None])[..., 0] + blended[..., 3]


def pose_skeleton(
    global_rotations: torch.Tensor,
    rest_joints: torch.Tensor,
    parents,
    root_position: torch.Tensor,
    rest_vertices: torch.Tensor,
    skin_weights: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward kinematics then skinning.

    Returns:
        (vertices B×V×3, posed joints B×J×3).
    """
    posed_joints = posed_joint_positions(global_rotations, rest_joints, parents, root_position)
    transforms = skinning_transforms(global_rotations, rest_joints, posed_joints)
    return blend_vertices(rest_vertices, skin_weights, transforms), posed_joints


def rotation_between(source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The smallest rotation that turns direction ``source`` into direction ``target``.

    Args:
        source, target: ...×3 (need not be unit length; not opposite).
    Returns:
        ...×3×3.
    """
    a = source / source.norm(dim=-1, keepdim=True)
    b = target / target.norm(dim=-1, keepdim=True)
    axis = torch.cross(a, b, dim=-1)
    sin = axis.norm(dim=-1, keepdim=True)
    cos = (a * b).sum(-1, keepdim=True)
    angle = torch.atan2(sin, cos)
    unit_axis = axis / sin.clamp_min(1e-12)
    return rotations.rotvec_to_rotmat(unit_axis * angle)
