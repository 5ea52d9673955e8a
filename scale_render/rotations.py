"""Rotation conversions on tensors (axis-angle, matrices, unit quaternions, Euler angles).

Written here rather than taken from roma because importing roma imports ``torch._dynamo``,
which adds ~0.9 s to every command's start-up. Quaternions are (x, y, z, w), as in roma.
"""

from __future__ import annotations

import torch


def rotvec_to_rotmat(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. ``rotvec``: ...×3 (radians) → ...×3×3."""
    angle = rotvec.norm(dim=-1, keepdim=True)[..., None]  # ...×1×1
    small = angle < 1e-6
    safe = torch.where(small, torch.ones_like(angle), angle)
    x, y, z = rotvec.unbind(-1)
    zeros = torch.zeros_like(x)
    skew = torch.stack([zeros, -z, y, z, zeros, -x, -y, x, zeros], dim=-1).reshape(*rotvec.shape[:-1], 3, 3)
    # Taylor expansions keep the small-angle case exact and differentiable.
    a = torch.where(small, 1 - angle**2 / 6, torch.sin(safe) / safe)
    b = torch.where(small, 0.5 - angle**2 / 24, (1 - torch.cos(safe)) / safe**2)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(skew)
    return eye + a * skew + b * (skew @ skew)


def rotmat_to_unitquat(rotmat: torch.Tensor) -> torch.Tensor:
    """...×3×3 rotation matrices → ...×4 unit quaternions (x, y, z, w), w ≥ 0 (Shepperd's method)."""
    m = rotmat
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    diag = torch.stack([m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], trace], dim=-1)
    best = diag.argmax(-1)
    candidates = torch.stack(
        [
            torch.stack(
                [
                    1 + 2 * m[..., 0, 0] - trace,
                    m[..., 1, 0] + m[..., 0, 1],
                    m[..., 2, 0] + m[..., 0, 2],
                    m[..., 2, 1] - m[..., 1, 2],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] + m[..., 0, 1],
                    1 + 2 * m[..., 1, 1] - trace,
                    m[..., 2, 1] + m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 2, 0] + m[..., 0, 2],
                    m[..., 2, 1] + m[..., 1, 2],
                    1 + 2 * m[..., 2, 2] - trace,
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1], 1 + trace], -1
            ),
        ],
        dim=-2,
    )  # ...×4×4, row i is the well-conditioned formula when diag[i] is largest
    quat = torch.gather(candidates, -2, best[..., None, None].expand(*best.shape, 1, 4))[..., 0, :]
    quat = quat / quat.norm(dim=-1, keepdim=True)
    return torch.where(quat[..., 3:] < 0, -quat, quat)


def unitquat_to_rotvec(quat: torch.Tensor) -> torch.Tensor:
    """...×4 unit quaternions (x, y, z, w) → ...×3 axis-angle with angle in [0, π]."""
    quat = torch.where(quat[..., 3:] < 0, -quat, quat)
    xyz, w = quat[..., :3], quat[..., 3]
    sin_half = xyz.norm(dim=-1)
    angle = 2 * torch.atan2(sin_half, w)
    small = sin_half < 1e-7
    scale = torch.where(small, 2 / w.clamp_min(1e-12), angle / torch.where(small, torch.ones_like(sin_half), sin_half))
    return xyz * scale[..., None]


def rotvec_to_unitquat(rotvec: torch.Tensor) -> torch.Tensor:
    """...×3 axis-angle → ...×4 unit quaternions (x, y, z, w)."""
    angle = rotvec.norm(dim=-1, keepdim=True)
    small = angle < 1e-6
    safe = torch.where(small, torch.ones_like(angle), angle)
    scale = torch.where(small, 0.5 - angle**2 / 48, torch.sin(safe / 2) / safe)
    return torch.cat([rotvec * scale, torch.cos(angle / 2)], dim=-1)


def rotmat_to_rotvec(rotmat: torch.Tensor) -> torch.Tensor:
    """...×3×3 → ...×3 axis-angle (through quaternions, stable near 0 and π)."""
    return unitquat_to_rotvec(rotmat_to_unitquat(rotmat))


def axis_rotmat(axis: str, angle: torch.Tensor) -> torch.Tensor:
    """Rotation about a coordinate axis. ``axis`` in 'xyz' (either case), ``angle``: ... radians → ...×3×3."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    rows = {
        "x": (one, zero, zero, zero, c, -s, zero, s, c),
        "y": (c, zero, s, zero, one, zero, -s, zero, c),
        "z": (c, -s, zero, s, c, zero, zero, zero, one),
    }[axis.lower()]
    return torch.stack(rows, dim=-1).reshape(*angle.shape, 3, 3)


def euler_to_rotmat(axes: str, angles: torch.Tensor, degrees: bool = False) -> torch.Tensor:
    """Intrinsic Euler angles: R = R_axes[0](a0) · R_axes[1](a1) · ...

    Args:
        axes: e.g. ``"ZYX"`` (the order of a BVH CHANNELS line). angles: ...×len(axes).
    Returns:
        ...×3×3.
    """
    if degrees:
        angles = torch.deg2rad(angles)
    result = axis_rotmat(axes[0], angles[..., 0])
    for i in range(1, len(axes)):
        result = result @ axis_rotmat(axes[i], angles[..., i])
    return result


def slerp_unitquat(q0: torch.Tensor, q1: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Shortest-arc spherical interpolation. q0, q1: ...×4; weight: broadcastable to ...×1 in [0, 1]."""
    q1 = torch.where((q0 * q1).sum(-1, keepdim=True) < 0, -q1, q1)
    dot = (q0 * q1).sum(-1, keepdim=True).clamp(-1.0, 1.0)
    theta = torch.acos(dot)
    sin_theta = torch.sin(theta)
    near = sin_theta < 1e-6
    safe = torch.where(near, torch.ones_like(sin_theta), sin_theta)
    a = torch.where(near, 1 - weight, torch.sin((1 - weight) * theta) / safe)
    b = torch.where(near, weight, torch.sin(weight * theta) / safe)
    q = a * q0 + b * q1
    return q / q.norm(dim=-1, keepdim=True)
