"""BVH motion capture files → the canonical SMPL motion.

Reading happens in two steps: :func:`parse_bvh` turns the text into a :class:`BvhClip`
(skeleton + F×C channel values, no interpretation), and :func:`bvh_to_motion` retargets it onto
the 24 SMPL joints. The math is split into one small function per step, each with its shapes:

1. :func:`euler_channels_to_rotmat`: each joint's rotation channels, in the order its CHANNELS
   line lists them, compose as intrinsic rotations R = R_c1(a1) · R_c2(a2) · R_c3(a3) (degrees).
2. :func:`forward_kinematics_rotations`: G_j = G_parent(j) · R_j, in the BVH frame (Y up, the
   character faces +Z, the OFFSET skeleton is the rest pose).
3. :func:`rest_alignment`: BVH rest poses differ in how the limbs are held (CMU: legs spread
   20°, the 3dsMax CMU release: arms hanging down, Mixamo: T-pose), while SMPL's zero pose is a
   T-pose with straight legs. For the limb joints (hips, knees, shoulders, elbows, wrists,
   hands) a constant rotation C_s takes SMPL's rest bone direction onto the file's rest bone
   direction, and the SMPL global rotation is G_b · C_s. Other segments inherit their SMPL
   parent's C: the spine, neck, head and collars sit the same way in every rest pose (C = I),
   and a foot is held by its shin (a CMU foot is flat on the floor in the spread-leg rest pose,
   so it shares the shin's 20°). A BVH whose rest pose is an ideal T-pose gets C = I
   everywhere, i.e. SMPL global = G_b.
4. :func:`smpl_global_rotations` + :func:`global_to_local_smpl`: joints unmapped in the file
   take their SMPL parent's global rotation (local identity); BVH joints between two mapped
   ones are absorbed into the next mapped joint; local = G_parent(s)^T · G_s. The root's world
   rotation is A · G_root with A = +90° about X, taking the BVH's Y-up frame into the canonical
   Z-up world (a character facing +Z in the file faces −Y in the world).
5. :func:`detect_unit_scale` picks metres/cm/inches/CMU ASF units/mm from the rest leg length,
   and :func:`pelvis_positions` gives the root translation, which keeps the file's own ground
   (CMU: y = 0 is the floor).

Joint names map to SMPL through :data:`BVH_JOINT_MAP` (extend it with
:func:`register_bvh_joint_names`) plus :data:`BVH_NAMING_CONVENTIONS`, which settle names that
mean different joints in different releases (``LeftShoulder`` is the collar bone when the file
also has ``LeftArm``, the shoulder when it has ``LeftCollar``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
from scipy.spatial.transform import Rotation

from scale_render.errors import InputError, read_user_bytes
from scale_render.motion.motion import Motion
from scale_render.motion.skeleton import JOINT_INDEX, NUM_JOINTS, SMPL_JOINTS, SMPL_PARENTS

# ---------------------------------------------------------------------------------------------
# Joint names

BVH_JOINT_MAP: dict[str, str] = {
    # pelvis
    "hips": "pelvis",
    "hip": "pelvis",
    "pelvis": "pelvis",
    # legs: CMU Motionbuilder release and Mixamo
    "leftupleg": "left_hip",
    "leftleg": "left_knee",
    "leftfoot": "left_ankle",
    "lefttoebase": "left_foot",
    "rightupleg": "right_hip",
    "rightleg": "right_knee",
    "rightfoot": "right_ankle",
    "righttoebase": "right_foot",
    # legs: CMU 3dsMax release
    "lefthip": "left_hip",
    "leftknee": "left_knee",
    "leftankle": "left_ankle",
    "lefttoe": "left_foot",
    "righthip": "right_hip",
    "rightknee": "right_knee",
    "rightankle": "right_ankle",
    "righttoe": "right_foot",
    # spine and head: CMU 3dsMax release (the Motionbuilder and Mixamo spines are conventions below)
    "lowerback": "spine1",
    "chest": "spine2",
    "chest2": "spine3",
    "lowerneck": "neck",
    "neck": "neck",
    "head": "head",
    # arms: names with one meaning everywhere (LeftShoulder is settled per file)
    "leftcollar": "left_collar",
    "leftarm": "left_shoulder",
    "leftforearm": "left_elbow",
    "leftelbow": "left_elbow",
    "lefthand": "left_wrist",
    "leftwrist": "left_wrist",
    "rightcollar": "right_collar",
    "rightarm": "right_shoulder",
    "rightforearm": "right_elbow",
    "rightelbow": "right_elbow",
    "righthand": "right_wrist",
    "rightwrist": "right_wrist",
    # hand segments below the wrist: CMU Motionbuilder (LeftFingerBase) and 3dsMax (lhand)
    "leftfingerbase": "left_hand",
    "lhand": "left_hand",
    "rightfingerbase": "right_hand",
    "rhand": "right_hand",
    # Unreal mannequin
    "thigh_l": "left_hip",
    "calf_l": "left_knee",
    "foot_l": "left_ankle",
    "ball_l": "left_foot",
    "thigh_r": "right_hip",
    "calf_r": "right_knee",
    "foot_r": "right_ankle",
    "ball_r": "right_foot",
    "spine_01": "spine1",
    "spine_02": "spine2",
    "spine_03": "spine3",
    "neck_01": "neck",
    "clavicle_l": "left_collar",
    "upperarm_l": "left_shoulder",
    "lowerarm_l": "left_elbow",
    "hand_l": "left_wrist",
    "clavicle_r": "right_collar",
    "upperarm_r": "right_shoulder",
    "lowerarm_r": "right_elbow",
    "hand_r": "right_wrist",
}
"""Lower-case source joint name (namespace stripped) → SMPL joint name."""

BVH_NAMING_CONVENTIONS: list[tuple[str, tuple[str, ...], dict[str, str]]] = [
    # (group, trigger names, overrides): per group, the first entry with a trigger joint in the
    # file applies its overrides on top of BVH_JOINT_MAP.
    (
        "arms",
        ("leftarm", "rightarm"),  # CMU Motionbuilder release, Mixamo
        {"leftshoulder": "left_collar", "rightshoulder": "right_collar"},
    ),
    (
        "arms",
        ("leftcollar", "rightcollar", "leftelbow", "rightelbow"),  # CMU 3dsMax release
        {"leftshoulder": "left_shoulder", "rightshoulder": "right_shoulder"},
    ),
    (
        "spine",
        ("lowerback",),  # CMU: LowerBack, Spine, Spine1
        {"spine": "spine2", "spine1": "spine3"},
    ),
    (
        "spine",
        ("spine2",),  # Mixamo: Spine, Spine1, Spine2
        {"spine": "spine1", "spine1": "spine2", "spine2": "spine3"},
    ),
    (
        "spine",
        ("spine",),  # a lone Spine (+ Chest): the lowest spine joint
        {"spine": "spine1"},
    ),
]
"""Names whose SMPL joint depends on which other joints the file has."""


def register_bvh_joint_names(names: Mapping[str, str]) -> None:
    """Add source joint names to :data:`BVH_JOINT_MAP` (case-insensitive, namespace stripped).

    Names listed in :data:`BVH_NAMING_CONVENTIONS` are still decided by the convention when one
    of its trigger joints is present.
    """
    for source, smpl in names.items():
        if smpl not in JOINT_INDEX:
            raise ValueError(f"{smpl!r} is not an SMPL joint; expected one of {', '.join(SMPL_JOINTS)}")
        BVH_JOINT_MAP[normalize_joint_name(source)] = smpl


def normalize_joint_name(name: str) -> str:
    """``'mixamorig:LeftUpLeg'`` → ``'leftupleg'``: the lookup key (namespace and DAG path stripped)."""
    return name.rsplit("|", 1)[-1].rsplit(":", 1)[-1].strip().lower()


# ---------------------------------------------------------------------------------------------
# Parsing

MAX_JOINTS = 4096
"""More joints (incl. End Sites) than any real rig: a file beyond it is treated as corrupt."""

MAX_ABS_VALUE = 1e9
"""Channel values beyond this are corrupt (no angle or length in any unit gets near it)."""

# Looked up lower-cased: exporters disagree on "Xrotation" / "XRotation".
_CHANNEL_NAMES = {f"{a}{k}": (a.upper(), k) for a in "xyz" for k in ("position", "rotation")}


@dataclass
class BvhJoint:
    """One HIERARCHY entry. ``channels`` are (axis, kind) pairs, e.g. ("Z", "rotation"), in file order."""

    name: str
    parent: int
    offset: np.ndarray  # 3, file units
    channels: tuple[tuple[str, str], ...]
    first_channel: int  # column of its first channel in a MOTION row
    is_end_site: bool
    line: int


@dataclass
class BvhClip:
    """A parsed BVH file. ``values`` is F×C (C = total channels, in HIERARCHY order)."""

    path: str
    joints: list[BvhJoint]
    values: np.ndarray
    frame_time: float
    fps: float

    @property
    def num_frames(self) -> int:
        return int(self.values.shape[0])


def parse_bvh(path: str | Path) -> BvhClip:
    """Read a BVH file into a :class:`BvhClip`, raising :class:`InputError` (with a line number) on any defect."""
    path = str(path)
    raw = read_user_bytes(path, "a .bvh file")
    if not raw.strip():
        raise InputError(path, "file is empty, expected a BVH file (HIERARCHY ... MOTION ...)")
    lines = raw.decode("utf-8-sig", errors="replace").splitlines()
    joints, motion_line = _parse_hierarchy(path, lines)
    num_channels = sum(len(j.channels) for j in joints)
    if num_channels == 0:
        raise InputError(path, "HIERARCHY declares no CHANNELS, so there is no motion to read")
    frame_time, fps, values = _parse_motion(path, lines, motion_line, num_channels)
    return BvhClip(path, joints, values, frame_time, fps)


def _tokens(lines: list[str], start: int, stop: int) -> list[tuple[str, int]]:
    """(token, 1-based line number) for the whitespace-separated tokens of ``lines[start:stop]``."""
    return [(tok, i + 1) for i in range(start, stop) for tok in lines[i].split()]


def _parse_number(path: str, tok: tuple[str, int], what: str) -> float:
    try:
        value = float(tok[0])
    except ValueError:
        raise InputError(path, f"line {tok[1]}: {what}: expected a number, got {tok[0]!r}") from None
    if not math.isfinite(value) or abs(value) > MAX_ABS_VALUE:
        raise InputError(path, f"line {tok[1]}: {what}: {tok[0]!r} is not a usable number")
    return value


def _parse_hierarchy(path: str, lines: list[str]) -> tuple[list[BvhJoint], int]:
    """Joints in file order (parents before children) and the index of the MOTION line."""
    first = next((i for i, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise InputError(path, "file is empty, expected a BVH file (HIERARCHY ... MOTION ...)")
    if lines[first].split()[0] != "HIERARCHY":
        raise InputError(
            path,
            f"line {first + 1}: expected 'HIERARCHY' at the start of a BVH file, got {lines[first].strip()[:40]!r}",
        )
    motion_line = next((i for i in range(first + 1, len(lines)) if lines[i].split()[:1] == ["MOTION"]), None)
    if motion_line is None:
        raise InputError(path, "no MOTION section (the file may be truncated)")
    toks = _tokens(lines, first + 1, motion_line)
    joints: list[BvhJoint] = []
    stack: list[int] = []  # open joints, innermost last; explicit so deep nesting cannot overflow
    num_channels = 0
    has_offset: set[int] = set()
    pos = 0

    def take(expected: str | None = None) -> tuple[str, int]:
        nonlocal pos
        if pos >= len(toks):
            where = f"line {toks[-1][1]}" if toks else f"line {motion_line + 1}"
            raise InputError(path, f"{where}: HIERARCHY ends early" + (f", expected {expected!r}" if expected else ""))
        tok = toks[pos]
        pos += 1
        if expected is not None and tok[0] != expected:
            raise InputError(path, f"line {tok[1]}: expected {expected!r}, got {tok[0][:40]!r}")
        return tok

    while True:
        tok = take()
        word, line = tok
        if word in ("ROOT", "JOINT"):
            if (word == "ROOT") != (not joints):
                raise InputError(
                    path,
                    f"line {line}: "
                    + ("JOINT before the ROOT" if word == "JOINT" else "a second ROOT: only one is supported"),
                )
            # Names may contain spaces ("Bip01 L Thigh"): the rest of the line, up to a '{'.
            name_toks = []
            while pos < len(toks) and toks[pos][1] == line and toks[pos][0] != "{":
                name_toks.append(take()[0])
            if not name_toks:
                raise InputError(path, f"line {line}: {word} without a name")
            _open_joint(path, joints, stack, " ".join(name_toks), line, is_end_site=False)
            take("{")
        elif word == "End":
            take("Site")
            if not stack:
                raise InputError(path, f"line {line}: End Site outside any joint")
            _open_joint(path, joints, stack, f"{joints[stack[-1]].name}_end", line, is_end_site=True)
            take("{")
        elif word == "OFFSET":
            if not stack or stack[-1] in has_offset:
                raise InputError(path, f"line {line}: unexpected OFFSET")
            joints[stack[-1]].offset = np.array([_parse_number(path, take(), "OFFSET") for _ in range(3)])
            has_offset.add(stack[-1])
        elif word == "CHANNELS":
            joint = joints[stack[-1]] if stack else None
            if joint is None or joint.is_end_site or joint.channels:
                raise InputError(path, f"line {line}: unexpected CHANNELS")
            count_tok = take()
            if not _is_small_uint(count_tok[0]) or int(count_tok[0]) > 6:
                raise InputError(
                    path, f"line {count_tok[1]}: CHANNELS: expected a count from 0 to 6, got {count_tok[0][:40]!r}"
                )
            names = [take() for _ in range(int(count_tok[0]))]
            for name, name_line in names:
                if name.lower() not in _CHANNEL_NAMES:
                    raise InputError(
                        path,
                        f"line {name_line}: unknown channel {name[:40]!r}, expected "
                        "Xposition/Yposition/Zposition/Xrotation/Yrotation/Zrotation",
                    )
            joint.channels = tuple(_CHANNEL_NAMES[n.lower()] for n, _ in names)
            joint.first_channel = num_channels
            num_channels += len(joint.channels)
        elif word == "}":
            if not stack:
                raise InputError(path, f"line {line}: unmatched '}}'")
            closed = stack.pop()
            if closed not in has_offset:
                raise InputError(path, f"line {joints[closed].line}: joint {joints[closed].name!r} has no OFFSET")
            if not stack:
                break
        else:
            raise InputError(path, f"line {line}: unexpected {word[:40]!r} in HIERARCHY")
    if pos != len(toks):
        raise InputError(path, f"line {toks[pos][1]}: unexpected {toks[pos][0][:40]!r} after the skeleton")
    return joints, motion_line


def _open_joint(path: str, joints: list[BvhJoint], stack: list[int], name: str, line: int, is_end_site: bool) -> None:
    if len(joints) >= MAX_JOINTS:
        raise InputError(path, f"line {line}: more than {MAX_JOINTS} joints")
    joints.append(BvhJoint(name, stack[-1] if stack else -1, np.zeros(3), (), 0, is_end_site, line))
    stack.append(len(joints) - 1)


def _parse_motion(path: str, lines: list[str], motion_line: int, num_channels: int) -> tuple[float, float, np.ndarray]:
    """(frame time, fps, F×C values) from the MOTION section starting at ``lines[motion_line]``."""
    if lines[motion_line].split() != ["MOTION"]:
        raise InputError(path, f"line {motion_line + 1}: expected 'MOTION' alone on its line")
    rest = [i for i in range(motion_line + 1, len(lines)) if lines[i].strip()]
    if len(rest) < 2:
        raise InputError(
            path,
            f"line {motion_line + 1}: MOTION must be followed by 'Frames:' and "
            "'Frame Time:' lines (the file may be truncated)",
        )
    frames_i, time_i, rows = rest[0], rest[1], rest[2:]
    declared = _header_value(path, lines, frames_i, "Frames:")
    if not _is_small_uint(declared):
        raise InputError(path, f"line {frames_i + 1}: Frames: expected a whole number, got {declared[:40]!r}")
    num_declared = int(declared)
    frame_time_text = _header_value(path, lines, time_i, "Frame Time:")
    frame_time = _parse_number(path, (frame_time_text, time_i + 1), "Frame Time")
    if not 1e-5 <= frame_time <= 10.0:
        raise InputError(
            path,
            f"line {time_i + 1}: Frame Time: expected seconds per frame between 1e-5 and 10, got {frame_time_text}",
        )
    # Row widths first: a file cut inside a row is best reported at that row.
    values = _parse_rows(path, lines, rows, num_channels)
    # The declared count is checked against the rows actually present, never used to allocate.
    if len(rows) != num_declared:
        if len(rows) < num_declared:
            raise InputError(
                path,
                f"line {frames_i + 1}: 'Frames: {num_declared}' but only {len(rows)} "
                "frame rows follow (the file may be truncated)",
            )
        raise InputError(path, f"line {rows[num_declared] + 1}: more frame rows than 'Frames: {num_declared}' declares")
    if num_declared == 0:
        raise InputError(path, f"line {frames_i + 1}: the motion has no frames")
    return frame_time, frame_time_to_fps(frame_time_text), values


def _is_small_uint(text: str) -> bool:
    """ASCII digits only, short enough for int() (``'²'.isdigit()`` is True, and int() caps digit counts)."""
    return text.isascii() and text.isdigit() and len(text) <= 12


def _header_value(path: str, lines: list[str], i: int, label: str) -> str:
    """The text after ``label`` on line i (labels compare without case and spaces)."""
    line = lines[i].strip()
    head, sep, value = line.partition(":")
    if not sep or head.replace(" ", "").lower() != label[:-1].replace(" ", "").lower() or not value.split():
        raise InputError(path, f"line {i + 1}: expected '{label} <value>', got {line[:40]!r}")
    return value.strip()


def _parse_rows(path: str, lines: list[str], rows: list[int], num_channels: int) -> np.ndarray:
    """F×C float64 from the frame rows (line indices ``rows``); every value finite and in range."""
    split_rows = [lines[i].split() for i in rows]
    for i, toks in zip(rows, split_rows):
        if len(toks) != num_channels:
            hint = " (the file may be truncated)" if i == rows[-1] and len(toks) < num_channels else ""
            raise InputError(
                path,
                f"line {i + 1}: expected {num_channels} values (the channels declared "
                f"in HIERARCHY), got {len(toks)}{hint}",
            )
    flat = [tok for toks in split_rows for tok in toks]
    try:
        values = np.array(flat, dtype=np.float64).reshape(len(rows), num_channels)
    except ValueError:
        # Slow path, only to find and name the bad token's line.
        values = np.array(
            [[_parse_number(path, (tok, i + 1), "frame values") for tok in toks] for i, toks in zip(rows, split_rows)],
            dtype=np.float64,
        ).reshape(len(rows), num_channels)
    bad = ~(np.isfinite(values) & (np.abs(values) <= MAX_ABS_VALUE))
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise InputError(path, f"line {rows[r] + 1}: value {c + 1} ({split_rows[r][c][:40]!r}) is not a usable number")
    return values


def frame_time_to_fps(frame_time_text: str) -> float:
    """Frames per second from the printed frame time, snapped to an integer when the printed digits allow it.

    CMU files print ``.0083333``: 1/that is 120.0005, but any frame time within half a unit of
    the last printed digit is consistent with the text, and 1/120 is (the snap never moves the
    rate by more than 0.1 %). Otherwise round to 1e-3.
    """
    fps = 1.0 / float(frame_time_text)
    try:
        value = Decimal(frame_time_text.strip())
        exponent = value.as_tuple().exponent
        half_ulp = 0.5 * 10.0**exponent if isinstance(exponent, int) else 0.0
    except (InvalidOperation, OverflowError):
        half_ulp = 0.0
    nearest = round(fps)
    printed_like = abs(1.0 / nearest - 1.0 / fps) <= half_ulp * (1 + 1e-9) if nearest > 0 else False
    # ...but a coarse "0.3" must not become 3 fps: the snap may move the rate by 0.1 % at most.
    if nearest > 0 and ((printed_like and abs(fps - nearest) <= 1e-3 * nearest) or abs(fps - nearest) < 1e-3):
        return float(nearest)
    return round(fps, 3)


# ---------------------------------------------------------------------------------------------
# Joint mapping, units, rest alignment


@dataclass
class JointMapping:
    """Which BVH joint drives which SMPL joint. ``smpl_to_bvh[s]`` is a joint index or -1."""

    smpl_to_bvh: np.ndarray  # 24 int
    unmapped: list[str]  # BVH joint names (End Sites excluded) that drive no SMPL joint


def resolve_joint_map(joints: list[BvhJoint]) -> JointMapping:
    """Map BVH joints to SMPL joints by name; where two map to one SMPL joint, the one nearer the root wins."""
    real = [i for i, j in enumerate(joints) if not j.is_end_site]
    keys = {i: normalize_joint_name(joints[i].name) for i in real}
    present = set(keys.values())
    table = dict(BVH_JOINT_MAP)
    done_groups = set()
    for group, triggers, overrides in BVH_NAMING_CONVENTIONS:
        if group not in done_groups and present.intersection(triggers):
            table.update(overrides)
            done_groups.add(group)
    depth = _joint_depths(joints)
    smpl_to_bvh = np.full(NUM_JOINTS, -1, dtype=np.int64)
    for i in sorted(real, key=lambda i: (depth[i], i)):
        smpl = table.get(keys[i])
        if smpl is not None and smpl_to_bvh[JOINT_INDEX[smpl]] < 0:
            smpl_to_bvh[JOINT_INDEX[smpl]] = i
    used = set(smpl_to_bvh[smpl_to_bvh >= 0].tolist())
    unmapped = [joints[i].name for i in real if i not in used]
    return JointMapping(smpl_to_bvh, unmapped)


def _joint_depths(joints: list[BvhJoint]) -> list[int]:
    depth: list[int] = []
    for j in joints:  # parents come first in file order
        depth.append(0 if j.parent < 0 else depth[j.parent] + 1)
    return depth


def rest_positions(joints: list[BvhJoint]) -> np.ndarray:
    """J×3 joint positions of the OFFSET skeleton in file units, root at its OFFSET."""
    pos = np.zeros((len(joints), 3))
    for i, j in enumerate(joints):
        pos[i] = j.offset if j.parent < 0 else pos[j.parent] + j.offset
    return pos


UNIT_SCALES: tuple[tuple[float, str], ...] = (
    (1.0, "metres"),
    (0.01, "centimetres"),
    (0.0254, "inches"),
    (0.0254 / 0.45, "CMU ASF units"),
    (0.001, "millimetres"),
)
"""Candidate file units: (metres per unit, name)."""

TYPICAL_LEG_LENGTH_M = 0.85  # hip→knee→ankle of an adult
TYPICAL_HEIGHT_M = 1.7  # used instead when the file has no mappable leg


def detect_unit_scale(path: str, joints: list[BvhJoint], mapping: JointMapping) -> tuple[float, str]:
    """(metres per file unit, unit name) from the rest skeleton's leg length (or height if it has no legs)."""
    pos = rest_positions(joints)
    length, target, what = _rest_leg_length(joints, pos, mapping), TYPICAL_LEG_LENGTH_M, "leg length"
    if length is None:
        length, target, what = float(np.ptp(pos[:, 1])), TYPICAL_HEIGHT_M, "height"
    if not (np.isfinite(length) and length > 0):
        raise InputError(path, "cannot tell the length unit: the rest skeleton has no extent")
    scale, name = min(UNIT_SCALES, key=lambda u: abs(math.log(length * u[0] / target)))
    # Accept what a leg of 0.5–1.3 m allows (the same proportion of the target for heights).
    ratio = length * scale / target
    if not 0.5 / TYPICAL_LEG_LENGTH_M <= ratio <= 1.3 / TYPICAL_LEG_LENGTH_M:
        raise InputError(
            path,
            f"cannot tell the length unit: the rest {what} is {length:.4g} file units, "
            "which is no adult size in metres, cm, inches, CMU ASF units or mm",
        )
    return scale, name


def _rest_leg_length(joints: list[BvhJoint], pos: np.ndarray, mapping: JointMapping) -> float | None:
    """hip→knee→ankle rest length in file units, left leg first; the knee's End Site stands in for a missing ankle."""
    for side in ("left", "right"):
        hip, knee, ankle = (int(mapping.smpl_to_bvh[JOINT_INDEX[f"{side}_{n}"]]) for n in ("hip", "knee", "ankle"))
        if hip < 0 or knee < 0:
            continue
        end = ankle if ankle >= 0 else _first_distant_descendant(joints, pos, knee)
        if end is None:
            continue
        length = float(np.linalg.norm(pos[knee] - pos[hip]) + np.linalg.norm(pos[end] - pos[knee]))
        if length > 0:
            return length
    return None


def _first_distant_descendant(joints: list[BvhJoint], pos: np.ndarray, i: int) -> int | None:
    """Following first children from joint i, the first joint (or End Site) not at i's rest position."""
    children: dict[int, int] = {}
    for k in range(len(joints) - 1, -1, -1):  # reversed so the first child in file order wins
        if joints[k].parent >= 0:
            children[joints[k].parent] = k
    scale = max(float(np.ptp(pos, axis=0).max()), 1e-12)
    k = children.get(i)
    while k is not None:
        if np.linalg.norm(pos[k] - pos[i]) > 1e-6 * scale:
            return k
        k = children.get(k)
    return None


# SMPL rest (T-pose) direction of the bone that starts at each limb joint, in SMPL's frame
# (+X the character's left, +Y up, +Z forward). Joints not listed inherit their parent's alignment.
SMPL_LIMB_REST_DIRECTIONS: dict[str, tuple[float, float, float]] = {
    "left_hip": (0, -1, 0),
    "left_knee": (0, -1, 0),
    "right_hip": (0, -1, 0),
    "right_knee": (0, -1, 0),
    "left_shoulder": (1, 0, 0),
    "left_elbow": (1, 0, 0),
    "left_wrist": (1, 0, 0),
    "left_hand": (1, 0, 0),
    "right_shoulder": (-1, 0, 0),
    "right_elbow": (-1, 0, 0),
    "right_wrist": (-1, 0, 0),
    "right_hand": (-1, 0, 0),
}

_SMPL_LIMB_CHILD = {
    "left_hip": "left_knee",
    "left_knee": "left_ankle",
    "right_hip": "right_knee",
    "right_knee": "right_ankle",
    "left_shoulder": "left_elbow",
    "left_elbow": "left_wrist",
    "left_wrist": "left_hand",
    "right_shoulder": "right_elbow",
    "right_elbow": "right_wrist",
    "right_wrist": "right_hand",
}


def rest_alignment(joints: list[BvhJoint], mapping: JointMapping) -> np.ndarray:
    """24×3×3 constant rotations C_s with C_s · (SMPL rest bone direction) = (file rest bone direction).

    The file's bone direction runs from the joint to the joint mapped to its SMPL child, or, where
    that is missing or at the same place (3dsMax ``lhand`` sits on the wrist), to the first
    distant joint down the BVH chain. Other joints inherit their SMPL parent's C (the pelvis,
    spine, neck, head and collars get identity; feet follow their shin, hands their forearm);
    a limb joint without a usable direction inherits too.
    """
    pos = rest_positions(joints)
    align = np.tile(np.eye(3), (NUM_JOINTS, 1, 1))
    scale = max(float(np.ptp(pos, axis=0).max()), 1e-12)
    for s, smpl in enumerate(SMPL_JOINTS):
        # Segments below a limb sit in the rest pose as the limb holds them: in CMU files a foot
        # is flat on the ground with the leg spread 20°, so it inherits the shin's alignment.
        if SMPL_PARENTS[s] >= 0:
            align[s] = align[SMPL_PARENTS[s]]
        b = int(mapping.smpl_to_bvh[s])
        canonical = SMPL_LIMB_REST_DIRECTIONS.get(smpl)
        if b < 0 or canonical is None:
            continue
        child = _SMPL_LIMB_CHILD.get(smpl)
        c = int(mapping.smpl_to_bvh[JOINT_INDEX[child]]) if child else -1
        if c >= 0 and np.linalg.norm(pos[c] - pos[b]) > 1e-6 * scale:
            target = c
        else:
            target = _first_distant_descendant(joints, pos, c if c >= 0 else b)
        if target is None:
            continue
        align[s] = rotation_between(np.array(canonical, float), pos[target] - pos[b])
    return align


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3×3 shortest-arc rotation taking direction ``a`` onto direction ``b`` (3-vectors, any length)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(np.dot(a, b))
    if sin < 1e-9:
        if cos > 0:
            return np.eye(3)
        # Opposite directions: half a turn about any axis perpendicular to a.
        axis = np.cross(a, np.eye(3)[np.argmin(np.abs(a))])
        sin, cos = 0.0, -1.0
    rotvec = axis / np.linalg.norm(axis) * math.atan2(sin, cos)
    return Rotation.from_rotvec(rotvec).as_matrix()


# ---------------------------------------------------------------------------------------------
# Rotations

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""A = +90° about X: BVH/SMPL rest frame (Y up, facing +Z) → canonical world (Z up, facing −Y)."""


def axis_rotmat(axis: str, angle_rad: np.ndarray) -> np.ndarray:
    """F×3×3 rotations by ``angle_rad`` (F) about the coordinate axis ``'X'``, ``'Y'`` or ``'Z'``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    R = np.zeros(angle_rad.shape + (3, 3))
    k = 3 - i - j
    R[..., k, k] = 1.0
    R[..., i, i] = c
    R[..., j, j] = c
    R[..., i, j] = -s
    R[..., j, i] = s
    return R


def euler_channels_to_rotmat(angles_deg: np.ndarray, axes: str) -> np.ndarray:
    """Intrinsic Euler rotations in channel order.

    Args:
        angles_deg: F×K angles in degrees, column k about axis ``axes[k]``.
        axes: K letters from "XYZ", the order of the joint's rotation channels (K may be 0).
    Returns:
        F×3×3 R = R_axes[0](a0) · R_axes[1](a1) · ... (identity when K = 0).
    """
    R = np.broadcast_to(np.eye(3), (angles_deg.shape[0], 3, 3)).copy()
    for k, axis in enumerate(axes):
        R = R @ axis_rotmat(axis, np.deg2rad(angles_deg[:, k]))
    return R


def joint_local_rotations(clip: BvhClip, needed: Iterable[int]) -> dict[int, np.ndarray]:
    """Joint index → F×3×3 local rotation from its rotation channels, for the joints in ``needed``."""
    out = {}
    for i in needed:
        joint = clip.joints[i]
        cols = [joint.first_channel + k for k, (_, kind) in enumerate(joint.channels) if kind == "rotation"]
        axes = "".join(axis for axis, kind in joint.channels if kind == "rotation")
        out[i] = euler_channels_to_rotmat(clip.values[:, cols], axes)
    return out


def forward_kinematics_rotations(local: dict[int, np.ndarray], parents: list[int]) -> dict[int, np.ndarray]:
    """G_j = G_parent(j) · R_j for every joint in ``local`` (F×3×3 each); ``local`` must hold all their ancestors."""
    glob: dict[int, np.ndarray] = {}
    for i in sorted(local):  # parents precede children in file order
        p = parents[i]
        glob[i] = local[i] if p < 0 else glob[p] @ local[i]
    return glob


def smpl_global_rotations(
    bvh_global: dict[int, np.ndarray], mapping: JointMapping, align: np.ndarray, num_frames: int
) -> np.ndarray:
    """F×24×3×3 SMPL global rotations in the BVH frame: G_b · C_s where mapped, the SMPL parent's where not."""
    out = np.empty((num_frames, NUM_JOINTS, 3, 3))
    for s in range(NUM_JOINTS):
        b = int(mapping.smpl_to_bvh[s])
        if b >= 0:
            out[:, s] = bvh_global[b] @ align[s]
        elif SMPL_PARENTS[s] >= 0:
            out[:, s] = out[:, SMPL_PARENTS[s]]
        else:
            out[:, s] = np.eye(3)
    return out


def global_to_local_smpl(global_rot: np.ndarray, root_to_world: np.ndarray) -> np.ndarray:
    """F×24×3×3 local rotations: G_parent^T · G_s, and the root's as ``root_to_world`` (3×3) · G_root."""
    parents = np.array(SMPL_PARENTS[1:])
    local = np.empty_like(global_rot)
    local[:, 0] = root_to_world @ global_rot[:, 0]
    local[:, 1:] = np.swapaxes(global_rot[:, parents], -1, -2) @ global_rot[:, 1:]
    return local


def rotmat_to_axis_angle(R: np.ndarray) -> np.ndarray:
    """...×3×3 rotation matrices → ...×3 float32 axis-angle (radians)."""
    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*shape, 3).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# Translation


def pelvis_positions(clip: BvhClip, bvh_global: dict[int, np.ndarray], pelvis: int) -> np.ndarray:
    """F×3 position of BVH joint ``pelvis`` in file units and the BVH frame.

    Walks the chain from the ROOT: p_child = p_parent + G_parent · t_child, where t is the
    joint's OFFSET with any position channels replacing the matching components.
    """
    chain = []
    i = pelvis
    while i >= 0:
        chain.append(i)
        i = clip.joints[i].parent
    pos = None
    for i in reversed(chain):
        t = np.broadcast_to(clip.joints[i].offset, (clip.num_frames, 3)).copy()
        for k, (axis, kind) in enumerate(clip.joints[i].channels):
            if kind == "position":
                t[:, "XYZ".index(axis)] = clip.values[:, clip.joints[i].first_channel + k]
        p = clip.joints[i].parent
        pos = t if pos is None else pos + (bvh_global[p] @ t[..., None])[..., 0]
    return pos


# ---------------------------------------------------------------------------------------------
# Putting it together


def bvh_to_motion(clip: BvhClip) -> Motion:
    """Retarget a parsed BVH clip onto SMPL: the canonical :class:`Motion` (see the module docstring)."""
    mapping = resolve_joint_map(clip.joints)
    pelvis = int(mapping.smpl_to_bvh[0])
    if pelvis < 0:
        names = ", ".join(j.name for j in clip.joints if not j.is_end_site)
        raise InputError(
            clip.path,
            "no joint maps to the SMPL pelvis: expected one named Hips, Hip or "
            f"Pelvis (joints in the file: {names[:300]})",
        )
    scale, unit = detect_unit_scale(clip.path, clip.joints, mapping)
    parents = [j.parent for j in clip.joints]
    needed = _with_ancestors(parents, mapping.smpl_to_bvh[mapping.smpl_to_bvh >= 0].tolist())
    with np.errstate(all="ignore"):  # overflow turns into inf, caught by the check below
        bvh_global = forward_kinematics_rotations(joint_local_rotations(clip, needed), parents)
        smpl_global = smpl_global_rotations(bvh_global, mapping, rest_alignment(clip.joints, mapping), clip.num_frames)
        poses = rotmat_to_axis_angle(global_to_local_smpl(smpl_global, Y_UP_TO_Z_UP))
        trans = (pelvis_positions(clip, bvh_global, pelvis) * scale) @ Y_UP_TO_Z_UP.T
    if not (np.isfinite(poses).all() and np.isfinite(trans).all() and np.abs(trans).max() < 1e7):
        raise InputError(clip.path, "the motion values give non-finite or absurd poses")
    mapped = {clip.joints[b].name: SMPL_JOINTS[s] for s, b in enumerate(mapping.smpl_to_bvh) if b >= 0}
    return Motion(poses, trans, clip.fps, clip.path, f"bvh ({unit})", mapped, list(mapping.unmapped))


def _with_ancestors(parents: list[int], joints: Iterable[int]) -> list[int]:
    out: set[int] = set()
    for i in joints:
        while i >= 0 and i not in out:
            out.add(i)
            i = parents[i]
    return sorted(out)


def load_bvh(path: str | Path) -> Motion:
    """Read a ``.bvh`` file as a canonical :class:`Motion` (format ``"bvh (<unit>)"``)."""
    return bvh_to_motion(parse_bvh(path))
