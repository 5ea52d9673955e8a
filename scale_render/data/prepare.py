"""Your own scans → the packed training format, in one call (:func:`prepare_scans`) or one command.

The official SCALE and POP code leave this step to the user; here it is::

    python -m scale_render.data.prepare SCANS POSES OUT [--uv-res 32] [--points 40000]

**Layout.** Either

* ``SCANS/`` holds the scans of one sequence directly, and ``POSES`` is one motion file with one
  frame per scan: the sequence is named after the poses file (its stem); or
* ``SCANS/`` holds one sub-folder per sequence, and ``POSES`` is a folder with one motion file per
  sub-folder, named like it (``SCANS/jump/*.ply`` ↔ ``POSES/jump.npz``, any extension
  :func:`~scale_render.motion.load_motion` reads: ``.npz`` AMASS/SMPL/project, ``.pkl``, ``.bvh``).

Scans are ``.ply`` or ``.obj`` files, in file-name order (digits compared as numbers, so
``frame_2`` comes before ``frame_10``), scan ``i`` of a sequence being frame ``i`` of its motion.
A scan is a mesh (sampled uniformly by area; normals from the faces; colours from the texture at
the sampled UVs, else vertex or face colours, else 0.5 grey) or an oriented point cloud (a PLY
without faces, with normals ``nx ny nz``; colours from its vertex colours).

**Coordinates.** Scans must be in the motion's world: Z up, metres (the frame AMASS uses). Each
scan is compared with the posed body; a centroid more than :data:`MAX_CENTROID_OFFSET` away or a
height more than :data:`MAX_HEIGHT_MISMATCH` off gives one warning line naming the likely cause
(Y-up scan, millimetres, centimetres). Normals pointing into the body for most points are flipped
(with a warning: the faces were wound inwards).

**Output.** ``OUT/{train,test}/{sequence}_{frame:05d}.npz`` (:mod:`scale_render.data.packed`),
split by sequence, and ``OUT/meta.json``. Re-running skips the frames already written (a valid
``.npz``), so an interrupted run resumes; frames made with another UV resolution, point count or
seed are redone, and a frame found in the other split (after a change of ``test_fraction``) is
moved.
"""

from __future__ import annotations

import os
import re
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scale_render.data.packed import (
    SPLITS,
    Sample,
    read_meta,
    read_sample,
    sample_name,
    split_sequences,
    write_meta,
    write_sample,
)
from scale_render.errors import InputError
from scale_render.motion.motion import Motion
from smplpix.runs import atomic_write

PREPARE_VERSION = 1
SCAN_EXTENSIONS = (".ply", ".obj")
MOTION_EXTENSIONS = (".npz", ".pkl", ".bvh")
MAX_CENTROID_OFFSET = 0.15
"""Metres between the scan's and the posed body's centroids before a scan is reported misaligned."""
MAX_HEIGHT_MISMATCH = 0.25
"""Relative difference of the vertical extents (scan vs posed body) before a scan is reported."""
GREY = 0.5
NO_COLOURS = "no colours in the file: grey"


# --------------------------------------------------------------------------------------------
# Writing PLY files
# --------------------------------------------------------------------------------------------


def _as_uint8_colors(colors, count: int, source: str) -> np.ndarray:
    """N×3 uint8 from uint8 values or floats in [0, 1]."""
    colors = np.asarray(colors)
    if colors.shape != (count, 3):
        raise ValueError(f"{source}: colours must be {count}×3, got {colors.shape}")
    if colors.dtype == np.uint8:
        return colors
    return np.clip(np.rint(colors.astype(np.float64) * 255), 0, 255).astype(np.uint8)


def _write_atomic(path: Path, data: bytes) -> None:
    atomic_write(path, lambda tmp: tmp.write_bytes(data))


def export_scan_ply(path: str | Path, points, normals=None, colors=None) -> None:
    """Write a point cloud as binary PLY (atomically), with normals and colours when given.

    Args:
        points: N×3, normals: N×3 (written as given) or None, colors: N×3 floats in [0, 1],
            uint8, or None.
    """
    path = Path(path)
    points = np.asarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{path}: points must be N×3, got {points.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    columns = [points]
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float32)
        if normals.shape != points.shape:
            raise ValueError(f"{path}: points and normals must both be N×3, got {points.shape} and {normals.shape}")
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
        columns.append(normals)
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        columns.append(_as_uint8_colors(colors, points.shape[0], str(path)))
    table = np.empty(points.shape[0], dtype=np.dtype(fields))
    names = iter(name for name, _ in fields)
    for column in columns:
        for i in range(3):
            table[next(names)] = column[:, i]
    ply_type = {"<f4": "float", "u1": "uchar"}
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment scale-render\n"
        f"element vertex {points.shape[0]}\n"
        + "".join(f"property {ply_type[t]} {name}\n" for name, t in fields)
        + "end_header\n"
    )
    _write_atomic(path, header.encode("ascii") + table.tobytes())


def export_mesh_ply(path: str | Path, vertices, faces, vertex_colors=None) -> None:
    """Write a triangle mesh as binary PLY (atomically), with per-vertex colours when given.

    Args:
        vertices: V×3. faces: F×3 vertex indices. vertex_colors: V×3 floats in [0, 1] or uint8.
    """
    path = Path(path)
    vertices = np.asarray(vertices, dtype=np.float32)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{path}: vertices must be V×3 and faces F×3, got {vertices.shape} and {faces.shape}")
    if faces.size and (faces.min() < 0 or faces.max() >= vertices.shape[0]):
        raise ValueError(f"{path}: face indices must lie in [0, {vertices.shape[0]})")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    table = np.empty(vertices.shape[0], dtype=np.dtype(fields))
    for i, key in enumerate(("x", "y", "z")):
        table[key] = vertices[:, i]
    if vertex_colors is not None:
        rgb = _as_uint8_colors(vertex_colors, vertices.shape[0], str(path))
        for i, key in enumerate(("red", "green", "blue")):
            table[key] = rgb[:, i]
    face_table = np.empty(faces.shape[0], dtype=np.dtype([("n", "u1"), ("v", "<i4", (3,))]))
    face_table["n"] = 3
    face_table["v"] = faces.astype(np.int32)
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment scale-render mesh",
        f"element vertex {vertices.shape[0]}",
        "property float x",
        "property float y",
        "property float z",
    ]
    if vertex_colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {faces.shape[0]}", "property list uchar int vertex_indices", "end_header"]
    _write_atomic(path, ("\n".join(header) + "\n").encode("ascii") + table.tobytes() + face_table.tobytes())


# --------------------------------------------------------------------------------------------
# Reading scans
# --------------------------------------------------------------------------------------------


@dataclass
class ScanSamples:
    """Ground-truth points of one scan: points/normals/colors N×3 (unit normals, colours in [0, 1])."""

    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    kind: str  # "mesh" or "points"
    notes: list[str]


def _natural_key(path: Path) -> list:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def find_scans(folder: Path) -> list[Path]:
    """The scan files directly inside ``folder`` (hidden files skipped), in natural name order."""
    return sorted(
        (
            p
            for p in folder.iterdir()
            if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in SCAN_EXTENSIONS
        ),
        key=_natural_key,
    )


def _load_geometry(path: Path) -> list:
    """Trimesh geometries of a file (a Scene's parts with their transforms applied)."""
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as err:  # trimesh raises many types (KeyError, ValueError, ...) for bad files
        raise InputError(path, f"cannot be read as a mesh or point cloud ({type(err).__name__}: {err})") from None
    geometries = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    geometries = [g for g in geometries if getattr(g, "vertices", None) is not None and len(g.vertices)]
    if not geometries:
        raise InputError(path, "holds no vertices: expected a mesh or an oriented point cloud")
    return geometries


def _texture_image(material):
    """H×W×3 float texture of a trimesh material, or None."""
    image = getattr(material, "image", None)
    if image is None:
        image = getattr(material, "baseColorTexture", None)
    if image is None:
        return None
    return np.asarray(image.convert("RGB"), dtype=np.float32) / 255.0


def sample_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup of an H×W×3 image at N×2 UVs (v up) → N×3.

    UVs outside [0, 1] repeat the texture; neighbours are clamped at the image border, since a
    scan's texture is an atlas and its opposite edges belong to unrelated charts.
    """
    height, width = image.shape[:2]
    uv = np.where((uv < 0) | (uv > 1), np.mod(uv, 1.0), uv)
    x = uv[:, 0] * width - 0.5
    y = (1.0 - uv[:, 1]) * height - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    xs = np.clip(np.stack([x0, x0 + 1]), 0, width - 1)
    ys = np.clip(np.stack([y0, y0 + 1]), 0, height - 1)
    top = image[ys[0], xs[0]] * (1 - fx) + image[ys[0], xs[1]] * fx
    bottom = image[ys[1], xs[0]] * (1 - fx) + image[ys[1], xs[1]] * fx
    return top * (1 - fy) + bottom * fy


def _mesh_colors(mesh, face_ids: np.ndarray, bary: np.ndarray) -> tuple[np.ndarray | None, str]:
    """Colours N×3 of surface samples from a mesh's texture, vertex or face colours, and which."""
    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    faces = np.asarray(mesh.faces)
    if kind == "texture":
        uv = getattr(visual, "uv", None)
        image = _texture_image(getattr(visual, "material", None))
        if uv is not None and len(uv) == len(mesh.vertices) and image is not None:
            uv_points = (bary[:, :, None] * np.asarray(uv, dtype=np.float64)[faces[face_ids]]).sum(1)
            return sample_texture(image, uv_points), "texture"
        main = getattr(getattr(visual, "material", None), "main_color", None)
        if main is not None:
            return np.broadcast_to(np.asarray(main[:3], dtype=np.float32) / 255.0, (face_ids.shape[0], 3)), "material"
        return None, "none"
    if kind == "vertex":
        colors = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        return (bary[:, :, None] * colors[faces[face_ids]]).sum(1), "vertex"
    if kind == "face":
        return np.asarray(visual.face_colors, dtype=np.float64)[face_ids, :3] / 255.0, "face"
    return None, "none"


def _sample_meshes(meshes: list, num_points: int, rng: np.random.Generator, path: Path) -> ScanSamples:
    """``num_points`` samples uniformly by area over all meshes together."""
    areas = []
    for mesh in meshes:
        corners = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
        cross = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        areas.append(0.5 * np.linalg.norm(cross, axis=1))
    totals = np.array([a.sum() for a in areas])
    if not totals.sum() > 0:
        raise InputError(path, "the mesh has no surface area (all faces are degenerate)")
    counts = rng.multinomial(num_points, totals / totals.sum())
    points, normals, colors, sources = [], [], [], set()
    for mesh, area, count in zip(meshes, areas, counts):
        if count == 0:
            continue
        face_ids = rng.choice(area.shape[0], size=count, p=area / area.sum())
        r1, r2 = np.sqrt(rng.random(count)), rng.random(count)
        bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
        corners = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)[face_ids]]
        points.append((bary[:, :, None] * corners).sum(1))
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        normals.append(normal / np.linalg.norm(normal, axis=1, keepdims=True))
        color, source = _mesh_colors(mesh, face_ids, bary)
        colors.append(np.full((count, 3), GREY) if color is None else color)
        sources.add(source)
    notes = [] if sources - {"none"} else [NO_COLOURS]
    return ScanSamples(np.concatenate(points), np.concatenate(normals), np.concatenate(colors), "mesh", notes)


def _point_cloud_normals(cloud, path: Path) -> np.ndarray:
    raw = getattr(cloud, "metadata", {}).get("_ply_raw", {}).get("vertex", {}).get("data")
    names = getattr(getattr(raw, "dtype", None), "names", None) or ()
    if not {"nx", "ny", "nz"} <= set(names):
        raise InputError(
            path,
            "is a point cloud without normals: training needs oriented points (a PLY with "
            "properties nx, ny, nz), or give the scan as a mesh",
        )
    return np.stack([np.asarray(raw[k], dtype=np.float64).reshape(-1) for k in ("nx", "ny", "nz")], axis=1)


def _sample_point_clouds(clouds: list, num_points: int, rng: np.random.Generator, path: Path) -> ScanSamples:
    """All points (with normals and colours) of the clouds, subsampled to ``num_points`` if more."""
    points = np.concatenate([np.asarray(c.vertices, dtype=np.float64) for c in clouds])
    normals = np.concatenate([_point_cloud_normals(c, path) for c in clouds])
    colors = []
    notes = []
    for cloud in clouds:
        rgb = np.asarray(getattr(cloud, "colors", np.zeros((0, 4))))
        if rgb.ndim != 2 or rgb.shape[0] != len(cloud.vertices):
            rgb = np.asarray(getattr(getattr(cloud, "visual", None), "vertex_colors", np.zeros((0, 4))))
        if rgb.ndim == 2 and rgb.shape[0] == len(cloud.vertices) and rgb.shape[1] >= 3:
            colors.append(rgb[:, :3].astype(np.float64) / 255.0)
        else:
            colors.append(np.full((len(cloud.vertices), 3), GREY))
            notes.append(NO_COLOURS)
    colors = np.concatenate(colors)
    length = np.linalg.norm(normals, axis=1)
    usable = np.isfinite(length) & (length > 1e-8) & np.isfinite(points).all(axis=1)
    if not usable.any():
        raise InputError(path, "no point has a usable normal (all zero or not finite)")
    if not usable.all():
        notes.append(f"dropped {int((~usable).sum())} points with zero or invalid normals")
    points, normals, colors = points[usable], normals[usable] / length[usable, None], colors[usable]
    if points.shape[0] > num_points:
        keep = np.sort(rng.choice(points.shape[0], size=num_points, replace=False))
        points, normals, colors = points[keep], normals[keep], colors[keep]
    elif points.shape[0] < num_points:
        notes.append(f"only {points.shape[0]} points (fewer than {num_points}): kept them all")
    return ScanSamples(points, normals, colors, "points", notes)


def read_scan(path: str | Path, num_points: int, rng: np.random.Generator) -> ScanSamples:
    """Ground-truth samples of one scan file (mesh: ``num_points`` area-uniform samples; point
    cloud: its own points, subsampled to ``num_points``). InputError when it cannot be used."""
    path = Path(path)
    geometries = _load_geometry(path)
    meshes = [g for g in geometries if getattr(g, "faces", None) is not None and len(g.faces)]
    if meshes:
        samples = _sample_meshes(meshes, num_points, rng, path)
    else:
        samples = _sample_point_clouds(geometries, num_points, rng, path)
    samples.colors = np.clip(samples.colors, 0.0, 1.0)
    return samples


# --------------------------------------------------------------------------------------------
# Checking a scan against the posed body
# --------------------------------------------------------------------------------------------


def alignment_problem(scan_points: np.ndarray, body_points: np.ndarray) -> str | None:
    """Why a scan does not line up with the posed body, or None when it does.

    Args:
        scan_points: N×3 surface samples of the scan. body_points: M×3 surface samples of the body.
    Returns:
        A message with the measured offsets and the likely cause, when the centroids are more than
        :data:`MAX_CENTROID_OFFSET` apart or the vertical extents differ by more than
        :data:`MAX_HEIGHT_MISMATCH`.
    """
    offset = float(np.linalg.norm(scan_points.mean(0) - body_points.mean(0)))
    scan_extent = np.ptp(scan_points, axis=0)
    body_extent = np.ptp(body_points, axis=0)
    ratio = scan_extent[2] / max(body_extent[2], 1e-9)
    if offset <= MAX_CENTROID_OFFSET and abs(ratio - 1) <= MAX_HEIGHT_MISMATCH:
        return None
    size = scan_extent.max() / max(body_extent.max(), 1e-9)
    if 300 < size < 3000:
        cause = "it looks like millimetres: scale the scan by 0.001"
    elif 30 < size < 300:
        cause = "it looks like centimetres: scale the scan by 0.01"
    elif abs(scan_extent[1] / max(body_extent[2], 1e-9) - 1) < MAX_HEIGHT_MISMATCH and ratio < 0.75:
        cause = "it looks Y-up: turn it into the Z-up world with (x, y, z) → (x, −z, y)"
    else:
        cause = "the scan and the poses may be in different frames (Y-up vs Z-up, an offset) or units (mm vs m)"
    return (
        f"the scan does not line up with the posed body (centroids {offset:.2f} m apart, height "
        f"{scan_extent[2]:.3g} m vs the body's {body_extent[2]:.2f} m): {cause}; scans must be in the "
        "poses' Z-up world, in metres"
    )


def outward_fraction(
    points: np.ndarray, normals: np.ndarray, body_vertices: np.ndarray, body_normals: np.ndarray
) -> float:
    """Share of scan normals that point the way the nearest body vertex's normal points."""
    from scipy.spatial import cKDTree

    _, nearest = cKDTree(body_vertices).query(points)
    return float(((normals * body_normals[nearest]).sum(1) > 0).mean())


# --------------------------------------------------------------------------------------------
# Planning: which scan is which frame of which sequence
# --------------------------------------------------------------------------------------------


@dataclass
class SequencePlan:
    """One sequence: its name, its scans (frame order) and its motion (one frame per scan)."""

    name: str
    scans: list[Path]
    motion_path: Path
    motion: Motion


def _motion_for(folder: Path, poses_dir: Path) -> Path:
    matches = [poses_dir / f"{folder.name}{ext}" for ext in MOTION_EXTENSIONS]
    matches = [path for path in matches if path.is_file()]
    if not matches:
        raise InputError(
            poses_dir,
            f"no motion file for the scans in {folder}: expected {folder.name}.npz "
            f"(or .pkl, .bvh) here, one per scan sub-folder",
        )
    if len(matches) > 1:
        raise InputError(poses_dir, f"several motion files for {folder.name}: {', '.join(p.name for p in matches)}")
    return matches[0]


def plan_sequences(scans_dir: str | Path, poses_file: str | Path) -> list[SequencePlan]:
    """The sequences to prepare, with the counts checked (see the module docstring for the layout)."""
    from scale_render.motion import load_motion

    scans_dir, poses = Path(scans_dir), Path(poses_file)
    if not scans_dir.is_dir():
        raise InputError(scans_dir, "not a folder: expected a folder of scans (.ply, .obj)")
    if not poses.exists():
        raise InputError(poses, "no such file or folder")
    flat = find_scans(scans_dir)
    folders = sorted(
        (d for d in scans_dir.iterdir() if d.is_dir() and not d.name.startswith(".") and find_scans(d)),
        key=_natural_key,
    )
    if flat and folders:
        raise InputError(
            scans_dir,
            f"holds both scans ({flat[0].name}, ...) and sub-folders of scans "
            f"({folders[0].name}/, ...): use one layout, either one sequence of scans or "
            "one sub-folder per sequence",
        )
    if not flat and not folders:
        raise InputError(
            scans_dir, f"no scans found: expected {' or '.join(SCAN_EXTENSIONS)} files, or sub-folders of them"
        )
    if flat:
        if poses.is_dir():
            raise InputError(
                poses,
                f"is a folder, but {scans_dir} holds one sequence of scans: give one motion file "
                "with one frame per scan",
            )
        groups = [(poses.stem, flat, poses)]
    else:
        if not poses.is_dir():
            raise InputError(
                poses,
                f"{scans_dir} holds one sub-folder of scans per sequence, so the poses must be a "
                "folder with one motion file per sub-folder, named like it "
                f"(e.g. {folders[0].name}.npz)",
            )
        groups = [(folder.name, find_scans(folder), _motion_for(folder, poses)) for folder in folders]
    plans = []
    for name, scans, motion_path in groups:
        motion = load_motion(motion_path)
        if motion.num_frames != len(scans):
            where = scans[0].parent
            raise InputError(
                motion_path,
                f"has {motion.num_frames} frames but {where} holds {len(scans)} scans: one "
                "pose per scan is needed (scans in name order are frames in order)",
            )
        plans.append(SequencePlan(name, scans, motion_path, motion))
    return plans


# --------------------------------------------------------------------------------------------
# The whole job
# --------------------------------------------------------------------------------------------


def _existing(path: Path, resolution: int, sequence: str, frame: int) -> bool:
    """Whether ``path`` already holds this frame as a valid packed sample."""
    if not path.is_file():
        return False
    try:
        sample = read_sample(path)
    except InputError:
        return False
    return sample.resolution == resolution and sample.sequence == sequence and sample.frame == frame


def _settings_match(out: Path, uv_res: int, num_points: int, seed: int) -> bool:
    """Whether frames already in ``out`` were made with these settings (else all are redone)."""
    if not (out / "meta.json").is_file():
        return False
    try:
        previous = read_meta(out)
    except InputError:
        return False
    wanted = {
        "source": "prepare",
        "generator_version": PREPARE_VERSION,
        "uv_res": uv_res,
        "num_points": num_points,
        "split_seed": seed,
    }
    return all(previous.get(key) == value for key, value in wanted.items())


def _scan_rng(seed: int, name: str) -> np.random.Generator:
    """A generator per frame, keyed by its name: the same samples whatever else is (re)done."""
    return np.random.default_rng([seed, zlib.crc32(name.encode("utf-8"))])


def prepare_scans(
    scans_dir: str | Path,
    poses_file: str | Path,
    out_dir: str | Path,
    uv_res: int = 32,
    num_points: int = 40000,
    body=None,
    seed: int = 0,
    test_fraction: float = 0.3,
    progress: bool = True,
) -> dict:
    """Turn scans plus their poses into a packed dataset (``out_dir/{train,test}``, ``meta.json``).

    Args:
        scans_dir: a folder of scans, or of one sub-folder of scans per sequence.
        poses_file: one motion file (one frame per scan), or a folder of them (one per sub-folder).
        out_dir: the dataset folder. uv_res: resolution R of the positional map.
        num_points: ground-truth points per frame (meshes are sampled to exactly this many; point
            clouds with more are subsampled, with fewer kept whole).
        body: the body model the poses drive (default: Anny, loaded only if a frame needs it).
        seed: drives the sampling and the split. test_fraction: share of sequences held out.
        progress: show a progress bar.
    Returns:
        Summary: ``sequences`` (name → split), ``frames`` per split, ``written``, ``skipped``
        (already there), ``moved`` (already there, but in the other split), ``warnings`` (lines),
        ``seconds``.
    """
    from tqdm import tqdm

    from smplpix.runs import progress_bar

    if not (isinstance(uv_res, int) and uv_res >= 4):
        raise InputError("--uv-res", f"expected an integer of at least 4, got {uv_res}")
    if not (isinstance(num_points, int) and num_points >= 1):
        raise InputError("--points", f"expected a positive number of points, got {num_points}")
    if not 0.0 <= test_fraction < 1.0:
        raise InputError("--test-fraction", f"expected a value in [0, 1), got {test_fraction}")
    started = time.perf_counter()
    scans_dir, out = Path(scans_dir), Path(out_dir)
    plans = plan_sequences(scans_dir, poses_file)
    split = split_sequences([p.name for p in plans], test_fraction, seed)
    outfit = scans_dir.resolve().name
    state: dict = {"body": body}

    def model():
        """The body, its UV layout and its surface, built on first use (a resumed run may need none)."""
        if "layout" not in state:
            import torch

            from scale_render.body import load_body
            from scale_render.uv.info import body_uv_layout

            state["body"] = state["body"] if state["body"] is not None else load_body("anny")
            state["layout"] = body_uv_layout(state["body"], uv_res)
            state["surface"] = state["body"].surface_faces
            state["surface_vertices"] = torch.unique(state["surface"])
        return state["body"], state["layout"], state["surface"], state["surface_vertices"]

    reuse = _settings_match(out, uv_res, num_points, seed)
    meta = {
        "body_model": body.name if body is not None else "anny",
        "uv_res": uv_res,
        "outfit": outfit,
        "source": "prepare",
        "split_seed": seed,
        "test_fraction": test_fraction,
        "num_points": num_points,
        "generator_version": PREPARE_VERSION,
        "scans": str(scans_dir),
        "poses": str(poses_file),
        "sequences": {
            p.name: {
                "split": split[p.name],
                "frames": len(p.scans),
                "motion": str(p.motion_path),
                "scans": [s.name for s in p.scans],
            }
            for p in plans
        },
    }
    write_meta(out, {**meta, "complete": False})
    total = sum(len(p.scans) for p in plans)
    written = skipped = moved = 0
    warnings: list[str] = []
    bar = progress_bar(total=total, unit="scan", desc="prepare", disable=not progress)

    def warn(path: Path, message: str) -> None:
        if message == NO_COLOURS:  # said once: a whole uncoloured set would repeat it per scan
            if NO_COLOURS in state:
                return
            state[NO_COLOURS] = True
            message += " (not repeated for further scans without colours)"
        line = f"scale-render: warning: {path}: {message}"
        warnings.append(line)
        tqdm.write(line, file=sys.stderr)

    for plan in plans:
        target_split = split[plan.name]
        for frame, scan_path in enumerate(plan.scans):
            name = sample_name(plan.name, frame)
            path = out / target_split / f"{name}.npz"
            other = [out / s / f"{name}.npz" for s in SPLITS if s != target_split]
            if reuse and _existing(path, uv_res, plan.name, frame):
                skipped += 1
            elif reuse and any(_existing(o, uv_res, plan.name, frame) for o in other):
                # written by an earlier run with another split: move it rather than recompute
                source = next(o for o in other if _existing(o, uv_res, plan.name, frame))
                path.parent.mkdir(parents=True, exist_ok=True)
                os.replace(source, path)
                moved += 1
            else:
                _prepare_one(scan_path, plan, frame, path, num_points, seed, outfit, model, warn)
                written += 1
            for stale in other:  # a frame lives in one split only
                if stale.exists():
                    stale.unlink()
            bar.update(1)
    bar.close()
    counts = {s: sum(len(p.scans) for p in plans if split[p.name] == s) for s in SPLITS}
    summary = {
        "out": str(out),
        "sequences": split,
        "frames": counts,
        "written": written,
        "skipped": skipped,
        "moved": moved,
        "warnings": warnings,
        "seconds": round(time.perf_counter() - started, 2),
    }
    if state.get("body") is not None:
        from scale_render.body.spec import BodySpec

        meta["body_model"] = state["body"].name
        meta["body"] = BodySpec.of(state["body"]).to_dict()  # training rebuilds this body
        info = getattr(state["body"], "info", None)
        if callable(info):
            meta["body_info"] = info()
    write_meta(
        out,
        {
            **meta,
            "complete": True,
            "counts": counts,
            "last_run": {k: v for k, v in summary.items() if k != "warnings"} | {"warnings": len(warnings)},
        },
    )
    return summary


def _prepare_one(
    scan_path: Path, plan: SequencePlan, frame: int, path: Path, num_points: int, seed: int, outfit: str, model, warn
) -> None:
    """Read, check and write one frame."""
    import torch

    from scale_render.geometry import vertex_normals
    from scale_render.uv.info import normalised_posmap

    samples = read_scan(scan_path, num_points, _scan_rng(seed, path.stem))
    for note in samples.notes:
        warn(scan_path, note)
    body, layout, surface, surface_vertices = model()
    pose, trans = plan.motion.poses[frame : frame + 1], plan.motion.trans[frame : frame + 1]
    posed = body.pose_numpy(pose, trans)
    vertices = posed.vertices[0]
    problem = alignment_problem(samples.points, _body_surface_points(vertices, surface))
    if problem:
        warn(scan_path, problem)
    else:
        normals = vertex_normals(vertices, surface)
        keep = surface_vertices
        share = outward_fraction(samples.points, samples.normals, vertices[keep].numpy(), normals[keep].numpy())
        if share < 0.5:
            samples.normals = -samples.normals
            warn(
                scan_path,
                f"{100 * (1 - share):.0f} % of the normals pointed into the body: flipped them all "
                "(the faces are wound inwards)",
            )
    with torch.no_grad():
        posmap = normalised_posmap(body, layout, posed)[0].numpy()
    normals = samples.normals / np.linalg.norm(samples.normals, axis=1, keepdims=True)
    write_sample(
        path,
        Sample(
            posmap=posmap,
            body_verts=vertices.numpy(),
            points=samples.points.astype(np.float32),
            normals=normals.astype(np.float32),
            colors=samples.colors.astype(np.float32),
            pose=plan.motion.poses[frame],
            trans=plan.motion.trans[frame],
            outfit=outfit,
            sequence=plan.name,
            frame=frame,
        ),
    )


def _body_surface_points(vertices, surface, count: int = 20000) -> np.ndarray:
    """Area-uniform samples of the posed body's visible surface (fixed generator: a pure function)."""
    import torch

    from scale_render.geometry import sample_surface

    face_ids, bary = sample_surface(vertices, surface, count, torch.Generator().manual_seed(0))
    return (bary[:, :, None] * vertices[surface[face_ids]]).sum(1).numpy()
