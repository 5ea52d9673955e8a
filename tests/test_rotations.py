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


def test_the_motion_readers_axis_angle_round_trips_through_matrices(rotvecs):
    from scale_render.motion.bvh import rotmat_to_axis_angle

    matrices = rotations.rotvec_to_rotmat(rotvecs[:501]).reshape(167, 3, 3, 3)
    back = rotations.rotvec_to_rotmat(torch.from_numpy(rotmat_to_axis_angle(matrices.numpy())).double())
    assert back.shape == matrices.shape
    assert torch.allclose(back, matrices, atol=1e-6)  # float32 axis-angle


def test_rodrigues_is_differentiable_at_zero():
    rotvec = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    rotations.rotvec_to_rotmat(rotvec).sum().backward()
    assert torch.isfinite(rotvec.grad).all()


@pytest.mark.parametrize("axes", ["ZYX", "XYZ", "YXZ", "ZXY"])
def test_bvh_channels_compose_as_intrinsic_euler_angles(axes):
    from scale_render.motion.bvh import euler_channels_to_rotmat

    angles = np.array([[10.0, -35.0, 80.0], [170.0, 5.0, -90.0]])
    expected = Rotation.from_euler(axes, angles, degrees=True).as_matrix()  # upper case = intrinsic
    assert np.allclose(euler_channels_to_rotmat(angles, axes), expected, atol=1e-12)
