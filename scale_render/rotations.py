"""Axis-angle → rotation matrices on tensors, batched and differentiable, for posing the body.

Written here rather than taken from roma because importing roma imports ``torch._dynamo``,
which adds ~0.9 s to every command's start-up. Rotations of motion files and of the viewer's
pose edits are NumPy arrays and go through ``scipy.spatial.transform.Rotation``, which keeps
those commands free of torch.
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
