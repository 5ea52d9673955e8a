"""SMPL from a user-supplied file: reading (.npz and legacy .pkl), refusing bad files, posing."""

import math
import pickle

import numpy as np
import pytest
import torch

from scale_render.body.smpl_body import SMPLBody, read_smpl_file
from scale_render.errors import InputError
from scale_render.motion.skeleton import JOINT_INDEX as J
from tests.body.smpl_fixture import synthetic_smpl_arrays, write_smpl_npz, write_smpl_pkl

REST_JOINTS = np.array(
    [
        [0, 0, 0],
        [0.08, -0.08, 0],
        [-0.08, -0.08, 0],
        [0, 0.1, 0],
        [0.1, -0.45, 0],
        [-0.1, -0.45, 0],
        [0, 0.25, 0],
        [0.1, -0.85, 0],
        [-0.1, -0.85, 0],
        [0, 0.3, 0],
        [0.1, -0.9, 0.1],
        [-0.1, -0.9, 0.1],
        [0, 0.5, 0],
        [0.08, 0.42, 0],
        [-0.08, 0.42, 0],
        [0, 0.6, 0],
        [0.18, 0.42, 0],
        [-0.18, 0.42, 0],
        [0.45, 0.42, 0],
        [-0.45, 0.42, 0],
        [0.7, 0.42, 0],
        [-0.7, 0.42, 0],
        [0.78, 0.42, 0],
        [-0.78, 0.42, 0],
    ],
    dtype=np.float64,
)


@pytest.fixture
def smpl_arrays():
    return synthetic_smpl_arrays(REST_JOINTS)


def test_npz_and_pkl_give_the_same_body(tmp_path, smpl_arrays):
    a = SMPLBody(write_smpl_npz(tmp_path / "m.npz", smpl_arrays))
    b = SMPLBody(write_smpl_pkl(tmp_path / "m.pkl", smpl_arrays))
    poses = 0.5 * torch.randn(3, 24, 3)
    trans = torch.randn(3, 3)
    assert torch.allclose(a.pose(poses, trans).vertices, b.pose(poses, trans).vertices, atol=1e-6)
    assert a.has_uv and a.uvs.shape[0] == smpl_arrays["v_template"].shape[0]


def test_zero_pose_puts_the_pelvis_at_trans(tmp_path, smpl_arrays):
    body = SMPLBody(write_smpl_npz(tmp_path / "m.npz", smpl_arrays))
    posed = body.pose(torch.zeros(1, 24, 3), torch.tensor([[1.0, 2.0, 3.0]]))
    assert torch.allclose(posed.joints[0, 0], torch.tensor([1.0, 2.0, 3.0]))
    assert torch.allclose(posed.vertices[0], body.rest_vertices + torch.tensor([1.0, 2.0, 3.0]), atol=1e-6)


def test_knee_flexion_sends_the_shin_backward(tmp_path, smpl_arrays):
    body = SMPLBody(write_smpl_npz(tmp_path / "m.npz", smpl_arrays))
    poses = torch.zeros(1, 24, 3)
    poses[0, J["left_knee"]] = torch.tensor([math.pi / 2, 0, 0])
    joints = body.pose(poses, torch.zeros(1, 3)).joints[0]
    shin = joints[J["left_ankle"]] - joints[J["left_knee"]]
    assert torch.allclose(shin / shin.norm(), torch.tensor([0.0, 0.0, -1.0]), atol=1e-5)  # SMPL faces +Z
    assert torch.allclose(
        joints[J["right_ankle"]], torch.tensor(REST_JOINTS[J["right_ankle"]], dtype=torch.float32), atol=1e-6
    )


def test_shape_and_pose_blend_shapes_are_applied(tmp_path, smpl_arrays):
    arrays = dict(smpl_arrays)
    arrays["shapedirs"] = np.zeros_like(arrays["shapedirs"])
    arrays["shapedirs"][:, 1, 0] = 0.1  # beta 0 lifts everything by 0.1 m
    arrays["posedirs"] = np.zeros_like(arrays["posedirs"])
    vertex = 4 * J["left_knee"] + 1
    arrays["posedirs"][vertex, 2, 9 * (J["left_knee"] - 1) + 4] = 1.0  # (R−I)[1,1] of the knee pushes +z
    body = SMPLBody(write_smpl_npz(tmp_path / "m.npz", arrays), betas=np.array([1.0]))
    assert torch.allclose(body.rest_vertices[:, 1], torch.tensor(arrays["v_template"][:, 1] + 0.1, dtype=torch.float32))
    poses = torch.zeros(1, 24, 3)
    poses[0, J["left_knee"]] = torch.tensor([math.pi / 2, 0, 0])  # (R−I)[1,1] = cos 90° − 1 = −1
    posed = body.pose(poses, torch.zeros(1, 3)).vertices[0, vertex]
    # expected: the corrective moves the rest vertex by −1 m along z, then the knee turns it by 90°
    # about X; the pelvis goes to trans = 0, so everything shifts by minus the rest pelvis
    knee = body.rest_joints[J["left_knee"]] - body.rest_joints[0]
    corrected = body.rest_vertices[vertex] - body.rest_joints[0] + torch.tensor([0.0, 0.0, -1.0])
    rx90 = torch.tensor([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    assert torch.allclose(posed, rx90 @ (corrected - knee) + knee, atol=1e-5)


@pytest.mark.parametrize(
    "problem,mutate",
    [
        ("missing key 'weights'", lambda a: a.pop("weights")),
        ("'J_regressor': expected shape", lambda a: a.__setitem__("J_regressor", a["J_regressor"][:, :5])),
        ("NaN", lambda a: a["v_template"].__setitem__((0, 0), np.nan)),
        ("not the SMPL 24-joint tree", lambda a: a["kintree_table"].__setitem__((0, 5), 0)),
    ],
)
def test_bad_model_files_are_refused_with_a_clear_message(tmp_path, smpl_arrays, problem, mutate):
    mutate(smpl_arrays)
    path = write_smpl_npz(tmp_path / "bad.npz", smpl_arrays)
    with pytest.raises(InputError, match=problem) as err:
        read_smpl_file(path)
    assert "bad.npz" in str(err.value)


class _Exploit:
    def __reduce__(self):
        import os

        return (os.system, ("echo pwned > /tmp/scale_render_pwned",))


def test_a_malicious_pickle_is_refused(tmp_path):
    path = tmp_path / "SMPL_NEUTRAL.pkl"
    with open(path, "wb") as f:
        pickle.dump({"v_template": np.zeros((3, 3)), "payload": _Exploit()}, f, protocol=2)
    with pytest.raises(InputError, match="refusing to unpickle"):
        read_smpl_file(path)
    import os

    assert not os.path.exists("/tmp/scale_render_pwned")
