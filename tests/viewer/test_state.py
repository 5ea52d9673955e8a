"""The viewer's keys, mouse and picking as plain state transitions (no window needed)."""

from __future__ import annotations

import math

import numpy as np

from viewer.state import ROTATE_STEP, ViewState


def test_keys_step_play_speed_and_modes():
    s = ViewState(num_frames=10)
    assert s.press("space") is None and not s.playing
    s.press("left")
    assert s.frame == 9  # wraps
    s.press("right"), s.press("right")
    assert s.frame == 1 and not s.playing
    for _ in range(6):
        s.press("]")
    assert s.speed == 8.0  # capped
    s.press("4")
    assert s.mode == "neural"
    s.press("5")
    assert s.mode == "body"
    assert s.press("p") == "screenshot" and s.press("unknown") is None


def test_playing_advances_with_time_and_speed():
    s = ViewState(num_frames=30, speed=2.0)
    assert s.advance(0.5, fps=10) == 10  # 0.5 s × 10 fps × 2
    s.press("space")
    assert s.advance(5.0, fps=10) == 10  # paused


def test_joint_rotation_keys_and_reset():
    s = ViewState(joint=18)
    s.press("q"), s.press("q"), s.press("d")
    assert math.isclose(s.pose_offsets[18, 0], 2 * ROTATE_STEP) and math.isclose(s.pose_offsets[18, 2], -ROTATE_STEP)
    s.press("j")
    assert s.joint == 19
    s.press("r")
    assert not s.pose_offsets.any()


def test_drag_orbits_or_pans_and_the_wheel_zooms_within_limits():
    s = ViewState()
    s.drag(10, 1000, pan=False)
    assert s.azimuth == (20.0 - 4.0) % 360 and s.elevation == 80  # clamped
    s.drag(50, -25, pan=True)
    assert np.allclose(s.pan, [0.2, -0.1])
    for _ in range(50):
        s.scroll(-1)
    assert s.zoom == 3.0


def test_a_click_picks_the_nearest_joint_in_front_of_the_camera():
    s = ViewState(joint=0)
    uv = np.array([[10.0, 10.0], [100.0, 100.0], [102.0, 101.0]])
    depth = np.array([1.0, 1.0, -1.0])  # the third is behind the camera
    assert s.pick(uv, depth, (103.0, 101.0), radius=25) and s.joint == 1
    assert not s.pick(uv, depth, (300.0, 300.0), radius=25) and s.joint == 1
