"""The canonical SMPL 24-joint skeleton that every motion loader produces and every body consumes."""

from __future__ import annotations

SMPL_JOINTS: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)
"""Joint names in SMPL order; index i of a pose array is joint ``SMPL_JOINTS[i]``."""

SMPL_PARENTS: tuple[int, ...] = (
    -1,
    0,
    0,
    0,
    1,
    2,
    3,
    4,
    5,
    6,
    7,
    8,
    9,
    9,
    9,
    12,
    13,
    14,
    16,
    17,
    18,
    19,
    20,
    21,
)
"""Parent index of each SMPL joint (-1 for the root)."""

NUM_JOINTS = len(SMPL_JOINTS)
JOINT_INDEX = {name: i for i, name in enumerate(SMPL_JOINTS)}
