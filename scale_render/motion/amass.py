"""SMPL-family parameter files → the canonical Motion, and the project's own ``.npz`` format.

Three layouts are read (every array through :func:`np.load` with ``allow_pickle=False``, every
``.pkl`` through :func:`scale_render.safe_pickle.safe_load_pickle`):

* **AMASS** ``.npz``: ``poses`` F×72 (SMPL), F×156 (SMPL-H) or F×165 (SMPL-X), ``trans`` F×3,
  ``mocap_framerate`` (or ``mocap_frame_rate``); ``betas``/``gender`` are ignored. AMASS uses
  the canonical conventions already (Z-up world, root rotation included in ``poses``).
* **SMPL parameters** ``.npz``/``.pkl``: ``poses`` F×72, or ``global_orient`` F×3 +
  ``body_pose`` F×69 / F×23×3 (SMPL-X's F×63 too); ``transl`` or ``trans``; fps from ``fps``,
  ``mocap_framerate`` or ``mocap_frame_rate``, else 30, marked in ``Motion.format`` as assumed.
* **project** ``.npz``: ``poses`` F×24×3, ``trans`` F×3, ``fps``, ``format_version`` = 1,
  written by :func:`save_motion`.

SMPL-H/SMPL-X pose vectors share SMPL's first 22 joints; their finger (and jaw/eye) joints
have no place in the 24-joint canonical pose, so SMPL's ``left_hand``/``right_hand`` are left
at identity for them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from scale_render.errors import NPZ_ERRORS, InputError
from scale_render.motion.motion import Motion
from scale_render.motion.skeleton import NUM_JOINTS

PROJECT_FORMAT_VERSION = 1
DEFAULT_FPS = 30.0
FPS_KEYS = ("fps", "mocap_framerate", "mocap_frame_rate")
AMASS_FPS_KEYS = ("mocap_framerate", "mocap_frame_rate")

# Pose-vector widths (values per frame) and the model each one comes from.
_POSE_WIDTHS = {72: "SMPL", 156: "SMPL-H", 165: "SMPL-X"}
_BODY_JOINTS = 22  # pelvis .. right_wrist: the joints SMPL, SMPL-H and SMPL-X share


def _shape(a: np.ndarray) -> str:
    return "×".join(map(str, a.shape)) or "scalar"


def open_npz(path: str | Path) -> "np.lib.npyio.NpzFile":
    """Lazily-read arrays of a ``.npz`` as a dict-like, never unpickling; InputError if it is no ``.npz``."""
    path = str(path)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except NPZ_ERRORS as exc:
        raise InputError(path, f"not a valid .npz archive ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise InputError(path, "holds a single .npy array, expected a .npz archive of named arrays")
    return data


MAX_ARRAY_BYTES = 1 << 30
"""The largest array a motion or parameter file may declare (1 GiB: hours of 30 fps poses)."""


def declared_bytes(data: Any, key: str) -> int | None:
    """The size an ``.npz`` member's header declares, read before anything is allocated
    (None when it cannot be told: not an NpzFile, or no such member)."""
    archive = getattr(data, "zip", None)
    if archive is None or f"{key}.npy" not in archive.namelist():
        return None
    with archive.open(f"{key}.npy") as member:
        version = np.lib.format.read_magic(member)
        reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = reader(member)
    return int(np.prod(shape, dtype=np.float64)) * dtype.itemsize


def get_array(data: Mapping[str, Any], key: str, path: str) -> np.ndarray:
    """``data[key]`` as an ndarray; InputError when it cannot be read (object arrays, corrupt
    members) or declares more than :data:`MAX_ARRAY_BYTES`."""
    try:
        size = declared_bytes(data, key)
    except Exception as exc:  # an untrusted header: numpy's parser may raise anything (SyntaxError, TokenError, ...)
        raise InputError(path, f"key {key!r}: unreadable array header ({type(exc).__name__}: {exc})") from None
    if size is not None and size > MAX_ARRAY_BYTES:
        raise InputError(
            path,
            f"key {key!r}: declares {size / 2**30:.1f} GiB, more than any motion needs "
            f"({MAX_ARRAY_BYTES >> 30} GiB at most)",
        )
    try:
        value = data[key]
    except KeyError:
        raise InputError(path, f"missing key {key!r} (keys found: {', '.join(sorted(data)) or 'none'})") from None
    except Exception as exc:
        # np.load raises ValueError for object arrays when pickles are off, and anything else for corrupt members
        raise InputError(
            path, f"key {key!r} cannot be read without unpickling or is corrupt ({type(exc).__name__}: {exc})"
        ) from None
    try:
        return np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise InputError(path, f"key {key!r}: not an array ({exc})") from None


def _numeric(a: np.ndarray, key: str, path: str) -> np.ndarray:
    if a.dtype.kind not in "biuf":
        raise InputError(path, f"key {key!r}: expected numbers, got dtype {a.dtype}")
    with np.errstate(all="ignore"):
        out = a.astype(np.float64)
    if not np.isfinite(out).all():
        raise InputError(path, f"key {key!r}: contains NaN or infinite values")
    return out


def _scalar(data: Mapping[str, Any], key: str, path: str) -> float:
    a = _numeric(get_array(data, key, path), key, path)
    if a.size != 1:
        raise InputError(path, f"key {key!r}: expected one number, got shape {_shape(a)}")
    return float(a.reshape(()))


def _fps(data: Mapping[str, Any], keys: tuple[str, ...], path: str) -> float | None:
    for key in keys:
        if key in data:
            fps = _scalar(data, key, path)
            if not fps > 0:
                raise InputError(path, f"key {key!r}: expected a positive frame rate, got {fps}")
            return fps
    return None


def canonical_poses(poses: np.ndarray, path: str, key: str = "poses") -> tuple[np.ndarray, str]:
    """F×24×3 canonical poses from an SMPL (F×72 / F×24×3), SMPL-H (F×156) or SMPL-X (F×165) array.

    Returns the poses and the model name. A single frame (72,) is accepted as 1×72.
    """
    if poses.ndim == 1:
        poses = poses[None]
    if poses.ndim == 3 and poses.shape[2] == 3:
        poses = poses.reshape(poses.shape[0], -1)
    model = _POSE_WIDTHS.get(poses.shape[1]) if poses.ndim == 2 else None
    if model is None:
        raise InputError(
            path,
            f"key {key!r}: expected F×72 (SMPL), F×156 (SMPL-H) or F×165 (SMPL-X) "
            f"axis-angle values, got {_shape(poses)}",
        )
    if poses.shape[0] == 0:
        raise InputError(path, f"key {key!r}: no frames (shape {_shape(poses)})")
    poses = _numeric(poses, key, path).reshape(poses.shape[0], -1, 3)
    if model != "SMPL":
        hands = np.zeros((poses.shape[0], NUM_JOINTS - _BODY_JOINTS, 3))
        poses = np.concatenate([poses[:, :_BODY_JOINTS], hands], axis=1)
    return poses, model


def split_pose_to_canonical(global_orient: np.ndarray, body_pose: np.ndarray, path: str) -> tuple[np.ndarray, str]:
    """F×24×3 from ``global_orient`` F×3 and ``body_pose`` F×69 / F×23×3 (SMPL) or F×63 / F×21×3 (SMPL-X body)."""
    if global_orient.ndim == 1:
        global_orient = global_orient[None]
    if body_pose.ndim == 1 or (body_pose.ndim == 2 and body_pose.shape[1] == 3 and body_pose.shape[0] in (21, 23)):
        body_pose = body_pose[None]
    go = global_orient.reshape(global_orient.shape[0], -1) if global_orient.ndim >= 2 else global_orient
    bp = body_pose.reshape(body_pose.shape[0], -1) if body_pose.ndim >= 2 else body_pose
    if go.ndim != 2 or go.shape[1] != 3:
        raise InputError(path, f"key 'global_orient': expected F×3, got {_shape(global_orient)}")
    if bp.ndim != 2 or bp.shape[1] not in (69, 63) or (body_pose.ndim == 3 and body_pose.shape[2] != 3):
        raise InputError(path, f"key 'body_pose': expected F×69 (or F×23×3; SMPL-X F×63), got {_shape(body_pose)}")
    if go.shape[0] != bp.shape[0]:
        raise InputError(path, f"'global_orient' has {go.shape[0]} frames but 'body_pose' has {bp.shape[0]}")
    go, bp = _numeric(go, "global_orient", path), _numeric(bp, "body_pose", path)
    poses = np.zeros((go.shape[0], NUM_JOINTS, 3))
    poses[:, 0] = go
    poses[:, 1 : 1 + bp.shape[1] // 3] = bp.reshape(bp.shape[0], -1, 3)
    return poses, "SMPL" if bp.shape[1] == 69 else "SMPL-X"


def _translation(data: Mapping[str, Any], keys: tuple[str, ...], num_frames: int, path: str) -> np.ndarray:
    key = next((k for k in keys if k in data), None)
    if key is None:
        raise InputError(
            path,
            f"missing root translation: expected key {' or '.join(map(repr, keys))} "
            f"(keys found: {', '.join(sorted(data)) or 'none'})",
        )
    trans = get_array(data, key, path)
    if trans.ndim == 1 and trans.shape == (3,):
        trans = trans[None]
    if trans.shape != (num_frames, 3):
        raise InputError(
            path, f"key {key!r}: expected {num_frames}×3 (one position per pose frame), got {_shape(trans)}"
        )
    return _numeric(trans, key, path)


SMPL_REST_PELVIS = np.array([0.0, -0.22, 0.028], dtype=np.float32)
"""Where SMPL's pelvis joint sits relative to the model origin (neutral shape, metres; the exact
value depends on the betas by about a centimetre). SMPL's ``transl`` moves the origin, so the
pelvis, which the canonical motion stores, is at ``transl + SMPL_REST_PELVIS`` (the root rotation
turns the body about the pelvis, not the origin)."""


def motion_from_amass(data: Mapping[str, Any], path: str) -> Motion:
    """Canonical Motion from AMASS arrays (``poses``, ``trans``, ``mocap_framerate``)."""
    poses, model = canonical_poses(get_array(data, "poses", path), path)
    trans = _translation(data, ("trans",), poses.shape[0], path) + SMPL_REST_PELVIS
    fps = _fps(data, AMASS_FPS_KEYS, path)
    if fps is None:
        raise InputError(path, "missing key 'mocap_framerate' (or 'mocap_frame_rate')")
    return Motion(poses, trans, fps, path, f"amass ({model})")


def motion_from_smpl_params(data: Mapping[str, Any], path: str, kind: str = "smpl") -> Motion:
    """Canonical Motion from SMPL parameters (``poses`` or ``global_orient`` + ``body_pose``, ``transl``)."""
    if "global_orient" in data or "body_pose" in data:
        poses, model = split_pose_to_canonical(
            get_array(data, "global_orient", path), get_array(data, "body_pose", path), path
        )
    elif "poses" in data:
        poses, model = canonical_poses(get_array(data, "poses", path), path)
    else:
        raise InputError(
            path,
            "no pose: expected key 'poses' (F×72) or 'global_orient' + 'body_pose' "
            f"(keys found: {', '.join(sorted(map(str, data))) or 'none'})",
        )
    trans = _translation(data, ("transl", "trans"), poses.shape[0], path) + SMPL_REST_PELVIS
    fps = _fps(data, FPS_KEYS, path)
    notes = [] if model == "SMPL" else [model]
    if fps is None:
        fps = DEFAULT_FPS
        notes.append(f"fps assumed {DEFAULT_FPS:g}: the file stores none")
    return Motion(poses, trans, fps, path, kind + (f" ({'; '.join(notes)})" if notes else ""))


def motion_from_project(data: Mapping[str, Any], path: str) -> Motion:
    """Canonical Motion from the project's own arrays (``poses`` F×24×3, ``trans``, ``fps``, ``format_version``)."""
    version = _scalar(data, "format_version", path)
    if version != PROJECT_FORMAT_VERSION:
        raise InputError(
            path, f"format_version {version:g} is not supported (this version reads {PROJECT_FORMAT_VERSION})"
        )
    poses = get_array(data, "poses", path)
    if poses.ndim != 3 or poses.shape[1:] != (NUM_JOINTS, 3):
        raise InputError(path, f"key 'poses': expected F×{NUM_JOINTS}×3, got {_shape(poses)}")
    poses = _numeric(poses, "poses", path)
    trans = _translation(data, ("trans",), poses.shape[0], path)
    fps = _fps(data, ("fps",), path)
    if fps is None:
        raise InputError(path, "missing key 'fps'")
    return Motion(poses, trans, fps, path, "project")


def is_project_layout(keys: set[str]) -> bool:
    return {"poses", "fps", "format_version"} <= keys


def is_amass_layout(keys: set[str]) -> bool:
    return "poses" in keys and bool(keys.intersection(AMASS_FPS_KEYS))


def is_smpl_params_layout(keys: set[str]) -> bool:
    return bool(keys.intersection({"global_orient", "body_pose", "poses"}))


def load_npz_motion(path: str | Path) -> Motion:
    """Read a ``.npz`` motion, telling project / AMASS / SMPL-parameter files apart by their keys."""
    path = str(path)
    with open_npz(path) as data:
        keys = set(data.files)
        if is_project_layout(keys):
            return motion_from_project(data, path)
        if is_amass_layout(keys):
            return motion_from_amass(data, path)
        if is_smpl_params_layout(keys):
            return motion_from_smpl_params(data, path)
        raise InputError(
            path,
            "unknown .npz layout: expected AMASS (poses, trans, mocap_framerate), "
            "SMPL parameters (poses or global_orient + body_pose, transl) or the project "
            "format (poses, trans, fps, format_version); keys found: "
            f"{', '.join(sorted(keys)) or 'none'}",
        )


def load_pkl_motion(path: str | Path) -> Motion:
    """Read an SMPL-parameter ``.pkl`` through the restricted unpickler."""
    from scale_render.safe_pickle import safe_load_pickle

    path = str(path)
    data = safe_load_pickle(path)
    if not isinstance(data, dict):
        raise InputError(path, f"expected a dict of SMPL parameters, got a pickled {type(data).__name__}")
    data = {str(k): v for k, v in data.items()}
    if not is_smpl_params_layout(set(data)):
        raise InputError(
            path,
            "expected SMPL parameters: key 'poses' (F×72) or 'global_orient' + "
            f"'body_pose', with 'transl'; keys found: {', '.join(sorted(data)) or 'none'}",
        )
    return motion_from_smpl_params(data, path)


def save_motion(path: str | Path, motion: Motion) -> None:
    """Write ``motion`` as a project ``.npz`` (``poses``, ``trans``, ``fps``, ``format_version``).

    Atomic: written to a temporary file in the same directory, then moved over ``path``, so a
    crash never leaves a half-written file under the final name.
    """
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise InputError(path, "motion files are saved as .npz: use a path ending in .npz")
    if not path.parent.is_dir():
        raise InputError(path, f"directory {path.parent} does not exist")
    from smplpix.runs import atomic_write

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez(
                f,
                poses=motion.poses.astype(np.float32),
                trans=motion.trans.astype(np.float32),
                fps=np.float64(motion.fps),
                format_version=np.int64(PROJECT_FORMAT_VERSION),
            )

    atomic_write(path, write)
