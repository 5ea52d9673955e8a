"""Procedural motions: determinism, limits, smoothness, and what the posed Anny body does with them."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from scale_render.motion import Motion
from scale_render.motion.procedural import (
    GENERATORS,
    JOINT_LIMITS_DEG,
    KINDS,
    arm_gestures,
    facing_direction,
    ground_on_body,
    joint_limits,
    left_direction,
    procedural_motions,
    random_pose_trajectory,
    walk_cycle,
    walk_parameters,
)
from scale_render.motion.skeleton import JOINT_INDEX, SMPL_JOINTS

ALL = [walk_cycle, arm_gestures, random_pose_trajectory]
STANDING = [arm_gestures, random_pose_trajectory]
FPS = 30.0


def ids(generate) -> str:
    return generate.__name__


def rotation_speed(motion: Motion) -> np.ndarray:
    """(F−1)×24 geodesic angle between consecutive frames of each joint's rotation, rad/s."""
    f = motion.num_frames
    r = Rotation.from_rotvec(motion.poses.reshape(-1, 3).astype(np.float64)).as_matrix().reshape(f, 24, 3, 3)
    relative = np.einsum("fjki,fjkl->fjil", r[:-1], r[1:])
    cos = np.clip((np.trace(relative, axis1=2, axis2=3) - 1) / 2, -1, 1)
    return np.arccos(cos) * motion.fps


def root_facing(motion: Motion) -> np.ndarray:
    """F×3 world direction the pelvis faces (SMPL's forward +Z through the root rotation)."""
    return Rotation.from_rotvec(motion.poses[:, 0].astype(np.float64)).apply([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------------------------
# Without the body
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("generate", ALL, ids=ids)
def test_deterministic_for_a_seed_and_different_across_seeds(generate):
    a, b, c = generate(40, FPS, 3), generate(40, FPS, 3), generate(40, FPS, 4)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.trans, b.trans)
    assert not np.allclose(a.poses, c.poses, atol=1e-3)


@pytest.mark.parametrize("generate", ALL, ids=ids)
@pytest.mark.parametrize("num_frames,fps", [(1, 30.0), (7, 24.0), (50, 12.5)])
def test_frame_count_and_fps(generate, num_frames, fps):
    motion = generate(num_frames, fps, 0)
    assert motion.num_frames == num_frames and motion.fps == fps
    assert motion.poses.shape == (num_frames, 24, 3) and motion.trans.shape == (num_frames, 3)
    assert motion.poses.dtype == np.float32 and np.isfinite(motion.poses).all()
    assert motion.source.startswith("procedural:")


def test_the_limit_table_is_anatomical_and_mirrored():
    assert JOINT_LIMITS_DEG["left_knee"][0] == (0, 130) and JOINT_LIMITS_DEG["right_knee"][0] == (0, 130)
    assert JOINT_LIMITS_DEG["left_elbow"][1] == (-140, 0) and JOINT_LIMITS_DEG["right_elbow"][1] == (0, 140)
    for name in SMPL_JOINTS:
        if name.startswith("left_"):
            (lx, ly, lz), (rx, ry, rz) = JOINT_LIMITS_DEG[name], JOINT_LIMITS_DEG[name.replace("left_", "right_")]
            assert rx == lx and ry == (-ly[1], -ly[0]) and rz == (-lz[1], -lz[0]), name
    for name in ("spine1", "spine2", "spine3"):
        assert all(max(abs(lo), abs(hi)) <= 15 for lo, hi in JOINT_LIMITS_DEG[name])
    lower, upper = joint_limits()
    assert lower.shape == (24, 3) and (lower <= upper).all()


@pytest.mark.parametrize("generate", ALL, ids=ids)
def test_joint_angles_stay_within_the_limits(generate):
    lower, upper = joint_limits()
    for seed in range(6):
        poses = generate(150, FPS, seed).poses[:, 1:].astype(np.float64)
        assert (poses >= lower[1:] - 1e-5).all() and (poses <= upper[1:] + 1e-5).all(), seed


@pytest.mark.parametrize("generate", ALL, ids=ids)
def test_smooth_without_jumps(generate):
    for seed in range(4):
        coarse, fine = generate(150, FPS, seed), generate(300, 2 * FPS, seed)
        speed = rotation_speed(coarse)
        assert speed.max() < 10.0, (seed, SMPL_JOINTS[int(speed.max(0).argmax())], speed.max())
        # a continuous motion moves half as far per frame at twice the frame rate; a jump would not
        step_coarse, step_fine = speed.max() / coarse.fps, rotation_speed(fine).max() / fine.fps
        assert step_fine < 0.7 * step_coarse
        pelvis_speed = np.linalg.norm(np.diff(coarse.trans, axis=0), axis=1) * FPS
        assert pelvis_speed.max() < 2.5


def test_procedural_motions_mix_the_kinds_and_each_can_be_regenerated():
    motions = procedural_motions(7, 20, 25.0, seed=5)
    assert [m.source for m in motions] == [f"procedural:{KINDS[i % 3]}:{i}" for i in range(7)]
    assert all(m.num_frames == 20 and m.fps == 25.0 for m in motions)
    for i, motion in enumerate(motions):
        again = GENERATORS[KINDS[i % 3]](20, 25.0, seed=(5, i))
        assert np.array_equal(again.poses, motion.poses)
    assert not np.allclose(motions[0].poses, motions[3].poses)  # two walks differ
    other = procedural_motions(7, 20, 25.0, seed=6)
    assert not np.allclose(other[0].trans, motions[0].trans)


def test_walk_moves_forward_at_its_speed():
    for seed in range(4):
        params = walk_parameters(seed)
        assert 1.0 <= params.speed <= 1.5
        motion = walk_cycle(120, FPS, seed)
        seconds = (motion.num_frames - 1) / FPS
        moved = motion.trans[-1, :2] - motion.trans[0, :2]
        forward = moved @ facing_direction(params.heading)[:2]
        assert forward / seconds == pytest.approx(params.speed, rel=0.05)
        assert abs(moved @ left_direction(params.heading)[:2]) < 0.05
        # it faces where it goes (the pelvis turns a few degrees with the stride)
        assert np.degrees(np.arccos(np.clip(root_facing(motion) @ facing_direction(params.heading), -1, 1))).max() < 12
        bob = motion.trans[:, 2].max() - motion.trans[:, 2].min()
        assert 0.01 < bob < 0.08


def test_walk_knees_alternate():
    for seed in range(3):
        params = walk_parameters(seed)
        motion = walk_cycle(150, FPS, seed)
        t = np.arange(motion.num_frames) / FPS
        wave = np.exp(-2j * np.pi * params.stride_frequency * t)
        left, right = (
            np.sum((motion.poses[:, JOINT_INDEX[k], 0] - motion.poses[:, JOINT_INDEX[k], 0].mean()) * wave)
            for k in ("left_knee", "right_knee")
        )
        difference = np.angle(left / right)
        assert abs(abs(difference) - np.pi) < 0.3, difference
        assert np.degrees(motion.poses[:, JOINT_INDEX["left_knee"], 0]).max() > 45  # the swing leg folds


# --------------------------------------------------------------------------------------------
# On the Anny body
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def posed_clips(anny_body):
    """kind → [(motion, posed body)] for two seeds, 90 frames at 30 fps."""
    clips = {}
    for generate in ALL:
        clips[generate.__name__] = []
        for seed in (0, 1):
            motion = generate(90, FPS, seed)
            clips[generate.__name__].append((motion, anny_body.pose_numpy(motion.poses, motion.trans)))
    return clips


@pytest.fixture(scope="module")
def foot_vertices(anny_body) -> torch.Tensor:
    from scale_render.body.base import BODY_PARTS

    feet = [BODY_PARTS.index("foot.L"), BODY_PARTS.index("foot.R")]
    faces = anny_body.faces[torch.isin(anny_body.face_parts, torch.tensor(feet))]
    return faces.unique()


@pytest.mark.parametrize("generate", STANDING, ids=ids)
def test_standing_motions_keep_the_feet_on_the_floor(posed_clips, generate):
    for _motion, posed in posed_clips[generate.__name__]:
        lowest = posed.vertices[..., 2].amin(dim=1)
        assert lowest.abs().max() < 0.05, lowest.abs().max()


def test_walking_always_has_a_foot_on_the_floor(posed_clips, foot_vertices):
    for _motion, posed in posed_clips["walk_cycle"]:
        assert posed.vertices[..., 2].amin(dim=1).min() > -0.05  # nothing sinks into the floor
        lowest_foot = posed.vertices[:, foot_vertices, 2].amin(dim=1)
        assert lowest_foot.abs().max() < 0.05, lowest_foot.abs().max()


def test_walking_feet_do_not_skate(posed_clips, foot_vertices):
    for _motion, posed in posed_clips["walk_cycle"]:
        feet = posed.vertices[:, foot_vertices]
        on_floor = (feet[:-1, :, 2] < 0.01) & (feet[1:, :, 2] < 0.01)
        slide = (feet[1:, :, :2] - feet[:-1, :, :2]).norm(dim=-1) * FPS  # m/s; the body moves at 1–1.5
        assert on_floor.any(dim=1).all()  # every frame has a foot down
        assert slide[on_floor].median() < 0.03 and slide[on_floor].quantile(0.95) < 0.15


def test_walking_arms_swing_against_the_legs(posed_clips):
    for motion, posed in posed_clips["walk_cycle"]:
        forward = torch.from_numpy(root_facing(motion)).float()
        joints = posed.joints - posed.joints[:, :1]
        ahead = {
            name: (joints[:, JOINT_INDEX[name]] * forward).sum(-1).numpy()
            for name in ("left_wrist", "right_wrist", "left_ankle", "right_ankle")
        }
        assert np.corrcoef(ahead["left_wrist"], ahead["right_ankle"])[0, 1] > 0.5
        assert np.corrcoef(ahead["left_wrist"], ahead["left_ankle"])[0, 1] < -0.5
        assert np.corrcoef(ahead["right_wrist"], ahead["left_ankle"])[0, 1] > 0.5


@pytest.mark.parametrize("generate", ALL, ids=ids)
def test_the_body_stays_upright(posed_clips, generate):
    for _motion, posed in posed_clips[generate.__name__]:
        spine = posed.joints[:, JOINT_INDEX["neck"]] - posed.joints[:, JOINT_INDEX["pelvis"]]
        tilt = torch.rad2deg(torch.acos(spine[:, 2] / spine.norm(dim=-1)))
        assert tilt.max() < 30, tilt.max()


def test_gestures_reach_forward_and_raise_the_arms(anny_body):
    reach = raise_ = 0.0
    for seed in range(5):
        motion = arm_gestures(150, FPS, seed)
        posed = anny_body.pose_numpy(motion.poses, motion.trans)
        forward = torch.from_numpy(root_facing(motion)).float()
        for side in ("left", "right"):
            wrist = posed.joints[:, JOINT_INDEX[f"{side}_wrist"]]
            shoulder = posed.joints[:, JOINT_INDEX[f"{side}_shoulder"]]
            level = (wrist[:, 2] - shoulder[:, 2]).abs() < 0.25
            ahead = ((wrist - shoulder) * forward).sum(-1)
            reach = max(reach, float(ahead[level].max()) if level.any() else 0.0)
            raise_ = max(raise_, float((wrist[:, 2] - posed.joints[:, JOINT_INDEX["head"], 2]).max()))
    assert reach > 0.4  # an arm stretched out in front at shoulder height
    assert raise_ > 0.1  # a hand above the head


def test_ground_on_body_puts_the_lowest_vertex_on_the_floor(anny_body):
    motion = random_pose_trajectory(30, FPS, 2)
    grounded = ground_on_body(motion, anny_body)
    lowest = anny_body.pose_numpy(grounded.poses, grounded.trans).vertices[..., 2].amin(dim=1)
    assert lowest.abs().max() < 1e-4
    assert np.abs(grounded.trans[:, 2] - motion.trans[:, 2]).max() < 0.01  # the built-in grounding is close
