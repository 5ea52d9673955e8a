"""``scale-render infer``: a motion through a trained SCALE model → per-frame PLY point clouds
(points, normals, colours), patch-coloured clouds and, optionally, Poisson meshes (Open3D).

Point budgets: ``per_patch`` M points on every patch (a regular grid when M is a square, else
seeded random positions), or ``points`` N in all; ``adaptive`` spreads N over the patches in
proportion to their area (paper appendix: the UV map over-samples the head and under-samples the
legs; a patch's area is the sum of the triangles of its decoded training grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scale_render.errors import InputError
from scale_render.model.decoder import grid_pairs, patch_grid
from scale_render.model.scale import ScaleModel, ScaleOutput, body_inputs
from scale_render.uv.posmap import denormalise_by_root
from smplpix.runs import atomic_write


def grid_patch_areas(grid_points: torch.Tensor) -> torch.Tensor:
    """Area of each decoded patch from its √M×√M grid split into triangles.

    Args:
        grid_points: B×K×M×3 points decoded on the regular training grid (M a square ≥ 4).
    Returns:
        B×K areas (m²).
    """
    b, k, m, _ = grid_points.shape
    side = math.isqrt(m)
    g = grid_points.reshape(b, k, side, side, 3)
    a, bb, c, d = g[:, :, :-1, :-1], g[:, :, 1:, :-1], g[:, :, :-1, 1:], g[:, :, 1:, 1:]
    tri1 = torch.linalg.cross(bb - a, c - a).norm(dim=-1) / 2
    tri2 = torch.linalg.cross(c - d, bb - d).norm(dim=-1) / 2
    return (tri1 + tri2).sum(dim=(2, 3))


def adaptive_counts(areas: torch.Tensor, total: int) -> torch.Tensor:
    """Points per patch ∝ area, summing to ``total`` (largest remainders), at least one each.

    Args:
        areas: K. Returns: K long.
    """
    k = areas.shape[0]
    if total < k:
        raise InputError("--points", f"need at least one point per patch ({k}), got {total}")
    share = (areas / areas.sum()).double() * (total - k)
    counts = share.floor().long()
    remainder = total - k - int(counts.sum())
    counts[torch.argsort(share - counts.double(), descending=True)[:remainder]] += 1
    return counts + 1


def ragged_pairs(counts: torch.Tensor, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(patch index, seeded uniform positions) for ``counts[k]`` points on patch k."""
    generator = torch.Generator().manual_seed(seed)
    index = torch.arange(counts.shape[0]).repeat_interleave(counts)
    return index, torch.rand(index.shape[0], 2, generator=generator)


def area_pairs(
    model: ScaleModel, inputs, total: int, seed: int = 0, area_grid: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """(patch index, positions) of ``total`` points spread over the patches in proportion to their
    areas, decoded on the regular grid (``area_grid`` points, a square ≥ 4; 0: the model's M if
    a square ≥ 4, else 16), averaged over the batch's bodies; positions seeded uniform in each
    patch. The areas come from the model in eval mode and without gradient, so a training
    step's BatchNorm statistics are not touched."""
    if area_grid:
        grid = patch_grid(area_grid)
    else:
        grid = model.grid if model.grid.shape[0] >= 4 else patch_grid(16)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            areas = grid_patch_areas(model(inputs, grid.to(inputs.posmap.device)).points.float()).mean(0)
    finally:
        model.train(was_training)
    index, positions = ragged_pairs(adaptive_counts(areas.cpu(), total), seed)
    return index.to(inputs.posmap.device), positions.to(inputs.posmap.device)


def patch_palette(num_patches: int) -> torch.Tensor:
    """A fixed, distinct-looking colour per patch (golden-ratio hues), K×3 in [0, 1]."""
    hue = (torch.arange(num_patches, dtype=torch.float64) * 0.6180339887) % 1.0
    sat = 0.55 + 0.35 * ((torch.arange(num_patches) * 7) % 3) / 2
    val = 0.95 - 0.25 * ((torch.arange(num_patches) * 5) % 2)
    h6 = hue * 6
    i = h6.floor().long() % 6
    f = h6 - h6.floor()
    p, q, t = val * (1 - sat), val * (1 - sat * f), val * (1 - sat * (1 - f))
    table = torch.stack(
        [torch.stack(c, -1) for c in ((val, t, p), (q, val, p), (p, val, t), (p, q, val), (t, p, val), (val, p, q))]
    )
    return table[i, torch.arange(num_patches)].float()


def require_open3d(option: str):
    """The open3d module, or one clear error naming ``option`` and how to install the extra."""
    try:
        import open3d
    except ImportError as err:
        raise InputError(
            option, f"needs Open3D: pip install 'scale-render[mesh]' (and Debian's libusb-1.0-0) [{err}]"
        ) from None
    return open3d


def poisson_mesh(points: np.ndarray, normals: np.ndarray, colors: np.ndarray, depth: int = 8):
    """Screened Poisson reconstruction through Open3D (the optional ``mesh`` extra)."""
    o3d = require_open3d("--mesh")
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    cloud.normals = o3d.utility.Vector3dVector(normals.astype(np.float64))
    cloud.colors = o3d.utility.Vector3dVector(colors.astype(np.float64))
    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth)
    densities = np.asarray(densities)
    mesh.remove_vertices_by_mask(densities < np.quantile(densities, 0.02))  # Poisson's far-field skin
    return mesh


def decode_frame(
    model: ScaleModel, inputs, per_patch: int | None, points: int | None, adaptive: bool, seed: int = 0
) -> tuple[ScaleOutput, torch.Tensor]:
    """Decode one batch of bodies with the chosen point budget. Returns (B×P×3 output, patch index P)."""
    k = model.num_patches
    if adaptive:
        if points is None:
            raise InputError("--adaptive", "needs --points N (the total to spread over the patches)")
        index, positions = area_pairs(model, inputs, points, seed)
    elif points is not None:
        per = max(1, math.ceil(points / k))
        index, positions = ragged_pairs(torch.full((k,), per), seed)
        index, positions = index[:points], positions[:points]
    else:
        m = per_patch or model.config.patch_points
        side = math.isqrt(m)
        if side * side == m:
            index, positions = grid_pairs(k, patch_grid(m))
        else:
            index, positions = ragged_pairs(torch.full((k,), m), seed)
    return model.decode_points(inputs, index, positions), index


@dataclass
class DressedBodies:
    """SCALE's clothed points for a batch of posed bodies, in world coordinates.

    Attributes:
        points: B×P×3. normals: B×P×3 unit (None without the normal head).
        colors: B×P×3 in [0, 1] (None without the colour head). patch_index: P, each point's patch.
        vertices: B×V×3 the posed body.
    """

    points: torch.Tensor
    normals: torch.Tensor | None
    colors: torch.Tensor | None
    patch_index: torch.Tensor
    vertices: torch.Tensor


def dress_posed(
    model: ScaleModel,
    layout,
    faces: torch.Tensor,
    posed,
    per_patch: int | None = None,
    points: int | None = None,
    adaptive: bool = False,
    seed: int = 0,
    frame_mode: str = "paper",
    bf16: bool = False,
    outfit_weights: torch.Tensor | None = None,
) -> DressedBodies:
    """Decode SCALE's points for bodies already posed (a :class:`~scale_render.body.base.PosedBody`),
    back in the world frame (:meth:`scale_render.scale_run.ScaleRun.dress` poses and calls it).
    ``per_patch``, ``points``, ``adaptive``, ``seed``: the point budget (:func:`decode_frame`).
    ``bf16``: the network (only: the body's geometry stays float32) under bfloat16 autocast.
    ``outfit_weights``: B×O, the blend of outfits of a multi-outfit model (None: its first outfit)."""
    inputs = body_inputs(posed.vertices, faces, layout, posed.root_rotation, posed.root_position, frame_mode)
    inputs.outfit_weights = outfit_weights
    device = inputs.posmap.device.type
    with torch.no_grad(), torch.autocast(device, dtype=torch.bfloat16, enabled=bf16):
        out, index = decode_frame(model, inputs, per_patch, points, adaptive, seed=seed)
    out = out.float()
    world = denormalise_by_root(out.points, posed.root_rotation, posed.root_position)
    normals = None if out.normals is None else out.normals @ posed.root_rotation.transpose(1, 2)
    return DressedBodies(world, normals, out.colors, index, posed.vertices)


def infer_motion(
    run: str | Path,
    motion_path: str | Path,
    out_dir: str | Path,
    per_patch: int | None = None,
    points: int | None = None,
    adaptive: bool = False,
    patch_colors: bool = False,
    mesh: bool = False,
    frames: tuple[int, int] | None = None,
    fps: float | None = None,
    progress: bool = True,
    outfit: str | None = None,
) -> dict:
    """Run a motion through a trained model and write one PLY per frame (world coordinates).
    ``outfit``: the outfit or blend 'A:0.5,B:0.5' of a multi-outfit model (None: its first)."""
    from scale_render.data.prepare import export_scan_ply
    from scale_render.motion import load_motion
    from scale_render.scale_run import load_scale_run
    from smplpix.runs import progress_bar

    scale_run = load_scale_run(run).with_outfit(outfit)
    motion = load_motion(motion_path, fps=fps)
    start, stop = frames if frames else (0, motion.num_frames)
    if not (0 <= start < stop <= motion.num_frames):
        raise InputError("--frames", f"expected START:END within 0:{motion.num_frames}, got {start}:{stop}")
    out_dir = Path(out_dir)
    palette = patch_palette(scale_run.num_patches)
    written = 0
    with torch.no_grad():
        for f in progress_bar(range(start, stop), desc="infer", unit="frame", disable=not progress):
            dressed = scale_run.dress(
                motion.poses[f : f + 1], motion.trans[f : f + 1], per_patch, points, adaptive, seed=f
            )
            index = dressed.patch_index
            world = dressed.points[0].numpy()
            normals = None if dressed.normals is None else dressed.normals[0].numpy()
            colors = None if dressed.colors is None else dressed.colors[0].numpy()
            export_scan_ply(out_dir / f"frame_{f:05d}.ply", world, normals, colors)
            if patch_colors:
                export_scan_ply(out_dir / f"frame_{f:05d}_patches.ply", world, normals, palette[index].numpy())
            if mesh:
                if normals is None:
                    raise InputError("--mesh", "this model predicts no normals; Poisson meshing needs them")
                import open3d as o3d

                surface = poisson_mesh(world, normals, colors if colors is not None else np.full_like(world, 0.7))
                # the temporary name ends in .ply too: open3d picks its writer by the extension
                atomic_write(
                    out_dir / f"frame_{f:05d}_mesh.ply", lambda tmp, s=surface: o3d.io.write_triangle_mesh(str(tmp), s)
                )
            written += 1
    return {"frames": written, "points_per_frame": int(world.shape[0]), "out": str(out_dir)}
