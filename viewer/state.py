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
    import torch

    from scale_render.rotations import rotmat_to_rotvec, rotvec_to_rotmat

    if not offset.any():
        return pose
    rotation = rotvec_to_rotmat(torch.as_tensor(offset, dtype=torch.float32)) @ rotvec_to_rotmat(
        torch.as_tensor(pose, dtype=torch.float32)
    )
    return rotmat_to_rotvec(rotation).numpy()
