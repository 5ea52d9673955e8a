"""BVH parsing and retargeting onto SMPL: real CMU clips and hand-written skeletons with known answers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import roma
import torch

from scale_render.errors import InputError
from scale_render.motion import bvh, load_motion
from scale_render.motion.skeleton import JOINT_INDEX, SMPL_PARENTS
from tests.clips import CLIP_DIR as CLIPS

LEGS = ["left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot"]
ARMS = [
    "left_collar",
    "right_collar",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
]
A = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # +90° about X: Y-up → Z-up


def _clip(name: str):
    return load_motion(CLIPS / name)


@pytest.fixture(scope="module")
def jump():
    return _clip("02_04.bvh")


@pytest.fixture(scope="module")
def walk():
    return _clip("131_01.bvh")


def _angles_deg(poses: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(poses, axis=-1))


def _world_rotations(poses: np.ndarray) -> np.ndarray:
    """F×24×3×3 global (world) rotations composed from the canonical local axis-angles."""
    R = roma.rotvec_to_rotmat(torch.from_numpy(poses).double()).numpy()
    G = np.empty_like(R)
    for s, p in enumerate(SMPL_PARENTS):
        G[:, s] = R[:, s] if p < 0 else G[:, p] @ R[:, s]
    return G


# --- real clips --------------------------------------------------------------------------------


def test_jump_header(jump):
    assert jump.num_frames == 484
    assert jump.fps == 120.0
    assert jump.format == "bvh (CMU ASF units)"
    assert jump.poses.shape == (484, 24, 3) and jump.poses.dtype == np.float32
    assert jump.trans.shape == (484, 3) and jump.trans.dtype == np.float32


def test_jump_first_frame_is_t_pose(jump):
    ang = _angles_deg(jump.poses[0])
    for name in LEGS + ARMS:
        assert ang[JOINT_INDEX[name]] < 15.0, name
    # The file's first frame has no root rotation: the world rotation is just Y-up → Z-up.
    np.testing.assert_allclose(jump.poses[0, 0], [math.pi / 2, 0, 0], atol=math.radians(3))
    assert 0.8 < jump.trans[0, 2] < 1.1
    np.testing.assert_allclose(jump.trans[0, 2], 17.861 * 0.0254 / 0.45, atol=1e-4)  # file root y in ASF units


def test_jump_stays_in_place(jump):
    travel = np.linalg.norm(jump.trans[:, :2] - jump.trans[0, :2], axis=1).max()
    assert travel < 5.0
    # A jump: the pelvis rises well above its standing height at some frame.
    assert jump.trans[:, 2].max() > jump.trans[0, 2] + 0.3


def test_jump_mapping_motionbuilder_names(jump):
    m = jump.mapped_joints
    assert m["LeftShoulder"] == "left_collar" and m["LeftArm"] == "left_shoulder"
    assert m["LeftForeArm"] == "left_elbow" and m["LeftHand"] == "left_wrist"
    assert m["LeftFingerBase"] == "left_hand"
    assert m["LowerBack"] == "spine1" and m["Spine"] == "spine2" and m["Spine1"] == "spine3"
    assert m["Neck"] == "neck" and "Neck1" in jump.unmapped_joints
    assert m["LeftUpLeg"] == "left_hip" and m["LeftToeBase"] == "left_foot"
    assert {"LHipJoint", "RHipJoint"} <= set(jump.unmapped_joints)


def test_walk_header_and_mapping(walk):
    assert walk.num_frames == 994
    assert walk.fps == 120.0
    m = walk.mapped_joints
    assert m["LeftHip"] == "left_hip" and m["LeftKnee"] == "left_knee" and m["LeftAnkle"] == "left_ankle"
    assert m["LeftToe"] == "left_foot" and m["lowerback"] == "spine1" and m["Chest"] == "spine2"
    assert m["Chest2"] == "spine3" and m["lowerneck"] == "neck"
    assert m["LeftCollar"] == "left_collar" and m["LeftShoulder"] == "left_shoulder"
    assert m["LeftElbow"] == "left_elbow" and m["LeftWrist"] == "left_wrist" and m["lhand"] == "left_hand"
    assert "Neck" in walk.unmapped_joints  # lowerneck is nearer the root and wins "neck"


def test_walk_travels_and_bends_knees(walk):
    assert np.linalg.norm(walk.trans[:, :2] - walk.trans[0, :2], axis=1).max() > 1.0
    assert _angles_deg(walk.poses[:, JOINT_INDEX["left_knee"]]).max() > 30.0


def test_walk_pelvis_height(walk):
    z = walk.trans[:, 2]
    # Walking parts of the clip keep a standing pelvis height...
    assert 0.75 < z[:300].min() and z[:300].max() < 1.15
    assert 0.75 < z[480:].min() and z[480:].max() < 1.15
    # ...and this "Michael Jackson styled" clip has a deep knee bend in between (frames ~340-440).
    assert 0.45 < z.min() < 0.6 and 340 < int(z.argmin()) < 440


@pytest.mark.parametrize("fixture", ["jump", "walk"])
def test_knee_is_a_hinge_about_x(fixture, request):
    # CMU knees have one degree of freedom about the shin's own axis, which in the spread-leg
    # rest pose is tilted 20°; only with the rest alignment does it come out as SMPL's +X hinge
    # (positive = shin swings backward).
    motion = request.getfixturevalue(fixture)
    for knee in ("left_knee", "right_knee"):
        rv = motion.poses[:, JOINT_INDEX[knee]].astype(np.float64)
        bent = np.linalg.norm(rv, axis=1) > math.radians(30)
        assert bent.sum() > 10
        assert (rv[bent, 0] / np.linalg.norm(rv[bent], axis=1)).min() > 0.98


def test_walk_moves_the_way_it_faces(walk):
    G = _world_rotations(walk.poses)
    facing = G[:, 0, :2, 2]  # SMPL forward (+Z) in the world, horizontal part
    velocity = np.gradient(walk.trans[:, :2].astype(np.float64), axis=0) * walk.fps
    speed = np.linalg.norm(velocity, axis=1)
    moving = speed > 0.5
    assert moving.sum() > 100
    cos = (facing[moving] * velocity[moving]).sum(1) / np.linalg.norm(facing[moving], axis=1) / speed[moving]
    assert np.median(cos) > 0.9


def test_bone_directions_match_independent_fk(walk):
    """SMPL bone directions (from our axis-angles) = BVH bone directions (scipy Euler FK on the raw file)."""
    Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    clip = bvh.parse_bvh(CLIPS / "131_01.bvh")
    frames = np.arange(0, clip.num_frames, 37)
    names = [j.name for j in clip.joints]
    glob, pos = {}, {}
    for i, j in enumerate(clip.joints):
        rot_axes = "".join(a for a, k in j.channels if k == "rotation")
        cols = [j.first_channel + k for k, (_, kind) in enumerate(j.channels) if kind == "rotation"]
        local = (
            Rotation.from_euler(rot_axes, clip.values[np.ix_(frames, cols)], degrees=True).as_matrix()
            if rot_axes
            else np.tile(np.eye(3), (len(frames), 1, 1))
        )
        glob[i] = local if j.parent < 0 else glob[j.parent] @ local
        if j.parent < 0:
            pos[i] = clip.values[frames, :3]  # Xposition Yposition Zposition
        else:
            pos[i] = pos[j.parent] + glob[j.parent] @ j.offset
    G = _world_rotations(walk.poses[frames])
    bones = [
        ("left_hip", "LeftHip", "LeftKnee", [0, -1, 0]),
        ("left_knee", "LeftKnee", "LeftAnkle", [0, -1, 0]),
        ("right_knee", "RightKnee", "RightAnkle", [0, -1, 0]),
        ("left_shoulder", "LeftShoulder", "LeftElbow", [1, 0, 0]),
        ("left_elbow", "LeftElbow", "LeftWrist", [1, 0, 0]),
        ("right_elbow", "RightElbow", "RightWrist", [-1, 0, 0]),
    ]
    for smpl, a, b, rest_dir in bones:
        ours = G[:, JOINT_INDEX[smpl]] @ np.array(rest_dir, float)
        theirs = (pos[names.index(b)] - pos[names.index(a)]) @ A.T
        theirs /= np.linalg.norm(theirs, axis=1, keepdims=True)
        angle = np.degrees(np.arccos(np.clip((ours * theirs).sum(1), -1, 1)))
        assert angle.max() < 0.5, smpl
    np.testing.assert_allclose(walk.trans[frames], (pos[0] * 0.0254 / 0.45) @ A.T, atol=1e-5)


# --- hand-written skeletons --------------------------------------------------------------------


def _write_leg_bvh(
    path: Path,
    rows: list[str],
    leg_channels: str = "Zrotation Yrotation Xrotation",
    scale: float = 1.0,
    frame_time: str = "0.04",
) -> Path:
    path.write_text(
        f"""HIERARCHY
ROOT Hips
{{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT LeftUpLeg
  {{
    OFFSET {0.1 * scale} {-0.05 * scale} 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftLeg
    {{
      OFFSET 0 {-0.42 * scale} 0
      CHANNELS 3 {leg_channels}
      End Site
      {{
        OFFSET 0 {-0.42 * scale} 0
      }}
    }}
  }}
}}
MOTION
Frames: {len(rows)}
Frame Time: {frame_time}
"""
        + "\n".join(rows)
        + "\n"
    )
    return path


def test_tiny_knee_rotation_is_exact(tmp_path):
    path = _write_leg_bvh(tmp_path / "leg.bvh", ["0 0.9 0 0 0 0 0 0 0 0 0 0", "0.1 0.95 0.2 0 0 0 0 0 0 0 0 90"])
    m = load_motion(path)
    assert m.format == "bvh (metres)" and m.fps == 25.0 and m.num_frames == 2
    np.testing.assert_allclose(m.poses[1, JOINT_INDEX["left_knee"]], [math.pi / 2, 0, 0], atol=1e-6)
    np.testing.assert_allclose(m.poses[0, JOINT_INDEX["left_knee"]], [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(m.poses[:, 0], [[math.pi / 2, 0, 0]] * 2, atol=1e-6)
    # Unmapped SMPL joints stay at identity.
    assert np.abs(np.delete(m.poses[1], [0, JOINT_INDEX["left_knee"]], axis=0)).max() < 1e-6
    # BVH (x, y, z) → world (x, -z, y): height becomes z, the character's forward +Z becomes -Y.
    np.testing.assert_allclose(m.trans, [[0, 0, 0.9], [0.1, -0.2, 0.95]], atol=1e-6)
    assert m.mapped_joints == {"Hips": "pelvis", "LeftUpLeg": "left_hip", "LeftLeg": "left_knee"}


def _rx(d):
    c, s = math.cos(math.radians(d)), math.sin(math.radians(d))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(d):
    c, s = math.cos(math.radians(d)), math.sin(math.radians(d))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(d):
    c, s = math.cos(math.radians(d)), math.sin(math.radians(d))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _rotvec_to_mat(v):
    return roma.rotvec_to_rotmat(torch.tensor(v, dtype=torch.float64)).numpy()


def test_channel_order_is_honoured(tmp_path):
    # Same per-axis angles (X 30°, Y 40°, Z 50°), two channel orders: R = R_c1·R_c2·R_c3.
    xyz = load_motion(
        _write_leg_bvh(
            tmp_path / "xyz.bvh", ["0 0.9 0 0 0 0 0 0 0 30 40 50"], leg_channels="Xrotation Yrotation Zrotation"
        )
    )
    zyx = load_motion(
        _write_leg_bvh(
            tmp_path / "zyx.bvh", ["0 0.9 0 0 0 0 0 0 0 50 40 30"], leg_channels="Zrotation Yrotation Xrotation"
        )
    )
    knee = JOINT_INDEX["left_knee"]
    np.testing.assert_allclose(_rotvec_to_mat(xyz.poses[0, knee]), _rx(30) @ _ry(40) @ _rz(50), atol=1e-6)
    np.testing.assert_allclose(_rotvec_to_mat(zyx.poses[0, knee]), _rz(50) @ _ry(40) @ _rx(30), atol=1e-6)
    assert np.abs(xyz.poses[0, knee] - zyx.poses[0, knee]).max() > 0.1


def test_euler_channels_to_rotmat_matches_products():
    angles = np.array([[10.0, -20.0, 75.0], [0.0, 0.0, 0.0]])
    R = bvh.euler_channels_to_rotmat(angles, "YXZ")
    np.testing.assert_allclose(R[0], _ry(10) @ _rx(-20) @ _rz(75), atol=1e-12)
    np.testing.assert_allclose(R[1], np.eye(3), atol=1e-12)
    assert bvh.euler_channels_to_rotmat(np.zeros((3, 0)), "").shape == (3, 3, 3)


def test_units_are_detected_and_converted(tmp_path):
    rows = ["100 900 200 0 0 0 0 0 0 0 0 45"]
    mm = load_motion(_write_leg_bvh(tmp_path / "mm.bvh", rows, scale=1000))
    assert mm.format == "bvh (millimetres)"
    np.testing.assert_allclose(mm.trans[0], [0.1, -0.2, 0.9], atol=1e-6)
    cm = load_motion(_write_leg_bvh(tmp_path / "cm.bvh", ["10 90 20 0 0 0 0 0 0 0 0 45"], scale=100))
    assert cm.format == "bvh (centimetres)"
    np.testing.assert_allclose(cm.trans[0], [0.1, -0.2, 0.9], atol=1e-6)
    np.testing.assert_allclose(mm.poses, cm.poses, atol=1e-6)
    with pytest.raises(InputError, match="length unit"):
        load_motion(_write_leg_bvh(tmp_path / "giant.bvh", rows, scale=1e5))


@pytest.mark.parametrize(
    "text, fps",
    [
        (".0083333", 120.0),
        ("0.008333", 120.0),
        ("0.0333333", 30.0),
        ("0.04", 25.0),
        ("0.0416667", 24.0),
        ("0.0333667", 29.97),
        ("8.3333e-3", 120.0),
        ("0.3", 3.333),
    ],
)
def test_frame_time_to_fps(text, fps):
    assert bvh.frame_time_to_fps(text) == fps


def _skeleton_bvh(path: Path, joints: list[tuple[str, int, tuple[float, float, float]]], values: list[float]) -> Path:
    """A BVH from (name, depth, offset); every joint gets 3 ZYX rotation channels, the root 6."""
    out = ["HIERARCHY"]
    depth_stack: list[int] = []
    for k, (name, depth, off) in enumerate(joints):
        while depth_stack and depth_stack[-1] >= depth:
            out.append("  " * depth_stack.pop() + "}")
        ind = "  " * depth
        out += [
            f"{ind}{'ROOT' if k == 0 else 'JOINT'} {name}",
            f"{ind}{{",
            f"{ind}  OFFSET {off[0]} {off[1]} {off[2]}",
            f"{ind}  CHANNELS "
            + ("6 Xposition Yposition Zposition " if k == 0 else "3 ")
            + "Zrotation Yrotation Xrotation",
        ]
        depth_stack.append(depth)
    while depth_stack:
        out.append("  " * depth_stack.pop() + "}")
    out += ["MOTION", "Frames: 1", "Frame Time: 0.033333", " ".join(map(str, values))]
    path.write_text("\n".join(out) + "\n")
    return path


_ARMS_DOWN = [  # 3dsMax CMU naming, metres, arms hanging in the rest pose
    ("Hips", 0, (0, 0, 0)),
    ("LeftHip", 1, (0.09, -0.08, 0)),
    ("LeftKnee", 2, (0, -0.42, 0)),
    ("LeftAnkle", 3, (0, -0.41, 0)),
    ("Chest", 1, (0, 0.25, 0)),
    ("LeftCollar", 2, (0.03, 0.2, 0)),
    ("LeftShoulder", 3, (0.15, 0.0, 0)),
    ("LeftElbow", 4, (0, -0.28, 0)),
    ("LeftWrist", 5, (0, -0.25, 0)),
]


def test_arms_down_rest_pose_is_aligned(tmp_path):
    n = len(_ARMS_DOWN)
    m = load_motion(_skeleton_bvh(tmp_path / "down.bvh", _ARMS_DOWN, [0, 0.95, 0] + [0] * (3 * n)))
    assert m.mapped_joints["LeftShoulder"] == "left_shoulder"
    # Zero channels = the file's rest pose = arms hanging: SMPL (T-pose at zero) needs -90° about Z.
    np.testing.assert_allclose(m.poses[0, JOINT_INDEX["left_shoulder"]], [0, 0, -math.pi / 2], atol=1e-6)
    np.testing.assert_allclose(m.poses[0, JOINT_INDEX["left_elbow"]], [0, 0, 0], atol=1e-6)
    # Raising the arm sideways by 90° in the file (about +Z, the arm points at +X) gives SMPL's T-pose.
    values = [0, 0.95, 0] + [0] * (3 * n)
    values[3 + 3 * 6] = 90  # LeftShoulder Zrotation
    raised = load_motion(_skeleton_bvh(tmp_path / "up.bvh", _ARMS_DOWN, values))
    np.testing.assert_allclose(raised.poses[0, JOINT_INDEX["left_shoulder"]], [0, 0, 0], atol=1e-6)


def test_mixamo_names_and_centimetres(tmp_path):
    joints = [
        ("mixamorig:Hips", 0, (0, 0, 0)),
        ("mixamorig:LeftUpLeg", 1, (9, -6, 0)),
        ("mixamorig:LeftLeg", 2, (0, -42, 0)),
        ("mixamorig:LeftFoot", 3, (0, -41, 0)),
        ("mixamorig:Spine", 1, (0, 10, 0)),
        ("mixamorig:Spine1", 2, (0, 12, 0)),
        ("mixamorig:Spine2", 3, (0, 14, 0)),
        ("mixamorig:Neck", 4, (0, 15, 0)),
        ("mixamorig:LeftShoulder", 4, (6, 10, 0)),
        ("mixamorig:LeftArm", 5, (12, 0, 0)),
        ("mixamorig:LeftForeArm", 6, (27, 0, 0)),
        ("mixamorig:LeftHand", 7, (25, 0, 0)),
    ]
    values = [0, 95, 0] + [0] * (3 * len(joints))
    values[3 + 3 * 10] = 90  # LeftForeArm Zrotation: elbow bends the forearm up
    m = load_motion(_skeleton_bvh(tmp_path / "mixamo.bvh", joints, values))
    assert m.format == "bvh (centimetres)"
    names = {k.split(":")[1]: v for k, v in m.mapped_joints.items()}
    assert names == {
        "Hips": "pelvis",
        "LeftUpLeg": "left_hip",
        "LeftLeg": "left_knee",
        "LeftFoot": "left_ankle",
        "Spine": "spine1",
        "Spine1": "spine2",
        "Spine2": "spine3",
        "Neck": "neck",
        "LeftShoulder": "left_collar",
        "LeftArm": "left_shoulder",
        "LeftForeArm": "left_elbow",
        "LeftHand": "left_wrist",
    }
    np.testing.assert_allclose(m.poses[0, JOINT_INDEX["left_elbow"]], [0, 0, math.pi / 2], atol=1e-6)
    np.testing.assert_allclose(m.trans[0], [0, 0, 0.95], atol=1e-6)


def test_duplicate_targets_keep_the_joint_nearest_the_root(tmp_path):
    joints = [
        ("Hips", 0, (0, 0, 0)),
        ("Pelvis", 1, (0, 0, 0)),
        ("LeftUpLeg", 2, (0.1, -0.05, 0)),
        ("LeftLeg", 3, (0, -0.42, 0)),
        ("LeftFoot", 4, (0, -0.42, 0)),
    ]
    m = load_motion(_skeleton_bvh(tmp_path / "dup.bvh", joints, [0, 0.9, 0] + [0] * 15))
    assert m.mapped_joints["Hips"] == "pelvis" and "Pelvis" in m.unmapped_joints


def test_register_bvh_joint_names(tmp_path, monkeypatch):
    monkeypatch.setattr(bvh, "BVH_JOINT_MAP", dict(bvh.BVH_JOINT_MAP))
    joints = [
        ("Bip01 Pelvis", 0, (0, 0, 0)),
        ("Bip01 L Thigh", 1, (0.1, -0.05, 0)),
        ("Bip01 L Calf", 2, (0, -0.42, 0)),
        ("Bip01 L Foot", 3, (0, -0.42, 0)),
    ]
    path = _skeleton_bvh(tmp_path / "biped.bvh", joints, [0, 0.9, 0] + [0] * 12)
    with pytest.raises(InputError, match="pelvis"):
        load_motion(path)
    bvh.register_bvh_joint_names(
        {
            "Bip01 Pelvis": "pelvis",
            "Bip01 L Thigh": "left_hip",
            "Bip01 L Calf": "left_knee",
            "Bip01 L Foot": "left_ankle",
        }
    )
    m = load_motion(path)
    assert m.mapped_joints["Bip01 L Calf"] == "left_knee" and m.format == "bvh (metres)"
    with pytest.raises(ValueError):
        bvh.register_bvh_joint_names({"x": "left_toe"})


def test_no_pelvis_is_an_input_error(tmp_path):
    joints = [("Root", 0, (0, 0, 0)), ("Thing", 1, (0, -1, 0))]
    with pytest.raises(InputError, match="pelvis") as err:
        load_motion(_skeleton_bvh(tmp_path / "nopelvis.bvh", joints, [0] * 9))
    assert "nopelvis.bvh" in str(err.value)


def test_deep_nesting_does_not_recurse(tmp_path):
    depth = 3000
    joints = [("Hips", 0, (0, 0, 0))] + [(f"J{k}", k, (0, -0.0005, 0)) for k in range(1, depth)]
    m = load_motion(_skeleton_bvh(tmp_path / "deep.bvh", joints, [0, 1, 0] + [0] * (3 * depth)))
    assert m.num_frames == 1 and len(m.unmapped_joints) == depth - 1
    joints = [("Hips", 0, (0, 0, 0))] + [(f"J{k}", k, (0, -0.0001, 0)) for k in range(1, bvh.MAX_JOINTS + 1)]
    with pytest.raises(InputError, match="joints"):
        load_motion(_skeleton_bvh(tmp_path / "deeper.bvh", joints, [0] * (3 * len(joints) + 3)))
