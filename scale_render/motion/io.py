"""One entry point for every motion file: :func:`load_motion`, plus a human summary of a clip.

The format is decided by the extension and confirmed by the content: ``.bvh`` must be BVH
text; a ``.npz`` is told apart by its keys (project: ``fps`` + ``poses`` F×24×3 +
``format_version``; AMASS: ``mocap_framerate``/``mocap_frame_rate``; SMPL parameters:
``global_orient``/``body_pose`` or ``poses``); a ``.pkl`` holds SMPL parameters and is read
through the restricted unpickler only.
"""

from __future__ import annotations

from pathlib import Path

from scale_render.errors import InputError
from scale_render.motion.amass import load_npz_motion, load_pkl_motion
from scale_render.motion.bvh import load_bvh
from scale_render.motion.motion import Motion
from scale_render.motion.skeleton import SMPL_JOINTS

_LOADERS = {".bvh": load_bvh, ".npz": load_npz_motion, ".pkl": load_pkl_motion}
MOTION_SUFFIXES = tuple(_LOADERS)
"""File extensions :func:`load_motion` reads."""

# What a file's first bytes say it is, for an error message when the extension disagrees.
_MAGIC = (
    (b"PK\x03\x04", "a zip/.npz archive"),
    (b"\x93NUMPY", "a .npy array"),
    (b"\x80", "a Python pickle"),
    (b"HIERARCHY", "a BVH file"),
)


def load_motion(path: str | Path, fps: float | None = None) -> Motion:
    """Read any supported motion file as a canonical :class:`Motion`, optionally resampled to ``fps``.

    Raises:
        InputError: missing or empty file, unknown extension, content that does not match the
            extension, or a layout/array that is not a motion (the message names the file and
            what was expected).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such file")
    if path.is_dir():
        raise InputError(path, "is a directory, expected a motion file (.bvh, .npz or .pkl)")
    loader = _LOADERS.get(path.suffix.lower())
    if loader is None:
        raise InputError(
            path,
            f"unknown motion file extension {path.suffix or '(none)'!r}: expected .bvh "
            "(BVH), .npz (AMASS, SMPL parameters or project format) or .pkl (SMPL parameters)",
        )
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
    if not head.strip():
        raise InputError(path, f"file is empty, expected a {path.suffix.lower()} motion file")
    _check_content(path, head)
    motion = loader(path)
    return motion if fps is None else motion.resample(fps)


def _check_content(path: Path, head: bytes) -> None:
    """InputError when the first bytes clearly belong to another format than the extension says."""
    kind = next((what for magic, what in _MAGIC if head.lstrip().startswith(magic)), None)
    expected = {".bvh": "a BVH file", ".npz": "a zip/.npz archive", ".pkl": "a Python pickle"}[path.suffix.lower()]
    # Protocol-0 pickles have no magic byte, so an unrecognised .pkl start is left to the unpickler.
    if kind is not None and kind != expected:
        raise InputError(path, f"the extension says {expected}, but the content is {kind}")


def describe_motion(motion: Motion) -> str:
    """Multi-line summary: source, format, frames, fps, duration, mapped (source→SMPL) and unmapped joints."""
    lines = [
        f"source: {motion.source}",
        f"format: {motion.format}",
        f"frames: {motion.num_frames}",
        f"fps: {motion.fps:g}",
        f"duration: {motion.duration:.3f} s",
    ]
    if motion.mapped_joints:
        driven = set(motion.mapped_joints.values())
        lines.append(f"mapped joints ({len(motion.mapped_joints)} of {len(SMPL_JOINTS)} SMPL joints):")
        lines += [f"  {src} -> {smpl}" for src, smpl in motion.mapped_joints.items()]
        idle = [j for j in SMPL_JOINTS if j not in driven]
        if idle:
            lines.append(f"SMPL joints without a source (follow their parent): {', '.join(idle)}")
    else:
        lines.append(f"mapped joints: all {len(SMPL_JOINTS)} SMPL joints (the file stores SMPL poses)")
    lines.append(
        f"unmapped joints ({len(motion.unmapped_joints)}): "
        f"{', '.join(motion.unmapped_joints) if motion.unmapped_joints else 'none'}"
    )
    return "\n".join(lines)
