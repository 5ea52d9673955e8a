"""The viewer's keys, mouse, picking and GUI actions as plain state transitions (no window needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from viewer.state import CAMERA_PRESETS, ROTATE_STEP, ViewState, rotate_joint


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
    for _ in range(5):
        shown = s.advance(0.075, fps=10)  # 0.075 s × 10 fps × 2 = 1.5 frames per call
    assert shown == 7  # 7.5 frames on
    s.press("space")
    assert s.advance(5.0, fps=10) == 7  # paused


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


def test_scrub_clamps_to_the_clip_and_keeps_playing_as_it_was():
    s = ViewState(num_frames=50)
    s.scrub(20.7)
    assert s.frame == 20 and s.playing
    s.scrub(400)
    assert s.frame == 49
    s.scrub(-3)
    assert s.frame == 0


def test_playback_wraps_within_the_loop_range():
    s = ViewState(num_frames=100)
    s.set_loop(60, 10)  # reversed: swapped
    assert (s.loop_start, s.loop_end) == (10, 60) and s.frame == 10  # the playhead moved into it
    s.scrub(58)
    assert s.advance(0.1, fps=30) == 59
    assert s.advance(0.1, fps=30) == 60
    assert s.advance(0.1, fps=30) == 10  # past the end: back to the start
    s.press("left")
    assert s.frame == 60  # stepping wraps within the loop too
    s.set_loop(-5, 500)
    assert (s.loop_start, s.loop_end) == (0, 99)


def test_a_slow_paint_plays_the_next_frame_instead_of_skipping():
    s = ViewState(num_frames=100)
    assert s.advance(2.0, fps=30) == 1  # 2 s per paint would skip 60 frames
    s.set_speed(4.0)
    assert s.advance(2.0, fps=30) == 5  # at most `speed` frames per paint
    assert s.advance(1 / 30, fps=30) == 9  # a fast paint follows wall time


def test_recording_steps_exactly_one_clip_frame_per_window_frame(tmp_path):
    s = ViewState(num_frames=100)
    first = s.start_recording(tmp_path)
    assert s.recording and first == tmp_path / "scale_render_view_000.mp4"
    for _ in range(3):
        s.advance(5.0, fps=30)  # however long a paint took
        s.recorded_frame()
    assert s.frame == 3
    assert s.stop_recording() == (first, 3) and not s.recording
    first.write_bytes(b"taken")
    assert s.start_recording(tmp_path) == tmp_path / "scale_render_view_001.mp4"
    assert s.recorded_frames == 0


def test_joint_sliders_set_degrees_clamped_and_reset_per_joint_or_all():
    s = ViewState()
    s.set_joint_rotation(18, [30.0, -45.0, 400.0])
    assert np.allclose(s.pose_offsets[18], np.radians([30.0, -45.0, 180.0]))
    assert np.allclose(s.joint_degrees(18), [30.0, -45.0, 180.0])
    s.set_joint_rotation(4, [10.0, 0.0, 0.0])
    s.reset_joint(18)
    assert not s.pose_offsets[18].any() and s.pose_offsets[4, 0] > 0
    s.reset_pose()
    assert not s.pose_offsets.any()


def test_the_pose_edit_key_changes_with_the_edit_and_returns_when_undone():
    s = ViewState()
    unedited = s.pose_edit_key()
    s.set_joint_rotation(5, [20.0, 0.0, 0.0])
    edited = s.pose_edit_key()
    s.set_joint_rotation(5, [21.0, 0.0, 0.0])
    assert len({unedited, edited, s.pose_edit_key()}) == 3
    s.set_joint_rotation(5, [20.0, 0.0, 0.0])
    assert s.pose_edit_key() == edited
    s.reset_pose()
    assert s.pose_edit_key() == unedited


def test_a_slider_rotation_is_applied_on_top_of_the_clip_pose():
    pose = np.zeros((24, 3), dtype=np.float32)
    pose[18] = [0.0, 0.0, 0.5]
    s = ViewState()
    s.set_joint_rotation(18, [90.0, 0.0, 0.0])
    rotated = rotate_joint(pose, s.pose_offsets)
    expected = (Rotation.from_euler("x", 90, degrees=True) * Rotation.from_rotvec([0.0, 0.0, 0.5])).as_rotvec()
    assert np.allclose(rotated[18], expected, atol=1e-6)
    assert np.allclose(rotated[:18], 0) and rotate_joint(pose, np.zeros((24, 3))) is pose


def test_camera_presets_and_follow():
    s = ViewState(num_frames=40)
    s.drag(30, 10, pan=True)
    s.scroll(2)
    s.camera_preset("back")
    assert (s.azimuth, s.elevation) == CAMERA_PRESETS["back"] and not s.pan.any() and s.zoom < 1  # zoom stays
    s.camera_preset("top")
    assert s.elevation == 80.0
    with pytest.raises(ValueError, match="front"):
        s.camera_preset("under")
    s.scrub(12)
    assert s.follow and s.aim_frame() == 12
    s.toggle_follow()
    s.scrub(30)
    assert not s.follow and s.aim_frame() == 12  # the camera stays where the body was
    s.toggle_follow()
    assert s.aim_frame() == 30


def test_modes_speed_and_opening_another_motion():
    s = ViewState(num_frames=100)
    s.set_mode("patches")
    s.set_mode("wireframe")  # not a mode: nothing changes
    assert s.mode == "patches"
    s.set_speed(100)
    assert s.speed == 8.0
    s.set_loop(20, 30)
    s.open_failed("x.bvh: no\n such file")
    assert s.open_error == "x.bvh: no such file" and s.num_frames == 100  # the clip stays
    s.set_joint_rotation(3, [5.0, 0.0, 0.0])
    s.motion_opened(40)
    assert (s.num_frames, s.frame, s.loop_start, s.loop_end, s.open_error) == (40, 0.0, 0, 39, None)
    assert s.pose_offsets[3, 0] > 0  # the pose edit stays


def test_the_look_ahead_thread_is_on_by_default_only_with_spare_cores(monkeypatch):
    from viewer import state

    for cores, expected in ((2, 0), (3, 0), (4, state.LOOK_AHEAD), (64, state.LOOK_AHEAD)):
        monkeypatch.setattr(state.os, "cpu_count", lambda cores=cores: cores)
        assert state.default_look_ahead() == expected


def test_look_controls_clamp_and_key_the_picture():
    s = ViewState(num_frames=10)
    before = s.look_key()
    s.set_point_scale(100.0)
    assert s.point_scale == 4.0
    s.set_point_scale(0.01)
    assert s.point_scale == 0.25 and s.look_key() != before
    s.set_background((2.0, 0.5, -1.0))
    assert s.background == (1.0, 0.5, 0.0)
    s.set_neural_size(300)  # not a size the network paints at: unchanged
    assert s.neural_size == 256
    s.set_neural_size(512)
    assert s.neural_size == 512
    # none of these changes SCALE's output: cached frames stay valid
    assert s.dress_key() == ViewState(num_frames=10).dress_key()


def test_an_outfit_blend_is_a_render_outfit_choice_and_keys_the_cache():
    from scale_render.outfit_choice import parse_outfit_choice

    s = ViewState(num_frames=10)
    assert s.blend_choice() is None
    s.use_blend(["blazerlong", "shortlong", "skirt"])
    assert s.blend_choice() == "blazerlong:1"
    first = s.dress_key()
    s.set_blend_weight(0, 0.5)
    s.set_blend_weight(1, 0.5)
    s.set_blend_weight(7, 1.0)  # no such outfit: unchanged
    s.set_blend_weight(2, -3.0)
    assert s.blend_choice() == "blazerlong:0.5,shortlong:0.5" and s.dress_key() != first
    assert parse_outfit_choice(s.blend_choice()) == {"blazerlong": 0.5, "shortlong": 0.5}
    for i in range(3):
        s.set_blend_weight(i, 0.0)
    assert s.blend_choice() is None  # all at 0: the model's first outfit
