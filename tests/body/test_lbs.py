import math

import torch

from scale_render.body.lbs import (
    blend_vertices,
    chain_rotations,
    pose_skeleton,
    posed_joint_positions,
    rotation_between,
    skinning_transforms,
)
from scale_render.rotations import rotvec_to_rotmat

PARENTS = (-1, 0, 1)
REST_JOINTS = torch.tensor([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0]])


def test_identity_pose_returns_rest_mesh():
    rest = torch.randn(50, 3)
    weights = torch.softmax(torch.randn(50, 3), dim=1)
    rotations = torch.eye(3).expand(2, 3, 3, 3)
    vertices, joints = pose_skeleton(rotations, REST_JOINTS, PARENTS, torch.zeros(2, 3), rest, weights)
    assert torch.allclose(vertices, rest.expand(2, -1, -1), atol=1e-6)
    assert torch.allclose(joints, REST_JOINTS.expand(2, -1, -1), atol=1e-6)


def test_bending_middle_joint_moves_only_the_child_segment():
    local = torch.eye(3).repeat(1, 3, 1, 1)
    local[0, 1] = rotvec_to_rotmat(torch.tensor([0.0, 0.0, math.pi / 2]))
    rotations = chain_rotations(local, PARENTS)
    joints = posed_joint_positions(rotations, REST_JOINTS, PARENTS, torch.zeros(1, 3))
    # the second segment (joint 1 → 2) turns 90° about Z: +Y becomes −X
    assert torch.allclose(joints[0, 2], torch.tensor([-1.0, 1.0, 0.0]), atol=1e-6)
    rest = torch.tensor([[0.1, 0.5, 0.0], [0.0, 1.5, 0.0]])
    weights = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    transforms = skinning_transforms(rotations, REST_JOINTS, joints)
    posed = blend_vertices(rest, weights, transforms)[0]
    assert torch.allclose(posed[0], rest[0], atol=1e-6)
    assert torch.allclose(posed[1], torch.tensor([-0.5, 1.0, 0.0]), atol=1e-6)


def test_root_translation_and_rotation_are_rigid():
    rest = torch.randn(30, 3)
    weights = torch.softmax(torch.randn(30, 3), dim=1)
    root = rotvec_to_rotmat(torch.tensor([[0.3, -1.0, 0.4]]))
    rotations = root[:, None].expand(1, 3, 3, 3)
    shift = torch.tensor([[1.0, 2.0, 3.0]])
    vertices, _ = pose_skeleton(rotations, REST_JOINTS, PARENTS, shift, rest, weights)
    assert torch.allclose(vertices[0], rest @ root[0].T + shift, atol=1e-5)


def test_rotation_between_turns_source_into_target():
    source, target = torch.randn(100, 3), torch.randn(100, 3)
    rotation = rotation_between(source, target)
    turned = (rotation @ source[..., None])[..., 0]
    cos = torch.nn.functional.cosine_similarity(turned, target, dim=-1)
    assert (cos > 1 - 1e-5).all()
    assert torch.allclose(rotation @ rotation.transpose(-1, -2), torch.eye(3).expand(100, 3, 3), atol=1e-5)
