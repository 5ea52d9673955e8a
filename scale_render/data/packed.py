"""The packed training format: one ``.npz`` per frame, compatible with the official SCALE layout.

Keys: ``posmap{R}`` R×R×3 float32 (the posed body's positional map, root-normalised),
``body_verts`` V×3 float32 (posed body, world), ``scan_pc`` N×3 float32, ``scan_n`` N×3 float32
(unit normals), ``scan_name`` str; the project's own: ``scan_c`` N×3 float32 in [0, 1], ``pose``
24×3 float32 (canonical axis-angle), ``trans`` 3 float32, ``outfit`` str, ``sequence`` str,
``frame`` int. A dataset is ``DIR/{train,test}/*.npz`` plus ``DIR/meta.json``.

Nothing here unpickles: strings are stored as numpy unicode scalars and read with
``allow_pickle=False``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scale_render.errors import NPZ_ERRORS, InputError
from smplpix.runs import atomic_write, atomic_write_text

FORMAT_VERSION = 1
SPLITS = ("train", "test")


@dataclass
class Sample:
    """One training frame.

    Attributes:
        posmap: R×R×3 root-normalised body positional map (zeros at invalid pixels).
        body_verts: V×3 posed body. points/normals/colors: N×3 ground truth (world).
        pose: 24×3 canonical pose. trans: 3 pelvis position.
        outfit, sequence: names. frame: index in the sequence.
    """

    posmap: np.ndarray
    body_verts: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    pose: np.ndarray
    trans: np.ndarray
    outfit: str
    sequence: str
    frame: int

    @property
    def name(self) -> str:
        return sample_name(self.sequence, self.frame)

    @property
    def resolution(self) -> int:
        return int(self.posmap.shape[0])


def sample_name(sequence: str, frame: int) -> str:
    return f"{sequence}_{frame:05d}"


def check_sample(sample: Sample, source: str = "sample") -> None:
    """Raise :class:`InputError` unless shapes, dtypes and ranges are what training expects."""
    r = sample.posmap.shape[0]
    n = sample.points.shape[0]
    expected = {
        "posmap": (r, r, 3),
        "points": (n, 3),
        "normals": (n, 3),
        "colors": (n, 3),
        "pose": (24, 3),
        "trans": (3,),
    }
    for key, shape in expected.items():
        value = getattr(sample, key)
        if value.shape != shape:
            raise InputError(source, f"{key}: expected shape {shape}, got {value.shape}")
        if not np.isfinite(value).all():
            raise InputError(source, f"{key}: contains NaN or infinite values")
    if sample.body_verts.ndim != 2 or sample.body_verts.shape[1] != 3:
        raise InputError(source, f"body_verts: expected V×3, got {sample.body_verts.shape}")
    lengths = np.linalg.norm(sample.normals, axis=1)
    if n and np.abs(lengths - 1).max() > 1e-3:
        raise InputError(source, "scan_n: normals must have unit length")
    if n and (sample.colors.min() < 0 or sample.colors.max() > 1):
        raise InputError(source, "scan_c: colours must lie in [0, 1]")


def write_sample(path: Path, sample: Sample) -> None:
    """Write one frame atomically (temporary file in the same folder, then rename)."""
    check_sample(sample, str(path))
    arrays = {
        f"posmap{sample.resolution}": sample.posmap.astype(np.float32),
        "body_verts": sample.body_verts.astype(np.float32),
        "scan_pc": sample.points.astype(np.float32),
        "scan_n": sample.normals.astype(np.float32),
        "scan_c": sample.colors.astype(np.float32),
        "scan_name": np.str_(sample.name),
        "pose": sample.pose.astype(np.float32),
        "trans": sample.trans.astype(np.float32),
        "outfit": np.str_(sample.outfit),
        "sequence": np.str_(sample.sequence),
        "frame": np.int64(sample.frame),
        "format_version": np.int64(FORMAT_VERSION),
    }

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:  # a file object: np.savez given a path would append ".npz"
            np.savez(f, **arrays)

    atomic_write(path, write)


def read_sample(path: str | Path) -> Sample:
    """Read one packed frame (official SCALE files without the project keys get defaults)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except NPZ_ERRORS as err:
        raise InputError(path, f"not a readable packed .npz ({err})") from None
    posmaps = [k for k in data if k.startswith("posmap")]
    missing = [k for k in ("body_verts", "scan_pc", "scan_n") if k not in data]
    if not posmaps or missing:
        raise InputError(path, f"missing key(s) {', '.join(missing or ['posmap{R}'])}: not a packed SCALE frame")
    points = data["scan_pc"].astype(np.float32)
    sample = Sample(
        posmap=data[posmaps[0]].astype(np.float32),
        body_verts=data["body_verts"].astype(np.float32),
        points=points,
        normals=data["scan_n"].astype(np.float32),
        colors=data["scan_c"].astype(np.float32) if "scan_c" in data else np.full_like(points, 0.5),
        pose=data["pose"].astype(np.float32) if "pose" in data else np.zeros((24, 3), np.float32),
        trans=data["trans"].astype(np.float32) if "trans" in data else np.zeros(3, np.float32),
        outfit=str(data.get("outfit", "")),
        sequence=str(data.get("sequence", path.stem)),
        frame=int(data.get("frame", 0)),
    )
    check_sample(sample, str(path))
    return sample


def split_sequences(sequences: list[str], test_fraction: float = 0.3, seed: int = 0) -> dict[str, str]:
    """Sequence name → ``"train"`` or ``"test"``: a seeded 70/30 split by sequence, never by frame.

    At least one sequence goes to each split when there are two or more.
    """
    names = sorted(set(sequences))
    order = np.random.default_rng(seed).permutation(len(names))
    num_test = int(round(test_fraction * len(names)))
    if len(names) >= 2:
        num_test = min(max(num_test, 1), len(names) - 1)
    test = {names[i] for i in order[:num_test]}
    return {name: ("test" if name in test else "train") for name in names}


def write_meta(root: Path, meta: dict) -> None:
    """``meta.json`` beside the splits, written atomically."""
    atomic_write_text(
        Path(root) / "meta.json", json.dumps({"format_version": FORMAT_VERSION, **meta}, indent=2, sort_keys=True)
    )


def read_meta(root: str | Path) -> dict:
    path = Path(root) / "meta.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, "missing: not a packed dataset folder (expected meta.json and train/, test/)") from None
    except json.JSONDecodeError as err:
        raise InputError(path, f"not valid JSON ({err})") from None


def list_samples(root: str | Path, split: str) -> list[Path]:
    """The frames of one split, sorted by name."""
    if split not in SPLITS:
        raise InputError("--split", f"expected one of {', '.join(SPLITS)}, got '{split}'")
    folder = Path(root) / split
    if not folder.is_dir():
        raise InputError(folder, "missing split folder")
    return sorted(folder.glob("*.npz"))
