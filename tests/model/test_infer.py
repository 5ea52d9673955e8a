"""Inference: point budgets, adaptive upsampling, PLY files that other tools read back."""

import numpy as np
import torch
import trimesh

from scale_render.config import make_config
from scale_render.data.prepare import export_scan_ply
from scale_render.infer import adaptive_counts, grid_patch_areas, infer_motion, patch_palette
from scale_render.train import train
from tests.model.fake_data import write_fake_dataset


def test_adaptive_counts_follow_area_and_sum_to_the_total():
    areas = torch.tensor([1.0, 2.0, 7.0])
    counts = adaptive_counts(areas, 1003)
    assert int(counts.sum()) == 1003 and (counts >= 1).all()
    assert abs(int(counts[2]) / int(counts[0]) - 7) < 0.1


def test_grid_patch_area_of_a_flat_unit_square():
    side = torch.linspace(0, 1, 4)
    u, v = torch.meshgrid(side, side, indexing="ij")
    grid = torch.stack([u, v, torch.zeros_like(u)], -1).reshape(1, 1, 16, 3)
    assert torch.allclose(grid_patch_areas(grid), torch.tensor([[1.0]]))
    assert torch.allclose(grid_patch_areas(2 * grid), torch.tensor([[4.0]]))


def test_ply_round_trip_through_trimesh(tmp_path):
    rng = np.random.default_rng(0)
    points, colors = rng.normal(size=(50, 3)).astype(np.float32), rng.random((50, 3))
    normals = points / np.linalg.norm(points, axis=1, keepdims=True)
    export_scan_ply(tmp_path / "a.ply", points, normals, colors)
    cloud = trimesh.load(tmp_path / "a.ply", process=False)
    assert np.allclose(np.asarray(cloud.vertices), points, atol=1e-6)
    assert np.abs(np.asarray(cloud.colors)[:, :3] / 255.0 - colors).max() <= 0.5 / 255 + 1e-9


def test_patch_palette_is_distinct_and_in_range():
    palette = patch_palette(600)
    assert palette.shape == (600, 3) and palette.min() >= 0 and palette.max() <= 1
    assert len({tuple(np.round(c, 3)) for c in palette.numpy()}) > 550


def test_infer_writes_one_cloud_per_frame(anny_body, tmp_path, cmu_clips):
    data = write_fake_dataset(tmp_path / "data", anny_body, num_sequences=2, frames=2, points=1000)
    run = tmp_path / "run"
    train(make_config("tiny", {"data": str(data), "out": str(run), "epochs": 1, "batch_size": 2}), progress=False)
    summary = infer_motion(
        run,
        cmu_clips["02_04"],
        tmp_path / "out",
        points=3000,
        adaptive=True,
        patch_colors=True,
        frames=(0, 2),
        fps=30,
        progress=False,
    )
    assert summary["frames"] == 2 and summary["points_per_frame"] == 3000
    cloud = trimesh.load(tmp_path / "out" / "frame_00001.ply", process=False)
    assert len(cloud.vertices) == 3000
    assert (tmp_path / "out" / "frame_00001_patches.ply").exists()
    # world coordinates: the cloud stands where the body stands
    assert 0.5 < float(np.asarray(cloud.vertices)[:, 2].mean()) < 1.5
