"""What the viewer shows and what its keys and mouse change, in plain code (no window, no
torch at import): the options, the state, and the joint rotation.

Mouse: left-drag orbits, right-drag pans, wheel zooms, a click near a joint selects it.
Keys (H shows them on screen): Space play/pause · ←/→ one frame · [ ] speed ÷2/×2 ·
1–5 mode (points, normals, patches, neural, body) · J/K next/previous joint · Q/A, W/S, E/D
rotate the selected joint about its x, y, z · R reset the pose · P screenshot · Esc quit.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from scale_render.render_config import DEFAULT_OUTFIT

MODE_KEYS = ("points", "normals", "patches", "neural", "body")
HELP = (
    "Space play/pause   <- -> step   [ ] speed   1-5 mode   drag orbit   right-drag pan   wheel zoom",
    "click/J/K pick joint   Q/A W/S E/D rotate it   R reset pose   P screenshot   H help   Esc quit",
)
NEURAL_MAX_SIZE = 256
"""Neural mode paints at most this size and is scaled up, to stay interactive on a CPU."""
ROTATE_STEP = math.radians(10)
ROTATION_KEYS = {"q": (0, 1), "a": (0, -1), "w": (1, 1), "s": (1, -1), "e": (2, 1), "d": (2, -1)}
"""Key → (axis, sign) of a joint rotation by :data:`ROTATE_STEP`."""


@dataclass
class ViewerOptions:
    """What the window shows (``scale-render view`` options)."""

    motion: str
    outfit: str = DEFAULT_OUTFIT
    scale_run: str | None = None
    renderer_run: str | None = None
    mode: str = "points"
    size: int = 512
    fps: float = 30.0
    screenshot_dir: str = "."
    window: str = "pyglet"


@dataclass
class ViewState:
    """Everything the keys and the mouse change."""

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

    def press(self, key: str) -> str | None:
        """Apply a key by name (``space``, ``left``, ``right``, ``[``, ``]``, ``1``–``5``, ``j``,
        ``k``, ``r``, ``h``, ``q``/``a``, ``w``/``s``, ``e``/``d``); returns what only the window
        can do (``"screenshot"`` for ``p``), else None. Unknown keys change nothing."""
        if key == "space":
            self.playing = not self.playing
        elif key in ("left", "right"):
            step = 1 if key == "right" else -1
            self.playing, self.frame = False, (int(self.frame) + step) % self.num_frames
        elif key == "]":
            self.speed = min(8.0, self.speed * 2)
        elif key == "[":
            self.speed = max(0.125, self.speed / 2)
        elif key in ("1", "2", "3", "4", "5"):
            self.mode = MODE_KEYS[int(key) - 1]
        elif key in ("j", "k"):
            self.joint = (self.joint + (1 if key == "j" else -1)) % 24
        elif key == "r":
            self.pose_offsets[:] = 0
        elif key == "h":
            self.show_help = not self.show_help
        elif key == "p":
            return "screenshot"
        elif key in ROTATION_KEYS:
            axis, sign = ROTATION_KEYS[key]
            self.pose_offsets[self.joint, axis] += sign * ROTATE_STEP
        return None

    def advance(self, seconds: float, fps: float) -> int:
        """Move the playhead by ``seconds`` of wall time when playing; returns the frame to show."""
        if self.playing:
            self.frame = (self.frame + self.speed * seconds * fps) % self.num_frames
        return int(self.frame) % self.num_frames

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


def display_problem() -> str | None:
    """Why no window can open here, or None."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return (
            "no display (DISPLAY is not set): run it in a desktop session, or headless with "
            "xvfb-run -a scale-render view ..."
        )
    return None


def rotate_joint(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Apply a hand-set axis-angle offset (24×3) on top of a motion pose (24×3): R = R_offset · R_pose."""
    from scipy.spatial.transform import Rotation

    if not offset.any():
        return pose
    rotation = Rotation.from_rotvec(offset.astype(np.float64)) * Rotation.from_rotvec(pose.astype(np.float64))
    return rotation.as_rotvec().astype(np.float32)
