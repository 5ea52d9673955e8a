"""Procedural motions for variety in the synthetic training data.

Three kinds, each a canonical :class:`~scale_render.motion.Motion` at the requested fps and
deterministic for a seed:

* :func:`random_pose_trajectory`: smooth random poses within anatomical joint limits, standing;
* :func:`walk_cycle`: a parametric walk: feet on a gait timeline (heel strike, flat foot, heel
  rise, swing), legs by inverse kinematics, so the foot on the floor does not skate;
* :func:`arm_gestures`: standing with arms raised, reaching forward, waving, crossed, with a
  torso twist; reaching stretches the garments across the back and shoulders, which the real
  clips rarely do.

Joint limits (:data:`JOINT_LIMITS_DEG`) are per-axis ranges of the axis-angle components in
degrees, in SMPL's rest frame (X = the character's left, Y = up, Z = forward). They hold for
every frame of every generator (the last step clamps to them). Feet are put on the floor without
the body model, by forward kinematics of a fixed skeleton with a few sole points
(:data:`REST_JOINTS`, :data:`FOOT_CONTACTS`, measured on Anny's neutral body): the lowest sole
point is at z = 0. For another phenotype use :func:`ground_on_body`, which uses the mesh itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from scale_render.motion.motion import Motion
from scale_render.motion.skeleton import JOINT_INDEX, NUM_JOINTS, SMPL_JOINTS, SMPL_PARENTS

KINDS = ("walk", "gestures", "random")
"""Motion kinds in the order :func:`procedural_motions` cycles through them."""

# --------------------------------------------------------------------------------------------
# Joint limits
# --------------------------------------------------------------------------------------------

_CENTRAL_LIMITS = {
    # The root carries the global orientation (heading); it is not an anatomical joint.
    "pelvis": ((-180, 180), (-180, 180), (-180, 180)),
    "spine1": ((-10, 15), (-15, 15), (-8, 8)),
    "spine2": ((-8, 12), (-12, 12), (-8, 8)),
    "spine3": ((-8, 12), (-12, 12), (-8, 8)),
    "neck": ((-25, 35), (-40, 40), (-20, 20)),
    "head": ((-20, 25), (-30, 30), (-15, 15)),
}
# Left side; signs: hip flexion −X, abduction +Z, external rotation +Y; knee flexion +X; ankle
# plantarflexion +X; toe extension −X; collar elevation +Z, protraction −Y; shoulder raise +Z,
# forward −Y; elbow flexion −Y; wrist/finger flexion −Z.
_LEFT_LIMITS = {
    "left_hip": ((-120, 30), (-40, 45), (-25, 45)),
    "left_knee": ((0, 130), (-10, 10), (-5, 5)),
    "left_ankle": ((-25, 45), (-25, 25), (-25, 25)),
    "left_foot": ((-50, 20), (-5, 5), (-5, 5)),
    "left_collar": ((-15, 15), (-25, 15), (-10, 30)),
    "left_shoulder": ((-120, 90), (-130, 60), (-100, 100)),
    "left_elbow": ((-30, 30), (-140, 0), (-10, 10)),
    "left_wrist": ((-60, 60), (-30, 25), (-70, 60)),
    "left_hand": ((-10, 10), (-10, 10), (-70, 10)),
}


def _mirror_range(axes):
    """The right side's ranges: mirroring through the sagittal plane maps (x, y, z) → (x, −y, −z)."""
    (x, y, z) = axes
    return (x, (-y[1], -y[0]), (-z[1], -z[0]))


JOINT_LIMITS_DEG: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    **_CENTRAL_LIMITS,
    **_LEFT_LIMITS,
    **{name.replace("left_", "right_"): _mirror_range(axes) for name, axes in _LEFT_LIMITS.items()},
}
"""SMPL joint → ((x_min, x_max), (y_min, y_max), (z_min, z_max)) of its axis-angle, degrees."""


def joint_limits() -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) 24×3 radians, in SMPL joint order."""
    table = np.array([JOINT_LIMITS_DEG[name] for name in SMPL_JOINTS], dtype=np.float64)  # 24×3×2
    return np.radians(table[..., 0]), np.radians(table[..., 1])


def clamp_to_limits(poses: np.ndarray) -> np.ndarray:
    """F×24×3 axis-angle clamped per component to :data:`JOINT_LIMITS_DEG`."""
    lower, upper = joint_limits()
    return np.clip(poses, lower, upper)


MIRROR = np.array([1.0, -1.0, -1.0])
"""Multiply a left joint's axis-angle by this for the mirrored right joint."""

# --------------------------------------------------------------------------------------------
# The fixed skeleton that puts the feet on the floor
# --------------------------------------------------------------------------------------------

REST_JOINTS = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.1019, -0.0115, -0.0029],
        [-0.1019, -0.0115, -0.0029],
        [0.0, 0.0673, -0.0331],
        [0.1351, -0.4005, 0.0294],
        [-0.1351, -0.4005, 0.0294],
        [0.0, 0.2107, -0.0185],
        [0.1766, -0.7990, -0.0070],
        [-0.1766, -0.7990, -0.0070],
        [0.0, 0.3434, -0.0427],
        [0.1903, -0.8461, 0.1289],
        [-0.1903, -0.8461, 0.1289],
        [0.0, 0.5093, -0.0033],
        [0.0220, 0.4425, 0.0147],
        [-0.0220, 0.4425, 0.0147],
        [0.0, 0.6063, 0.0311],
        [0.1616, 0.4171, 0.0063],
        [-0.1616, 0.4171, 0.0063],
        [0.4141, 0.4171, 0.0063],
        [-0.4141, 0.4171, 0.0063],
        [0.6412, 0.4171, 0.0063],
        [-0.6412, 0.4171, 0.0063],
        [0.7415, 0.4115, 0.0163],
        [-0.7415, 0.4115, 0.0163],
    ]
)
"""24×3 SMPL joint positions of Anny's neutral body in the T-pose, SMPL rest frame, pelvis at 0 (m)."""

_LEFT_SOLE = (
    # (joint, offset from that joint in the rest frame): heel back, heel sides, ball sides on
    # the ankle; toe tip and toe side on the toe joint. The lowest sole vertex of the rest body
    # is 0.870 m below the pelvis.
    ("left_ankle", (0.003, -0.063, -0.048)),
    ("left_ankle", (-0.017, -0.071, -0.018)),
    ("left_ankle", (0.023, -0.071, -0.018)),
    ("left_ankle", (-0.032, -0.071, 0.102)),
    ("left_ankle", (0.045, -0.069, 0.082)),
    ("left_foot", (-0.030, -0.023, 0.049)),
    ("left_foot", (0.015, -0.021, 0.026)),
)
FOOT_CONTACTS: tuple[tuple[int, tuple[float, float, float]], ...] = tuple(
    [(JOINT_INDEX[j], off) for j, off in _LEFT_SOLE]
    + [(JOINT_INDEX[j.replace("left_", "right_")], (-off[0], off[1], off[2])) for j, off in _LEFT_SOLE]
)
"""(joint index, offset in the rest frame) of the sole points, left foot then right foot."""

STANDING_ROOT = np.array([np.pi / 2, 0.0, 0.0])
"""Root axis-angle of a person standing upright facing −Y (Y-up body frame → Z-up world)."""


def forward_kinematics(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations and joint positions of the fixed skeleton (pelvis at the origin).

    Args:
        poses: F×24×3 axis-angle.
    Returns:
        (rotations F×24×3×3, joints F×24×3), world Z-up when the root rotation is a world one.
    """
    num_frames = poses.shape[0]
    local = Rotation.from_rotvec(poses.reshape(-1, 3)).as_matrix().reshape(num_frames, NUM_JOINTS, 3, 3)
    world = np.empty_like(local)
    joints = np.zeros((num_frames, NUM_JOINTS, 3))
    world[:, 0] = local[:, 0]
    for j in range(1, NUM_JOINTS):
        parent = SMPL_PARENTS[j]
        world[:, j] = world[:, parent] @ local[:, j]
        joints[:, j] = joints[:, parent] + world[:, parent] @ (REST_JOINTS[j] - REST_JOINTS[parent])
    return world, joints


def sole_points(poses: np.ndarray) -> np.ndarray:
    """F×C×3 sole points (left foot's first, see :data:`FOOT_CONTACTS`) relative to the pelvis."""
    world, joints = forward_kinematics(poses)
    index = np.array([j for j, _ in FOOT_CONTACTS])
    offsets = np.array([o for _, o in FOOT_CONTACTS])
    return joints[:, index] + np.einsum("fcij,cj->fci", world[:, index], offsets)


def floor_height(poses: np.ndarray) -> np.ndarray:
    """F pelvis heights that put the lowest sole point of each frame on the floor (z = 0)."""
    return -sole_points(poses)[..., 2].min(axis=1)


def ground_on_body(motion: Motion, body, batch: int = 64) -> Motion:
    """``motion`` with its pelvis height shifted per frame so that the body's lowest vertex is at z = 0.

    Exact for any body model or phenotype (the built-in grounding assumes Anny's neutral legs).
    """
    trans = motion.trans.copy()
    faces = body.surface_faces.unique()
    for start in range(0, motion.num_frames, batch):
        stop = min(start + batch, motion.num_frames)
        posed = body.pose_numpy(motion.poses[start:stop], motion.trans[start:stop])
        trans[start:stop, 2] -= posed.vertices[:, faces, 2].amin(dim=1).numpy()
    return Motion(motion.poses, trans, motion.fps, motion.source, motion.format)


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------


def _rng(seed) -> np.random.Generator:
    return np.random.default_rng(seed)


def _frame_times(num_frames: int, fps: float) -> np.ndarray:
    if num_frames < 1:
        raise ValueError(f"num_frames must be positive, got {num_frames}")
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    return np.arange(num_frames) / float(fps)


def root_rotvec(
    heading: np.ndarray, lean: np.ndarray | float = 0.0, twist: np.ndarray | float = 0.0, roll: np.ndarray | float = 0.0
) -> np.ndarray:
    """F×3 root axis-angle: heading about world Z (radians; 0 faces −Y), then the standing
    rotation, then a body-frame lean (+ forward), twist about the body's up axis and roll."""
    heading = np.atleast_1d(np.asarray(heading, dtype=np.float64))
    body = np.stack(
        [np.broadcast_to(np.asarray(a, dtype=np.float64), heading.shape).reshape(-1) for a in (lean, twist, roll)],
        axis=-1,
    )
    rot = (
        Rotation.from_euler("z", heading.reshape(-1, 1))
        * Rotation.from_rotvec(STANDING_ROOT)
        * Rotation.from_euler("XYZ", body)
    )
    return rot.as_rotvec().reshape(*heading.shape, 3)


def facing_direction(heading: np.ndarray | float) -> np.ndarray:
    """...×3 world direction a body with this heading faces: (sin h, −cos h, 0)."""
    heading = np.asarray(heading, dtype=np.float64)
    return np.stack([np.sin(heading), -np.cos(heading), np.zeros_like(heading)], axis=-1)


def left_direction(heading: np.ndarray | float) -> np.ndarray:
    """...×3 world direction of the character's left: (cos h, sin h, 0)."""
    heading = np.asarray(heading, dtype=np.float64)
    return np.stack([np.cos(heading), np.sin(heading), np.zeros_like(heading)], axis=-1)


def left_arm_rotvec(direction, twist_deg=0.0) -> np.ndarray:
    """Left shoulder axis-angle that points the upper arm along ``direction``.

    The arm takes the smallest rotation from the T-pose (+X) to ``direction`` (rest frame:
    X left, Y up, Z forward), then turns about its own axis by ``twist_deg``. With no twist the
    elbow then flexes towards the front for an arm hanging down, towards the midline for an arm
    pointing forward; a twist of −90° on a sideways arm flexes the forearm upwards.

    Args:
        direction: ...×3 (any length). twist_deg: ... degrees.
    Returns:
        ...×3 axis-angle.
    """
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    shape = d.shape[:-1]
    d = d.reshape(-1, 3)
    x = np.array([1.0, 0.0, 0.0])
    axis = np.cross(x, d)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.arctan2(sin[:, 0], d @ x)
    axis = np.where(sin > 1e-9, axis / np.maximum(sin, 1e-12), np.array([0.0, 0.0, 1.0]))
    swing = Rotation.from_rotvec(axis * angle[:, None])
    twist = Rotation.from_rotvec(d * np.radians(np.broadcast_to(twist_deg, shape).reshape(-1, 1)))
    return (twist * swing).as_rotvec().reshape(*shape, 3)


def _keyframe_curve(times: np.ndarray, key_times: np.ndarray, key_values: np.ndarray) -> np.ndarray:
    """Monotone cubic (PCHIP) interpolation of K keyframes K×... at T times → T×...: smooth (C¹)
    and never overshooting the keyframes, so limits that hold for keyframes hold throughout."""
    return PchipInterpolator(key_times, key_values, axis=0)(times)


def _key_times(rng: np.random.Generator, duration: float, spacing=(0.5, 1.0)) -> np.ndarray:
    """Keyframe times covering [0, duration] with random gaps in ``spacing`` (s); starts before 0
    so the first frame is not a keyframe in every clip."""
    gaps = rng.uniform(*spacing, size=int(np.ceil(duration / spacing[0])) + 3)
    times = np.concatenate([[0.0], np.cumsum(gaps)]) - rng.uniform(0, spacing[0])
    return times[: np.searchsorted(times, duration) + 2]


def _finish(poses: np.ndarray, xy: np.ndarray, fps: float, source: str) -> Motion:
    """Clamp to the limits (the root is free), put the feet on the floor, wrap up as a Motion.

    Args:
        poses: F×24×3. xy: F×2 pelvis position on the floor.
    """
    poses = poses.copy()
    poses[:, 1:] = clamp_to_limits(poses)[:, 1:]
    z = floor_height(poses)
    trans = np.concatenate([xy, z[:, None]], axis=1)
    return Motion(poses.astype(np.float32), trans.astype(np.float32), float(fps), source, "procedural")


# --------------------------------------------------------------------------------------------
# Random poses
# --------------------------------------------------------------------------------------------

_SUPPORT_LEG = {  # a leg that carries the weight bends little (left side, degrees)
    "left_hip": ((-30, 10), (-20, 20), (-10, 15)),
    "left_knee": ((0, 45), (-5, 5), (-3, 3)),
    "left_ankle": ((-20, 25), (-10, 10), (-10, 10)),
    "left_foot": ((-15, 5), (0, 0), (0, 0)),
}
_FREE_LEG = {  # the other one may lift (knee up, kick, bent back)
    "left_hip": ((-100, 25), (-30, 35), (-15, 40)),
    "left_knee": ((0, 130), (-10, 10), (-5, 5)),
    "left_ankle": ((-25, 45), (-20, 20), (-20, 20)),
    "left_foot": ((-30, 15), (-5, 5), (-5, 5)),
}


def _leg_ranges(table: dict, side: str) -> dict[int, np.ndarray]:
    """Joint index → 3×2 radians, for one side."""
    out = {}
    for name, axes in table.items():
        if side == "right":
            name, axes = name.replace("left_", "right_"), _mirror_range(axes)
        out[JOINT_INDEX[name]] = np.radians(np.array(axes, dtype=np.float64))
    return out


def _arm_outside_torso(poses: np.ndarray) -> np.ndarray:
    """K bool: both upper arms keep out of the torso (not pointing down-and-inward across it)."""
    ok = np.ones(poses.shape[0], dtype=bool)
    for shoulder, collar, side in ((16, 13, 1.0), (17, 14, -1.0)):
        rot = Rotation.from_rotvec(poses[:, collar]) * Rotation.from_rotvec(poses[:, shoulder])
        d = rot.apply(np.array([side, 0.0, 0.0]))
        inward, down, forward = -side * d[:, 0], -d[:, 1], d[:, 2]
        ok &= ~((inward > -0.15) & (down > 0.3) & (forward < 0.35))
        ok &= forward > -0.75  # no arm folded flat behind the back
    return ok


def random_pose_trajectory(num_frames: int, fps: float, seed=0) -> Motion:
    """Smooth random poses within :data:`JOINT_LIMITS_DEG`, standing on the floor.

    Keyframes every 0.5–1 s, each joint component drawn uniformly within its limits (legs: one
    leg, or both, carry the weight with a small range; a free leg may lift), moved from the
    previous keyframe by at most 150°/s, then joined by monotone cubic interpolation. The heading
    drifts slowly; the pelvis height keeps the lowest sole point on the floor.

    Returns:
        Motion with poses F×24×3, trans F×3, ``source="procedural:random"``.
    """
    rng = _rng(seed)
    times = _frame_times(num_frames, fps)
    key_times = _key_times(rng, times[-1])
    num_keys = key_times.shape[0]
    lower, upper = joint_limits()
    support = {side: _leg_ranges(_SUPPORT_LEG, side) for side in ("left", "right")}
    free = {side: _leg_ranges(_FREE_LEG, side) for side in ("left", "right")}
    keys = np.zeros((num_keys, NUM_JOINTS, 3))
    max_step = np.radians(150.0)
    previous = None
    for k in range(num_keys):
        # 24 candidate keyframes at once; the first whose arms keep out of the torso is taken
        lo = np.repeat(lower[None], 24, 0)
        hi = np.repeat(upper[None], 24, 0)
        free_side = rng.choice(["none", "left", "right"], p=[0.5, 0.25, 0.25])
        for side in ("left", "right"):
            table = free[side] if side == free_side else support[side]
            for j, rng_axes in table.items():
                lo[:, j], hi[:, j] = rng_axes[:, 0], rng_axes[:, 1]
        candidates = rng.uniform(lo, hi)
        if previous is not None:
            gap = key_times[k] - key_times[k - 1]
            candidates = previous + np.clip(candidates - previous, -max_step * gap, max_step * gap)
        ok = _arm_outside_torso(candidates)
        previous = candidates[int(np.argmax(ok))] if ok.any() else (previous if previous is not None else candidates[0])
        keys[k] = previous
    poses = _keyframe_curve(times, key_times, keys)
    heading_keys = rng.uniform(0, 2 * np.pi) + np.cumsum(rng.uniform(-0.35, 0.35, num_keys))
    poses[:, 0] = root_rotvec(_keyframe_curve(times, key_times, heading_keys))
    sway = _keyframe_curve(times, key_times, rng.uniform(-0.03, 0.03, (num_keys, 2)))
    xy = rng.uniform(-0.5, 0.5, 2) + sway
    return _finish(poses, xy, fps, "procedural:random")


# --------------------------------------------------------------------------------------------
# Walking
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class WalkParams:
    """The random choices of one walk (angles in degrees, lengths in metres).

    Attributes:
        speed: forward speed of the pelvis along the facing direction (m/s), 1.0–1.5.
        cadence: steps per second (two steps per stride), growing with speed.
        heading: radians; the walk goes along (sin h, −cos h, 0).
        start_phase: phase of the left leg at t = 0 (cycles; 0 = left heel strike).
        start_xy: pelvis position at t = 0.
        step_width: lateral distance between the two feet's tracks.
        toe_out: outward turn of each foot. clearance: how high the swinging ankle rises above
            the straight path from toe-off to heel strike (peak early in swing).
        strike_pitch: toes-up angle of the foot at heel strike. push_off: heel-up angle at toe-off.
        arm_swing: shoulder swing amplitude. arm_down: how far the arms hang below the T-pose.
        elbow: mean elbow flexion. pelvis_twist: yaw amplitude of the pelvis.
        lean: forward lean of the trunk (spread over the spine). sway: lateral pelvis sway.
    """

    speed: float
    cadence: float
    heading: float
    start_phase: float
    start_xy: tuple[float, float]
    step_width: float
    toe_out: float
    clearance: float
    strike_pitch: float
    push_off: float
    arm_swing: float
    arm_down: float
    elbow: float
    pelvis_twist: float
    lean: float
    sway: float

    @property
    def stride_frequency(self) -> float:
        """Gait cycles (strides) per second."""
        return self.cadence / 2.0

    @property
    def stride_length(self) -> float:
        """Distance a foot moves per cycle (two steps)."""
        return self.speed / self.stride_frequency


def walk_parameters(seed=0) -> WalkParams:
    """The parameters :func:`walk_cycle` uses for ``seed``."""
    rng = _rng(seed)
    speed = rng.uniform(1.0, 1.5)
    return WalkParams(
        speed=float(speed),
        cadence=float(1.45 + 0.37 * speed + rng.uniform(-0.08, 0.08)),
        heading=float(rng.uniform(0, 2 * np.pi)),
        start_phase=float(rng.uniform(0, 1)),
        start_xy=(float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5))),
        step_width=float(rng.uniform(0.16, 0.24)),
        toe_out=float(rng.uniform(2, 7)),
        clearance=float(rng.uniform(0.07, 0.10)),
        strike_pitch=float(rng.uniform(15, 25)),
        push_off=float(rng.uniform(50, 60)),
        arm_swing=float(rng.uniform(12, 28)),
        arm_down=float(rng.uniform(72, 82)),
        elbow=float(rng.uniform(12, 30)),
        pelvis_twist=float(rng.uniform(3, 7)),
        lean=float(rng.uniform(0, 5)),
        sway=float(rng.uniform(0.01, 0.025)),
    )


# Stance timeline of a foot, in cycles after its heel strike: the foot rolls down about the heel,
# stays flat, rolls up about the toe joint, and leaves the floor at DUTY (the usual 60/40 split).
HEEL_ROCKER, HEEL_RISE, DUTY = 0.10, 0.30, 0.60
OVER_FOOT = 0.24
"""Phase at which the pelvis passes over the flat foot's ankle."""
# (forward, up) from the ankle of the points a standing foot turns about, and their heights: the
# heel's floor point, and the toe joint (the toes stay flat on the floor while the heel rises)
_HEEL_PIVOT, _HEEL_PIVOT_HEIGHT = np.array([-0.018, -0.0705]), 0.0
_TOE_PIVOT, _TOE_PIVOT_HEIGHT = np.array([0.1359, -0.0471]), 0.0234
_KNEE_AT_REACH = np.radians(8.0)  # how straight a stance leg may get
TOE_EXTENSION = np.radians(48.0)  # the most the toes bend up at push-off


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """0 → 1 with zero velocity and acceleration at both ends."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def _pitch_offset(offset: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """A (forward, up) foot offset turned toes-up by ``pitch`` (radians). offset 2, pitch T → T×2."""
    c, s = np.cos(pitch), np.sin(pitch)
    return np.stack([offset[0] * c - offset[1] * s, offset[0] * s + offset[1] * c], axis=-1)


def _foot_track(
    params: WalkParams, phase: np.ndarray, lag: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where one foot is: ankle forward position, ankle height, foot pitch (toes up, radians).

    Args:
        phase: T left-leg phases (cycles, unwrapped); the pelvis is at forward S·phase.
        lag: this leg's phase lag behind the left leg (0 or 0.5).
    Returns:
        (forward T, height T, pitch T, swing T): a foot on the floor never moves: it turns about
        its heel or its toe point, which stay put; ``swing`` is −1 on the floor, else the share of
        the swing done (0 → 1). In swing the ankle follows a cubic leaving with the velocity the
        push-off gave it and arriving at rest, lifted early in the swing by ``clearance``.
        The pitch in swing is nominal (the ankle angle is blended instead, see :func:`_walk_poses`).
    """
    stride = params.stride_length
    leg_phase = phase - lag
    cycle = np.floor(leg_phase)
    u = leg_phase - cycle
    flat_ankle = stride * (cycle + lag + OVER_FOOT)  # ankle of the flat foot in this cycle
    strike, push = np.radians(params.strike_pitch), np.radians(params.push_off)
    rise = np.clip((u - HEEL_RISE) / (DUTY - HEEL_RISE), 0.0, 1.0)

    def rolled(pivot_offset, pivot_height, pitch, ankle_flat):
        pivot = ankle_flat + pivot_offset[0]
        turned = _pitch_offset(pivot_offset, pitch)
        return pivot - turned[..., 0], pivot_height - turned[..., 1]

    # stance: heel rocker, flat, heel rise (speeding up until toe-off)
    pitch = np.where(u < HEEL_ROCKER, strike * (1 - _min_jerk(u / HEEL_ROCKER)), 0.0)
    pitch = np.where(u > HEEL_RISE, -push * rise**2, pitch)
    forward, height = rolled(_HEEL_PIVOT, _HEEL_PIVOT_HEIGHT, pitch, flat_ankle)
    toe_forward, toe_height = rolled(_TOE_PIVOT, _TOE_PIVOT_HEIGHT, pitch, flat_ankle)
    forward = np.where(u > HEEL_RISE, toe_forward, forward)
    height = np.where(u > HEEL_RISE, toe_height, height)
    # swing: from the toe-off pose of this cycle to the heel-strike pose of the next
    w = np.clip((u - DUTY) / (1 - DUTY), 0.0, 1.0)
    off_forward, off_height = rolled(_TOE_PIVOT, _TOE_PIVOT_HEIGHT, np.full_like(u, -push), flat_ankle)
    on_forward, on_height = rolled(_HEEL_PIVOT, _HEEL_PIVOT_HEIGHT, np.full_like(u, strike), flat_ankle + stride)
    # ankle velocity at toe-off (per unit of swing share): d(ankle)/d(pitch) · d(pitch)/dw
    off = _TOE_PIVOT
    dpitch_dw = -push * 2.0 / (DUTY - HEEL_RISE) * (1 - DUTY)
    v_forward = (off[0] * np.sin(-push) + off[1] * np.cos(-push)) * dpitch_dw
    v_height = -(off[0] * np.cos(-push) - off[1] * np.sin(-push)) * dpitch_dw
    h00, h10, h01 = 2 * w**3 - 3 * w**2 + 1, w**3 - 2 * w**2 + w, -2 * w**3 + 3 * w**2
    lift = params.clearance * w**2 * (1 - w) ** 4.5 / (0.3077**2 * 0.6923**4.5)  # peak at 31 %
    swing = u >= DUTY
    forward = np.where(swing, h00 * off_forward + h10 * v_forward + h01 * on_forward, forward)
    height = np.where(swing, h00 * off_height + h10 * v_height + h01 * on_height + lift, height)
    pitch = np.where(swing, -push + _min_jerk(w) * (strike + push), pitch)
    return forward, height, pitch, np.where(swing, w, -1.0)


def _leg_ik(target: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Hip and knee axis-angle that put the ankle at ``target`` (T×3, from the hip, pelvis frame).

    The knee angle follows from the hip–ankle distance (law of cosines on the rest leg, which is
    not straight); the hip then takes the smallest rotation that aims the bent leg at the target,
    so the knee keeps pointing forward. Out-of-reach targets leave the knee straight.
    """
    hip, knee, ankle = (JOINT_INDEX[f"{side}_{j}"] for j in ("hip", "knee", "ankle"))
    thigh = REST_JOINTS[knee] - REST_JOINTS[hip]
    shin = REST_JOINTS[ankle] - REST_JOINTS[knee]
    # |D|² = |t|² + |s|² + 2 t·R_x(θ) s, and t·R_x(θ) s = c0 + P cos θ + Q sin θ
    c0 = thigh[0] * shin[0]
    p = thigh[1] * shin[1] + thigh[2] * shin[2]
    q = thigh[2] * shin[1] - thigh[1] * shin[2]
    k = (np.einsum("ti,ti->t", target, target) - thigh @ thigh - shin @ shin) / 2 - c0
    magnitude, phi0 = np.hypot(p, q), np.arctan2(q, p)
    bend = np.maximum(phi0 + np.arccos(np.clip(k / magnitude, -1, 1)), 0.0)
    knee_rot = Rotation.from_rotvec(np.stack([bend, np.zeros_like(bend), np.zeros_like(bend)], -1))
    leg = thigh + knee_rot.apply(shin)
    axis = np.cross(leg, target)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    cos = np.einsum("ti,ti->t", leg, target)[:, None]
    angle = np.arctan2(sin, cos)
    hip_rotvec = np.where(sin > 1e-12, axis / np.maximum(sin, 1e-12), 0.0) * angle
    return hip_rotvec, knee_rot.as_rotvec()


def _walk_poses(
    params: WalkParams,
    phase: np.ndarray,
    pelvis_height: np.ndarray | None = None,
    swing_ankles: dict[str, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The walk at left-leg phases ``phase``, heading 0 (facing −Y), pelvis forward at S·phase.

    Args:
        pelvis_height: T heights; None computes, per frame, the highest pelvis that every foot on
            the floor can reach (used by :func:`_pelvis_height_profile`).
        swing_ankles: side → 2×3 ankle axis-angle at toe-off and at heel strike; in swing the
            ankle blends between them (a swinging foot follows its shin, it is not held level).
            None keeps the nominal foot pitch throughout.
    Returns:
        (poses T×24×3, pelvis T×3 in the heading-0 world, highest reachable pelvis T).
    """
    num = phase.shape[0]
    rad = np.radians
    poses = np.zeros((num, NUM_JOINTS, 3))
    twist = -rad(params.pelvis_twist) * np.cos(2 * np.pi * phase)  # left hip forward at left heel strike
    roll = rad(1.5) * np.cos(2 * np.pi * (phase - 0.3))  # the pelvis drops on the swing side
    poses[:, 0] = root_rotvec(np.zeros(num), lean=rad(2.0), twist=twist, roll=roll)
    root = Rotation.from_rotvec(poses[:, 0])
    forward_dir, left_dir, up = np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    sway = params.sway * np.cos(2 * np.pi * (phase - OVER_FOOT))  # over the foot that carries the weight
    pelvis_xy = params.stride_length * phase[:, None] * forward_dir + sway[:, None] * left_dir
    tracks = {}
    reach = np.full(num, np.inf)
    for side, lag, sign in (("left", 0.0, 1.0), ("right", 0.5, -1.0)):
        forward, height, pitch, swing_share = _foot_track(params, phase, lag)
        ankle = forward[:, None] * forward_dir + sign * params.step_width / 2 * left_dir + height[:, None] * up
        hip_world = root.apply(REST_JOINTS[JOINT_INDEX[f"{side}_hip"]])
        # the highest pelvis from which this leg still reaches its ankle with the knee at 8°, for a
        # foot on the floor or about to land (so the pelvis comes down in time for heel strike
        # rather than the swinging leg locking straight)
        on_floor = (swing_share < 0) | (swing_share > 0.5)
        horizontal = np.linalg.norm((ankle - pelvis_xy - hip_world)[:, :2], axis=1)
        leg_length = np.linalg.norm(_leg_vector(side, _KNEE_AT_REACH))
        top = ankle[:, 2] + np.sqrt(np.maximum(leg_length**2 - horizontal**2, 0.0)) - hip_world[:, 2]
        reach = np.where(on_floor, np.minimum(reach, top), reach)
        tracks[side] = (ankle, pitch, hip_world, swing_share)
    height = reach if pelvis_height is None else pelvis_height
    pelvis = pelvis_xy + height[:, None] * up
    for side, lag, sign in (("left", 0.0, 1.0), ("right", 0.5, -1.0)):
        ankle, pitch, hip_world, swing_share = tracks[side]
        target = root.inv().apply(ankle - pelvis - hip_world)
        hip_rotvec, knee_rotvec = _leg_ik(target, side)
        poses[:, JOINT_INDEX[f"{side}_hip"]] = hip_rotvec
        poses[:, JOINT_INDEX[f"{side}_knee"]] = knee_rotvec
        # the foot's world orientation (toes up by pitch, turned out) expressed under the shin
        foot = (
            Rotation.from_rotvec(STANDING_ROOT)
            * Rotation.from_euler("Y", sign * rad(params.toe_out))
            * Rotation.from_rotvec(np.stack([-pitch, np.zeros(num), np.zeros(num)], -1))
        )
        shin = root * Rotation.from_rotvec(hip_rotvec) * Rotation.from_rotvec(knee_rotvec)
        ankle_rotvec = (shin.inv() * foot).as_rotvec()
        toes = np.clip(pitch, -TOE_EXTENSION, 0.0)  # the toes stay on the floor while the heel rises
        if swing_ankles is not None:
            in_swing = swing_share >= 0
            blend = _min_jerk(swing_share)[:, None]
            ends = swing_ankles[side]
            ankle_rotvec = np.where(in_swing[:, None], ends[0] + blend * (ends[1] - ends[0]), ankle_rotvec)
            toes = np.where(in_swing, -TOE_EXTENSION * (1 - blend[:, 0]), toes)
        poses[:, JOINT_INDEX[f"{side}_ankle"]] = ankle_rotvec
        poses[:, JOINT_INDEX[f"{side}_foot"], 0] = toes
        # an arm swings forward with the opposite leg: the left arm with the right hip
        swing = params.arm_swing * np.cos(2 * np.pi * (phase - lag + 0.5))
        down = rad(params.arm_down)
        hanging = np.array([np.cos(down), -np.sin(down), 0.0])
        direction = Rotation.from_euler("x", -rad(swing)[:, None]).apply(hanging)  # forward is +Z
        forward_part = np.clip(swing / max(params.arm_swing, 1e-6), 0, 1)
        elbow = np.stack([np.zeros(num), -rad(params.elbow + 12.0 * forward_part), np.zeros(num)], -1)
        mirror = MIRROR if side == "right" else 1.0
        poses[:, JOINT_INDEX[f"{side}_shoulder"]] = left_arm_rotvec(direction) * mirror
        poses[:, JOINT_INDEX[f"{side}_elbow"]] = elbow * mirror
    for name in ("spine1", "spine2", "spine3"):
        poses[:, JOINT_INDEX[name], 1] = -0.5 * twist  # the shoulders turn against the pelvis
        poses[:, JOINT_INDEX[name], 0] = rad(params.lean) / 3
    poses[:, JOINT_INDEX["neck"], 1] = -0.3 * twist  # the head keeps looking ahead
    return poses, pelvis, reach


def _leg_vector(side: str, bend: float) -> np.ndarray:
    """Hip → ankle vector of the rest leg with the knee bent by ``bend`` radians."""
    hip, knee, ankle = (JOINT_INDEX[f"{side}_{j}"] for j in ("hip", "knee", "ankle"))
    shin = Rotation.from_rotvec([bend, 0.0, 0.0]).apply(REST_JOINTS[ankle] - REST_JOINTS[knee])
    return REST_JOINTS[knee] - REST_JOINTS[hip] + shin


def _pelvis_height_profile(params: WalkParams, samples: int = 512, window: float = 0.05) -> np.ndarray:
    """Pelvis height over one cycle (at phases k/samples): the highest the feet on the floor allow.

    That limit has kinks where the weight passes from foot to foot; a minimum filter over
    ±``window`` cycles followed by a smoothing kernel of the same half-width rounds them off
    while staying below the limit everywhere (no leg is ever asked to stretch further).
    """
    phase = np.arange(samples) / samples
    _, _, reach = _walk_poses(params, phase)
    half = max(1, int(round(window * samples)))
    offsets = np.arange(-half, half + 1)
    eroded = np.min(reach[(np.arange(samples)[:, None] + offsets) % samples], axis=1)
    kernel = np.cos(0.5 * np.pi * offsets / (half + 1)) ** 2
    kernel /= kernel.sum()
    return (eroded[(np.arange(samples)[:, None] + offsets) % samples] * kernel).sum(axis=1)


def walk_cycle(num_frames: int, fps: float, seed=0) -> Motion:
    """A parametric walk along a random heading at 1.0–1.5 m/s (see :class:`WalkParams`).

    The feet follow a gait timeline (heel strike, flat foot, heel rise, toe-off at 62 %, swing)
    and stay put while on the floor; the legs reach them by inverse kinematics; the pelvis moves
    forward at the chosen speed, sways over the supporting foot, turns with the stride and bobs
    as high as the supporting legs allow (lowest in double support). The arms swing against the
    legs and the shoulders turn against the pelvis.

    Returns:
        Motion with poses F×24×3, trans F×3, ``source="procedural:walk"``.
    """
    params = walk_parameters(seed)
    times = _frame_times(num_frames, fps)
    profile = _pelvis_height_profile(params)
    phase = params.start_phase + params.stride_frequency * times
    samples = profile.shape[0]

    def height_at(phases):
        return np.interp(np.mod(phases, 1.0) * samples, np.arange(samples + 1), np.append(profile, profile[0]))

    ends = {}
    for side, lag in (("left", 0.0), ("right", 0.5)):
        at = np.array([lag + DUTY - 1e-9, lag + 1.0])  # the last instant on the floor, heel strike
        ends[side] = _walk_poses(params, at, height_at(at))[0][:, JOINT_INDEX[f"{side}_ankle"]]
    poses, pelvis, _ = _walk_poses(params, phase, height_at(phase), ends)
    # the walk was built facing −Y from the origin: turn it to the heading and move it to the start
    turn = Rotation.from_euler("z", params.heading)
    poses[:, 0] = (turn * Rotation.from_rotvec(poses[:, 0])).as_rotvec()
    xy = turn.apply(np.c_[pelvis[:, :2] - pelvis[0, :2], np.zeros(num_frames)])[:, :2] + np.asarray(params.start_xy)
    return _finish(poses, xy, fps, "procedural:walk")


# --------------------------------------------------------------------------------------------
# Arm gestures
# --------------------------------------------------------------------------------------------

GESTURES = ("rest", "raise", "reach", "wave", "cross")


def _gesture_arm(rng: np.random.Generator, gesture: str, active: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(collar, shoulder, elbow) axis-angle of the left arm for a gesture (the idle arm rests)."""
    rad = np.radians
    if not active or gesture == "rest":
        down = rad(rng.uniform(65, 80))
        d = [np.cos(down), -np.sin(down), rng.uniform(-0.1, 0.15)]
        return np.zeros(3), left_arm_rotvec(d), np.array([0.0, -rad(rng.uniform(5, 25)), 0.0])
    if gesture == "raise":
        if rng.random() < 0.5:  # up through the side
            up = rad(rng.uniform(40, 80))
            d = [np.cos(up), np.sin(up), rng.uniform(0.0, 0.3)]
        else:  # up through the front
            up = rad(rng.uniform(30, 70))
            d = [0.25, np.sin(up), np.cos(up)]
        collar = np.array([0.0, 0.0, rad(rng.uniform(8, 25))])
        return collar, left_arm_rotvec(d, rng.uniform(-20, 20)), np.array([0.0, -rad(rng.uniform(0, 25)), 0.0])
    if gesture == "reach":
        height = rad(rng.uniform(-25, 20))
        d = [rng.uniform(0.05, 0.35), np.sin(height), np.cos(height)]
        collar = np.array([0.0, -rad(rng.uniform(8, 20)), rad(rng.uniform(0, 10))])  # shoulder forward
        return collar, left_arm_rotvec(d, rng.uniform(-30, 10)), np.array([0.0, -rad(rng.uniform(0, 20)), 0.0])
    if gesture == "wave":
        up = rad(rng.uniform(-5, 30))
        d = [np.cos(up), np.sin(up), rng.uniform(0.0, 0.4)]
        return (
            np.array([0.0, 0.0, rad(rng.uniform(5, 15))]),
            left_arm_rotvec(d, -90.0),
            np.array([0.0, -rad(rng.uniform(75, 100)), 0.0]),
        )
    if gesture == "cross":
        down = rad(rng.uniform(40, 60))
        d = [0.25, -np.sin(down), np.cos(down)]
        collar = np.array([0.0, -rad(rng.uniform(5, 15)), 0.0])
        return collar, left_arm_rotvec(d, rng.uniform(-10, 10)), np.array([0.0, -rad(rng.uniform(100, 125)), 0.0])
    raise ValueError(f"unknown gesture {gesture!r}")


def arm_gestures(num_frames: int, fps: float, seed=0) -> Motion:
    """Standing, with a sequence of arm gestures of 1.2–2.5 s each.

    Gestures (:data:`GESTURES`): arms resting, raised (through the side or the front), reaching
    forward (with the shoulder blades forward and a slight lean), waving (upper arm to the side,
    forearm up, swinging at 1.5–2.5 Hz), crossed in front of the chest; one arm or both. The torso
    twists slowly, and towards a single reaching arm.

    Returns:
        Motion with poses F×24×3, trans F×3, ``source="procedural:gestures"``.
    """
    rng = _rng(seed)
    times = _frame_times(num_frames, fps)
    rad = np.radians
    key_times, keys, waves = [], [], []
    t = -rng.uniform(1.25, 2.5)  # the first gesture peaks before t = 0: no extrapolated start
    base = np.zeros((NUM_JOINTS, 3))
    while t <= times[-1] + 1e-9 or len(key_times) < 2:
        gesture = str(rng.choice(GESTURES, p=[0.1, 0.25, 0.3, 0.15, 0.2]))
        arms = "both" if gesture == "cross" else str(rng.choice(["left", "right", "both"]))
        duration = rng.uniform(1.2, 2.5)
        pose = base.copy()
        for side in ("left", "right"):
            mirror = MIRROR if side == "right" else 1.0
            collar, shoulder, elbow = _gesture_arm(rng, gesture, arms in (side, "both"))
            pose[JOINT_INDEX[f"{side}_collar"]] = collar * mirror
            pose[JOINT_INDEX[f"{side}_shoulder"]] = shoulder * mirror
            pose[JOINT_INDEX[f"{side}_elbow"]] = elbow * mirror
            pose[JOINT_INDEX[f"{side}_wrist"]] = rng.uniform(-0.3, 0.3, 3) * mirror
        lean = rng.uniform(3, 9) if gesture == "reach" else rng.uniform(-2, 3)
        twist = rng.uniform(-8, 8) + (8 if arms == "right" else -8 if arms == "left" else 0) * (gesture == "reach")
        for name in ("spine1", "spine2", "spine3"):
            pose[JOINT_INDEX[name]] = [rad(lean), rad(twist), rad(rng.uniform(-3, 3))]
        pose[JOINT_INDEX["neck"]] = [rad(rng.uniform(-10, 15)), rad(rng.uniform(-20, 20)), rad(rng.uniform(-5, 5))]
        for side in ("left", "right"):  # weight shifts from leg to leg
            mirror = MIRROR if side == "right" else 1.0
            hip = [rng.uniform(-8, 2), rng.uniform(-5, 8), rng.uniform(-3, 5)]
            pose[JOINT_INDEX[f"{side}_hip"]] = np.radians(hip) * mirror
            knee = rng.uniform(0, 12)
            pose[JOINT_INDEX[f"{side}_knee"]] = [rad(knee), 0.0, 0.0]
            pose[JOINT_INDEX[f"{side}_ankle"]] = [rad(rng.uniform(-5, 5)), 0.0, 0.0]
        reach_time = t + duration * rng.uniform(0.35, 0.5)
        key_times += [reach_time, t + duration]
        hold = pose + rng.normal(0, rad(3), pose.shape)
        keys += [pose, hold]
        if gesture == "wave":
            waves.append((reach_time, t + duration, rng.uniform(1.5, 2.5), rad(rng.uniform(15, 25)), arms))
        t += duration
    key_times = np.asarray(key_times)
    poses = _keyframe_curve(times, key_times, np.stack(keys))
    for start, stop, freq, amplitude, arms in waves:
        # a raised-cosine envelope so the wave fades in and out within its hold
        inside = (times > start) & (times < stop)
        envelope = np.where(inside, np.sin(np.pi * (times - start) / (stop - start)) ** 2, 0.0)
        wave = amplitude * envelope * np.sin(2 * np.pi * freq * (times - start))
        for side in ("left", "right"):
            if arms in (side, "both"):
                mirror = -1.0 if side == "right" else 1.0
                poses[:, JOINT_INDEX[f"{side}_elbow"], 1] += mirror * wave
    heading = rng.uniform(0, 2 * np.pi) + _keyframe_curve(times, key_times, rng.uniform(-0.15, 0.15, len(key_times)))
    poses[:, 0] = root_rotvec(heading)
    xy = np.broadcast_to(rng.uniform(-0.5, 0.5, 2), (num_frames, 2))
    return _finish(poses, xy, fps, "procedural:gestures")


# --------------------------------------------------------------------------------------------
# Mixing
# --------------------------------------------------------------------------------------------

GENERATORS = {"walk": walk_cycle, "gestures": arm_gestures, "random": random_pose_trajectory}


def procedural_motions(count: int, num_frames: int, fps: float, seed: int = 0) -> list[Motion]:
    """``count`` procedural motions, the kinds taken in turn (:data:`KINDS`).

    Motion ``i`` is ``GENERATORS[kind](num_frames, fps, seed=(seed, i))`` with
    ``source = f"procedural:{kind}:{i}"``, so any one can be regenerated alone.
    """
    motions = []
    for i in range(count):
        kind = KINDS[i % len(KINDS)]
        motion = GENERATORS[kind](num_frames, fps, seed=(seed, i))
        motion.source = f"procedural:{kind}:{i}"
        motions.append(motion)
    return motions
