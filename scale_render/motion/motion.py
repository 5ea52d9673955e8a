"""The canonical motion: what every loader returns and every body model consumes.

Conventions (the AMASS ones, so AMASS files need no conversion):

* ``poses[f, j]`` is the axis-angle (radians) of SMPL joint ``j`` relative to its parent, with the
  body's rest frame being SMPL's: Y up, facing +Z, T-pose, the character's left on +X.
* The world is **Z up**, metres, ground at z = 0. The root rotation ``poses[f, 0]`` maps the
  body's rest frame into the world, so a standing person has a root rotation of about +90°
  about X (Y up → Z up), exactly as in AMASS.
* ``trans[f]`` is the world position of the pelvis (root joint), in metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scale_render.errors import InputError
from scale_render.motion.skeleton import NUM_JOINTS


@dataclass
class Motion:
    """A clip in the canonical format.

    Attributes:
        poses: F×24×3 float32 axis-angle per SMPL joint (radians).
        trans: F×3 float32 pelvis position in the Z-up world (metres).
        fps: frames per second.
        source: where it came from (a path, or a description for generated motions).
        format: the file format it was read from (``"bvh"``, ``"amass"``, ``"smpl"``, ``"project"``, ...).
        mapped_joints: source joint name → SMPL joint name, for the joints the loader used.
        unmapped_joints: source joint names the loader found and ignored.
    """

    poses: np.ndarray
    trans: np.ndarray
    fps: float
    source: str = ""
    format: str = "project"
    mapped_joints: dict[str, str] = field(default_factory=dict)
    unmapped_joints: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        with np.errstate(over="ignore"):  # a value beyond float32's range becomes inf, which the check refuses
            self.poses = np.asarray(self.poses, dtype=np.float32)
            self.trans = np.asarray(self.trans, dtype=np.float32)
        check_motion_arrays(self.poses, self.trans, self.fps, self.source)

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first frame to one frame past the last."""
        return self.num_frames / self.fps

    def slice(self, start: int, stop: int) -> "Motion":
        """Frames ``start:stop`` as a new Motion."""
        return Motion(
            self.poses[start:stop],
            self.trans[start:stop],
            self.fps,
            self.source,
            self.format,
            dict(self.mapped_joints),
            list(self.unmapped_joints),
        )

    def resample(self, fps: float) -> "Motion":
        """The same motion at ``fps`` frames per second (slerp on rotations, linear on translation)."""
        poses, trans = resample_poses(self.poses, self.trans, self.fps, fps)
        return Motion(poses, trans, fps, self.source, self.format, dict(self.mapped_joints), list(self.unmapped_joints))


def check_motion_arrays(poses: np.ndarray, trans: np.ndarray, fps: float, source: str = "") -> None:
    """Raise :class:`InputError` unless ``poses`` is F×24×3, ``trans`` F×3, both finite, F ≥ 1, fps > 0."""
    if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(source, f"poses: expected F×{NUM_JOINTS}×3, got {'×'.join(map(str, poses.shape))}")
    if poses.shape[0] < 1:
        raise InputError(source, "poses: the motion has no frames")
    if trans.shape != (poses.shape[0], 3):
        raise InputError(source, f"trans: expected {poses.shape[0]}×3, got {'×'.join(map(str, trans.shape))}")
    if not np.isfinite(poses).all():
        raise InputError(source, "poses: contains NaN or infinite values")
    if not np.isfinite(trans).all():
        raise InputError(source, "trans: contains NaN or infinite values")
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(source, f"fps: expected a positive number, got {fps}")


def resample_poses(
    poses: np.ndarray, trans: np.ndarray, fps_in: float, fps_out: float
) -> tuple[np.ndarray, np.ndarray]:
    """Resample a clip in time.

    Args:
        poses: F×J×3 axis-angle. trans: F×3. fps_in, fps_out: frame rates.
    Returns:
        (poses G×J×3, trans G×3) with G = floor((F-1)·fps_out/fps_in) + 1 frames, sampled at
        t = g / fps_out; rotations by quaternion slerp, translation linearly.
    """
    if not (np.isfinite(fps_out) and fps_out > 0):
        raise InputError("--fps", f"expected a positive frame rate, got {fps_out}")
    num_in = poses.shape[0]
    if num_in == 1 or fps_in == fps_out:
        return poses.copy(), trans.copy()
    num_out = int(np.floor((num_in - 1) * fps_out / fps_in + 1e-9)) + 1
    t = np.arange(num_out) * (fps_in / fps_out)
    i0 = np.clip(np.floor(t).astype(np.int64), 0, num_in - 1)
    i1 = np.clip(i0 + 1, 0, num_in - 1)
    from scipy.spatial.transform import Rotation

    # slerp from frame i0 towards i1: R = R0 · exp(w · log(R0ᵀ R1)), the shorter way round
    r0 = Rotation.from_rotvec(poses[i0].reshape(-1, 3).astype(np.float64))
    r1 = Rotation.from_rotvec(poses[i1].reshape(-1, 3).astype(np.float64))
    w = np.repeat(t - i0, poses.shape[1])[:, None]
    out_poses = (r0 * Rotation.from_rotvec(w * (r0.inv() * r1).as_rotvec())).as_rotvec().reshape(num_out, -1, 3)
    wn = (t - i0)[:, None]
    out_trans = (1 - wn) * trans[i0] + wn * trans[i1]
    return out_poses.astype(np.float32), out_trans.astype(np.float32)
