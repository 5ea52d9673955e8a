import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from scale_render import rotations


@pytest.fixture
def rotvecs():
    generator = torch.Generator().manual_seed(0)
    v = torch.randn(500, 3, generator=generator, dtype=torch.float64)
    v = v / v.norm(dim=-1, keepdim=True) * torch.rand(500, 1, generator=generator, dtype=torch.float64) * math.pi
    return torch.cat(
        [v, torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[1e-9, 0, 0], [math.pi, 0, 0]], dtype=torch.float64)]
    )


def test_rotvec_to_rotmat_matches_scipy(rotvecs):
    expected = Rotation.from_rotvec(rotvecs.numpy()).as_matrix()
    assert np.allclose(rotations.rotvec_to_rotmat(rotvecs).numpy(), expected, atol=1e-10)


def test_rotmat_to_rotvec_round_trip(rotvecs):
    matrices = rotations.rotvec_to_rotmat(rotvecs)
    back = rotations.rotvec_to_rotmat(rotations.rotmat_to_rotvec(matrices))
    assert torch.allclose(back, matrices, atol=1e-9)


def test_quaternions_match_scipy(rotvecs):
    quat = rotations.rotvec_to_unitquat(rotvecs).numpy()
    expected = Rotation.from_rotvec(rotvecs.numpy()).as_quat()  # (x, y, z, w)
    same = np.minimum(np.abs(quat - expected).max(1), np.abs(quat + expected).max(1))
    assert same.max() < 1e-10
    assert torch.allclose(
        rotations.unitquat_to_rotvec(torch.from_numpy(expected)).double(),
        torch.from_numpy(Rotation.from_quat(expected).as_rotvec()),
        atol=1e-9,
    )


@pytest.mark.parametrize("axes", ["ZYX", "XYZ", "YXZ", "ZXY"])
def test_intrinsic_euler_matches_scipy(axes):
    angles = torch.tensor([[10.0, -35.0, 80.0], [170.0, 5.0, -90.0]], dtype=torch.float64)
    expected = Rotation.from_euler(axes, angles.numpy(), degrees=True).as_matrix()  # upper case = intrinsic
    assert np.allclose(rotations.euler_to_rotmat(axes, angles, degrees=True).numpy(), expected, atol=1e-12)


def test_slerp_halfway_is_the_half_rotation():
    q0 = rotations.rotvec_to_unitquat(torch.zeros(1, 3, dtype=torch.float64))
    q1 = rotations.rotvec_to_unitquat(torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64))
    half = rotations.unitquat_to_rotvec(rotations.slerp_unitquat(q0, q1, torch.tensor([[0.5]], dtype=torch.float64)))
    assert torch.allclose(half, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64), atol=1e-12)
