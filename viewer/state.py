"""What the viewer shows and what its keys, mouse and GUI panels change, in plain code (no
window, no torch at import): the options, the state, and the joint rotation.

Panels (right of the picture): Playback (play/pause, timeline, speed, loop range), Look (mode),
Pose (the 24 joints; x/y/z sliders in degrees for the selected one, reset), Camera (presets,
follow the pelvis), Motion (open a file; or drop one on the window), Output (screenshot,
record an MP4), Stats (milliseconds per stage, cache) and Help.

Mouse: left-drag orbits, right-drag pans, wheel zooms, a click near a joint selects it.
Keys (H shows them on screen): Space play/pause · ←/→ one frame · [ ] speed ÷2/×2 ·
1–5 mode (points, normals, patches, neural, body) · J/K next/previous joint · Q/A, W/S, E/D
rotate the selected joint about its x, y, z · R reset the pose · P screenshot · Esc quit.
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MODE_KEYS = ("points", "normals", "patches", "neural", "body")
HELP = (
    "Space play/pause   Left/Right step a frame   [ ] speed /2 x2",
    "1-5 mode: points, normals, patches, neural, body",
    "drag orbit   right-drag pan   wheel zoom",
    "click or J/K pick a joint   Q/A W/S E/D rotate it about x, y, z",
    "R reset the pose   P screenshot   H this help   Esc quit",
)
NEURAL_SIZES = (128, 256, 512)
"""Sizes the neural mode can paint at (then scaled to the picture): 512² is native, 256² ~4× faster."""
POINT_SCALES = (0.25, 4.0)
"""The point-size slider's range, times the splat radius SCALE's point spacing gives."""
NEURAL_MAX_SIZE = 256
"""Neural mode paints at most this size and is scaled up, to stay interactive on a CPU."""
ROTATE_STEP = math.radians(10)
ROTATION_KEYS = {"q": (0, 1), "a": (0, -1), "w": (1, 1), "s": (1, -1), "e": (2, 1), "d": (2, -1)}
"""Key → (axis, sign) of a joint rotation by :data:`ROTATE_STEP`."""


@dataclass
class ViewerOptions:
    """What the window shows (``scale-render view`` options)."""

    motion: str
    outfit: str | None = None  # None: the default shipped outfit, or a multi-outfit run's first
    scale_run: str | None = None
    renderer_run: str | None = None
    mode: str = "points"
    size: int = 512
    fps: float = 30.0
    screenshot_dir: str = "."
    window: str = "pyglet"
    cache_mb: float = 512.0
    look_ahead: int = 0
    draw_points: bool = True  # splat modes drawn straight into the window, not read back and uploaded


CAMERA_PRESETS: dict[str, tuple[float, float]] = {
    "front": (0.0, 5.0),
    "side": (90.0, 5.0),
    "back": (180.0, 5.0),
    "top": (0.0, 80.0),
}
"""Preset name → (azimuth, elevation) in degrees; 80° is the highest the orbit goes."""
ROTATION_LIMIT_DEGREES = 180.0
"""Each joint-rotation slider spans ±this many degrees."""


@dataclass
class ViewState:
    """Everything the keys, the mouse and the GUI panels change.

    ``frame`` is the playhead (a float: playback advances by wall time). ``loop_start`` and
    ``loop_end`` (inclusive; None: the last frame) bound playback. ``pose_offsets`` holds one
    hand-set rotation per joint as x, y, z Euler angles in radians, applied on top of the clip
    (:func:`rotate_joint`). With ``follow`` off the camera stays aimed where the body was at
    ``held_frame``.
    """

    frame: float = 0.0
    playing: bool = True
    speed: float = 1.0
    mode: str = "points"
    azimuth: float = 20.0
    elevation: float = 8.0
    zoom: float = 1.0
    pan: np.ndarray = field(default_factory=lambda: np.zeros(2))
    joint: int = 18
    pose_offsets: np.ndarray = field(default_factory=lambda: np.zeros((24, 3)))
    show_help: bool = True
    num_frames: int = 1
    loop_start: int = 0
    loop_end: int | None = None
    follow: bool = True
    held_frame: int = 0
    recording: bool = False
    recording_path: Path | None = None
    recorded_frames: int = 0
    open_error: str | None = None
    outfit: str = ""
    blend_outfits: tuple[str, ...] = ()
    blend_weights: np.ndarray | None = None
    point_scale: float = 1.0
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    neural_size: int = NEURAL_MAX_SIZE
    look_error: str | None = None

    def __post_init__(self) -> None:
        if self.loop_end is None:
            self.loop_end = self.num_frames - 1

    # playback

    def press(self, key: str) -> str | None:
        """Apply a key by name (``space``, ``left``, ``right``, ``[``, ``]``, ``1``–``5``, ``j``,
        ``k``, ``r``, ``h``, ``q``/``a``, ``w``/``s``, ``e``/``d``); returns what only the window
        can do (``"screenshot"`` for ``p``), else None. Unknown keys change nothing."""
        if key == "space":
            self.playing = not self.playing
        elif key in ("left", "right"):
            self.step(1 if key == "right" else -1)
        elif key == "]":
            self.set_speed(self.speed * 2)
        elif key == "[":
            self.set_speed(self.speed / 2)
        elif key in ("1", "2", "3", "4", "5"):
            self.set_mode(MODE_KEYS[int(key) - 1])
        elif key in ("j", "k"):
            self.select_joint(self.joint + (1 if key == "j" else -1))
        elif key == "r":
            self.reset_pose()
        elif key == "h":
            self.show_help = not self.show_help
        elif key == "p":
            return "screenshot"
        elif key in ROTATION_KEYS:
            axis, sign = ROTATION_KEYS[key]
            self.pose_offsets[self.joint, axis] += sign * ROTATE_STEP
        return None

    def loop_length(self) -> int:
        """How many frames the loop range holds."""
        return self.loop_end - self.loop_start + 1

    def wrap(self, frame: float) -> float:
        """``frame`` brought into the loop range, wrapping around its ends."""
        return self.loop_start + (frame - self.loop_start) % self.loop_length()

    def step(self, frames: int) -> None:
        """Pause and move the playhead by whole ``frames`` within the loop range."""
        self.playing = False
        self.frame = self.wrap(int(self.frame) + frames)

    def advance(self, seconds: float, fps: float) -> int:
        """Move the playhead by ``seconds`` of wall time when playing, within the loop range;
        returns the frame to show.

        It moves at most ``max(1, speed)`` frames per call: a slow (first-pass) paint plays every
        frame more slowly rather than skipping most of them (so a second pass replays cached
        frames). While recording it moves exactly ``speed`` frames per call, so the video keeps
        the clip's timing however long each frame takes to paint.
        """
        if self.playing:
            most = max(1.0, self.speed)
            moved = self.speed if self.recording else min(self.speed * seconds * fps, most)
            self.frame = self.wrap(self.frame + moved)
        return self.shown_frame()

    def shown_frame(self) -> int:
        """The clip frame the playhead is on."""
        return int(self.frame) % self.num_frames

    def scrub(self, frame: float) -> None:
        """Put the playhead on ``frame`` (clamped to the clip); playing or not stays as it was."""
        self.frame = float(np.clip(int(frame), 0, self.num_frames - 1))

    def set_loop(self, start: int, end: int) -> None:
        """Play only frames ``start``..``end`` (inclusive; clamped to the clip, swapped if reversed);
        the playhead moves into the range if it lies outside."""
        start, end = (int(np.clip(v, 0, self.num_frames - 1)) for v in (start, end))
        self.loop_start, self.loop_end = min(start, end), max(start, end)
        if not self.loop_start <= self.frame < self.loop_end + 1:
            self.frame = float(self.loop_start)

    def set_speed(self, speed: float) -> None:
        """Playback speed, within 1/8–8×."""
        self.speed = float(np.clip(speed, 0.125, 8.0))

    def set_mode(self, mode: str) -> None:
        """Show ``mode`` (one of :data:`MODE_KEYS`; anything else changes nothing)."""
        if mode in MODE_KEYS:
            self.mode = mode

    # look

    def set_point_scale(self, scale: float) -> None:
        """Splat size, as a multiple of the one SCALE's point spacing gives (within :data:`POINT_SCALES`)."""
        self.point_scale = float(np.clip(scale, *POINT_SCALES))

    def set_background(self, rgb) -> None:
        """Colour of the points modes' empty pixels (RGB in [0, 1])."""
        self.background = tuple(float(np.clip(c, 0.0, 1.0)) for c in rgb)

    def set_neural_size(self, size: int) -> None:
        """The neural mode's painting size (one of :data:`NEURAL_SIZES`; anything else changes nothing)."""
        if size in NEURAL_SIZES:
            self.neural_size = int(size)

    def use_blend(self, outfits: list[str], first_weight: float = 1.0) -> None:
        """A multi-outfit model: one weight per outfit (in its code order), all on the first."""
        self.blend_outfits = tuple(outfits)
        self.blend_weights = np.zeros(len(outfits))
        if outfits:
            self.blend_weights[0] = first_weight

    def set_blend_weight(self, index: int, weight: float) -> None:
        """The weight of outfit ``index`` of a multi-outfit model, in [0, 1]."""
        if self.blend_weights is not None and 0 <= index < len(self.blend_weights):
            self.blend_weights[index] = float(np.clip(weight, 0.0, 1.0))

    def blend_choice(self) -> str | None:
        """The blend as ``render --outfit`` takes it (``A:0.5,B:0.5``); None: no blend, or every
        weight at 0 (the model's first outfit)."""
        if self.blend_weights is None or not self.blend_weights.any():
            return None
        return ",".join(f"{n}:{w:.3g}" for n, w in zip(self.blend_outfits, self.blend_weights) if w > 0)

    def dress_key(self) -> tuple:
        """What SCALE's output depends on besides the frame and the pose edit: the outfit."""
        return (self.outfit, self.blend_choice())

    def look_key(self) -> tuple:
        """What the picture depends on in the Look panel (besides the mode)."""
        return (*self.dress_key(), self.point_scale, self.background, self.neural_size)

    def motion_opened(self, num_frames: int) -> None:
        """A new clip of ``num_frames`` replaces the old one: playhead, loop and held camera aim
        start over (the pose edit and the camera stay)."""
        self.num_frames = num_frames
        self.frame, self.loop_start, self.loop_end, self.held_frame = 0.0, 0, num_frames - 1, 0
        self.open_error = None

    def open_failed(self, reason: str) -> None:
        """A motion file could not be opened: keep the clip, show ``reason`` (one line)."""
        self.open_error = " ".join(reason.split())

    # pose

    def select_joint(self, joint: int) -> None:
        """Select joint ``joint`` (wrapping around the 24)."""
        self.joint = joint % 24

    def joint_degrees(self, joint: int) -> list[float]:
        """The hand-set x, y, z rotation of ``joint`` in degrees."""
        return [math.degrees(v) for v in self.pose_offsets[joint]]

    def set_joint_rotation(self, joint: int, degrees_xyz) -> None:
        """Set the hand-set x, y, z rotation (degrees, each within ±180) of ``joint``."""
        degrees = np.clip(np.asarray(degrees_xyz, dtype=np.float64), -ROTATION_LIMIT_DEGREES, ROTATION_LIMIT_DEGREES)
        self.pose_offsets[joint % 24] = np.radians(degrees)

    def reset_joint(self, joint: int) -> None:
        """Remove the hand-set rotation of ``joint``."""
        self.pose_offsets[joint % 24] = 0

    def reset_pose(self) -> None:
        """Remove every hand-set rotation."""
        self.pose_offsets[:] = 0

    def pose_edit_key(self) -> bytes:
        """A short digest of the pose edit (equal edits, equal keys; no edit: ``b""``), for caching."""
        if not self.pose_offsets.any():
            return b""
        return hashlib.blake2b(
            np.ascontiguousarray(self.pose_offsets, dtype=np.float64).tobytes(), digest_size=8
        ).digest()

    # camera

    def drag(self, dx: float, dy: float, pan: bool) -> None:
        """A mouse drag of (dx, dy) pixels: orbit (left button) or pan (right)."""
        if pan:
            self.pan += np.array([dx, dy]) * 0.004
        else:
            self.azimuth = (self.azimuth - 0.4 * dx) % 360
            self.elevation = float(np.clip(self.elevation + 0.3 * dy, -60, 80))

    def scroll(self, steps: float) -> None:
        """Wheel steps zoom in (positive) or out, within 0.3–3×."""
        self.zoom = float(np.clip(self.zoom * (0.9**steps), 0.3, 3.0))

    def camera_preset(self, name: str) -> None:
        """Look from a preset (:data:`CAMERA_PRESETS`), centred (no pan); the zoom stays."""
        if name not in CAMERA_PRESETS:
            raise ValueError(f"unknown camera preset {name!r}: expected one of {', '.join(CAMERA_PRESETS)}")
        self.azimuth, self.elevation = CAMERA_PRESETS[name]
        self.pan = np.zeros(2)

    def toggle_follow(self) -> None:
        """Follow the pelvis, or stop: the camera then stays aimed where the body is now."""
        self.follow = not self.follow
        self.held_frame = self.shown_frame()

    def aim_frame(self) -> int:
        """The frame whose (smoothed) pelvis the camera aims at."""
        return self.shown_frame() if self.follow else self.held_frame

    def pick(self, joints_uv: np.ndarray, joints_depth: np.ndarray, click: tuple[float, float], radius: float) -> bool:
        """Select the joint nearest a click (pixels; joints J×2 projected, J depths) if one lies
        within ``radius`` pixels in front of the camera; returns whether one was."""
        distance = np.sqrt(((joints_uv - np.asarray(click)) ** 2).sum(-1))
        distance[joints_depth <= 0] = np.inf
        nearest = int(distance.argmin())
        if distance[nearest] < radius:
            self.joint = nearest
            return True
        return False

    # recording

    def start_recording(self, folder: str | Path) -> Path:
        """Start recording into the next free ``scale_render_view_NNN.mp4`` of ``folder``; returns it."""
        self.recording_path = next_free_path(Path(folder), "scale_render_view_", ".mp4")
        self.recording, self.recorded_frames = True, 0
        return self.recording_path

    def recorded_frame(self) -> None:
        """One more frame went into the recording."""
        self.recorded_frames += 1

    def stop_recording(self) -> tuple[Path | None, int]:
        """Stop recording; returns the video's path and how many frames it holds."""
        self.recording = False
        return self.recording_path, self.recorded_frames


def next_free_path(folder: Path, prefix: str, suffix: str) -> Path:
    """``folder/<prefix>NNN<suffix>`` with the lowest NNN not taken yet."""
    number = 0
    while (folder / f"{prefix}{number:03d}{suffix}").exists():
        number += 1
    return folder / f"{prefix}{number:03d}{suffix}"


LOOK_AHEAD = 8
"""Frames the look-ahead thread dresses after the shown one, where it helps."""
LOOK_AHEAD_MIN_CORES = 4
"""Fewer cores: no look-ahead. On 2 cores it competes with the window's own paints and slowed a
clip's first pass from 12.7 to 10.3 frames/s (``scripts/bench_viewer.py --look-ahead 0|8``)."""


def default_look_ahead() -> int:
    """:data:`LOOK_AHEAD` frames on a machine of :data:`LOOK_AHEAD_MIN_CORES` or more cores, else 0."""
    return LOOK_AHEAD if (os.cpu_count() or 1) >= LOOK_AHEAD_MIN_CORES else 0


def display_problem() -> str | None:
    """Why no window can open here, or None."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return (
            "no display (DISPLAY is not set): run it in a desktop session, or headless with "
            "xvfb-run -a scale-render view ..."
        )
    return None


def rotate_joint(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Apply hand-set rotations (24×3 x, y, z Euler angles in radians, extrinsic: about the
    fixed x, then y, then z axes) on top of a motion pose (24×3 axis-angle): R = R_offset · R_pose."""
    from scipy.spatial.transform import Rotation

    if not offset.any():
        return pose
    rotation = Rotation.from_euler("xyz", offset.astype(np.float64)) * Rotation.from_rotvec(pose.astype(np.float64))
    return rotation.as_rotvec().astype(np.float32)
