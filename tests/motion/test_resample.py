"""Resampling in time: frame counts, exact frames at integer ratios, slerp on rotations."""

from __future__ import annotations

import math

import numpy as np
import pytest
import roma
import torch

from scale_render.errors import InputError
from scale_render.motion import Motion, load_motion
from tests.clips import CLIP_DIR as CLIPS


def _mats(poses: np.ndarray) -> np.ndarray:
    return roma.rotvec_to_rotmat(torch.from_numpy(np.asarray(poses, np.float64))).numpy()


def test_120_to_30_keeps_every_fourth_frame():
    path = CLIPS / "131_01.bvh"
    full = load_motion(path)
    low = load_motion(path, fps=30)
    assert low.fps == 30
    assert low.num_frames == (full.num_frames - 1) // 4 + 1 == 249
    np.testing.assert_allclose(_mats(low.poses), _mats(full.poses[::4]), atol=1e-5)
    np.testing.assert_allclose(low.trans, full.trans[::4], atol=1e-6)
    assert low.mapped_joints == full.mapped_joints and low.format == full.format


@pytest.mark.parametrize("frames", [1, 2, 5, 9, 10, 11])
def test_frame_count_formula(frames):
    m = Motion(np.zeros((frames, 24, 3)), np.zeros((frames, 3)), 120.0)
    assert m.resample(30.0).num_frames == (frames - 1) // 4 + 1
    assert m.resample(240.0).num_frames == 2 * (frames - 1) + 1


def _axis_motion(angles_deg: list[float], axis=(0.0, 0.6, 0.8), fps: float = 10.0) -> Motion:
    axis = np.asarray(axis) / np.linalg.norm(axis)
    poses = np.zeros((len(angles_deg), 24, 3))
    poses[:, 5] = np.radians(angles_deg)[:, None] * axis
    trans = np.arange(len(angles_deg) * 3, dtype=float).reshape(-1, 3)
    return Motion(poses, trans, fps)


def test_slerp_halfway_is_the_half_angle():
    m = _axis_motion([20.0, 100.0]).resample(20.0)  # one new frame halfway between the two
    assert m.num_frames == 3
    axis = np.array([0.0, 0.6, 0.8])
    np.testing.assert_allclose(m.poses[1, 5], math.radians(60) * axis, atol=1e-6)
    np.testing.assert_allclose(m.trans[1], [1.5, 2.5, 3.5], atol=1e-6)
    assert np.abs(m.poses[1, [0, 1, 2, 3, 4, 6]]).max() < 1e-7


def test_slerp_takes_the_short_way_round():
    # 170° and 190° (= -170°) about one axis are 20° apart: halfway is 180°, not 0°.
    m = _axis_motion([170.0, 190.0], axis=(1.0, 0.0, 0.0)).resample(20.0)
    assert math.isclose(np.linalg.norm(m.poses[1, 5]), math.pi, abs_tol=1e-5)


@pytest.mark.parametrize("fps", [0.0, -30.0, float("nan"), float("inf")])
def test_bad_target_fps_is_an_input_error(fps):
    with pytest.raises(InputError, match="fps"):
        _axis_motion([0.0, 10.0]).resample(fps)
