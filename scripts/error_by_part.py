"""Where a SCALE model's held-out error is: Chamfer, normal and colour error by body part.

    .venv/bin/python scripts/error_by_part.py --run scale_render/assets/models/shortlong \
        --data /work/data2/shortlong [--max-frames 40] [--seed 0] [--json out.json]
    .venv/bin/python scripts/error_by_part.py --run scale_render/assets/models/{blazerlong,shortlong,skirt} \
        --data /work/data2/{blazerlong,shortlong,skirt} --figure docs/error_on_body.png

The evaluation's Chamfer is a mean over the model's points (each to its nearest ground-truth
point) plus a mean over the ground-truth points (each to its nearest model point). This script
splits both sums by body part: a model point belongs to its patch's part (the body face under
the patch's UV pixel), a ground-truth point to the part of its nearest model point. A part's
share of the Chamfer is what the total would lose if that part's error were zero; "per point"
is its mean error, to compare with the whole body's. The normal and colour errors are split as
the model points are. One sampling seed (``eval`` averages three), test split.

``--figure`` draws the same distances on the body instead, one row per run, for the middle
held-out frame: the ground-truth points coloured by their distance to the nearest model point
(where the model leaves the surface uncovered), then the model's points coloured by their
distance to the nearest ground-truth point (where they leave the surface), front and back.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scale_render.body.base import BODY_PARTS  # noqa: E402
from scale_render.evaluate import load_evaluation, random_patch_grid  # noqa: E402
from scale_render.model.losses import point_errors  # noqa: E402

NEIGHBOURS = 32
"""The figure colours each point by the RMS distance over this many of its nearest neighbours."""


def part_errors(run: Path, data: Path, max_frames: int, seed: int) -> dict:
    """Per-part sums over the frames: {part: {pred_points, gt_points, to_gt, to_pred, normal, color}}."""
    scale_run, frames = load_evaluation(run, data, "test", progress=False)[:2]
    model, layout = scale_run.model, scale_run.layout
    patch_part = scale_run.body.face_parts.numpy()[layout.face_ids]  # K
    grid = random_patch_grid(model.config.patch_points, seed)
    point_part = np.repeat(patch_part, grid.shape[0])  # K·M, patch by patch as ScaleOutput.flat
    chosen = np.linspace(0, len(frames) - 1, min(max_frames, len(frames))).round().astype(int)
    parts = len(BODY_PARTS)
    sums = {k: np.zeros(parts) for k in ("pred_points", "gt_points", "to_gt", "to_pred", "normal", "color")}
    with torch.no_grad():
        for f in chosen:
            inputs, gt_p, gt_n, gt_c = frames.batch(torch.tensor([f]))
            out = model(inputs, grid).flat()
            normals, colors = (None if x is None else x[0] for x in (out.normals, out.colors))
            errors = {
                k: v.numpy() for k, v in point_errors(out.points[0], normals, colors, gt_p[0], gt_n[0], gt_c[0]).items()
            }
            gt_part = point_part[errors["to_pred_index"]]
            pred_count, gt_count = len(point_part), len(gt_part)
            sums["pred_points"] += np.bincount(point_part, minlength=parts) / pred_count
            sums["gt_points"] += np.bincount(gt_part, minlength=parts) / gt_count
            sums["to_gt"] += np.bincount(point_part, weights=errors["to_gt"], minlength=parts) / pred_count
            sums["to_pred"] += np.bincount(gt_part, weights=errors["to_pred"], minlength=parts) / gt_count
            for key, per_channel in (("normal", 1), ("color", 3)):  # colour L1 per channel, as eval reports it
                if key in errors:
                    weights = errors[key] / per_channel
                    sums[key] += np.bincount(point_part, weights=weights, minlength=parts) / pred_count
    count = len(chosen)
    return {k: v / count for k, v in sums.items()} | {"frames": count}


def local_rms(points: torch.Tensor, squared: torch.Tensor, neighbours: int = NEIGHBOURS) -> torch.Tensor:
    """Root mean of ``squared`` (N) over each point's ``neighbours`` nearest in ``points`` (N×3): N.

    One point's distance to the other cloud is mostly the sampling's luck; its neighbourhood's
    mean is the local Chamfer term, which is what the picture should show.
    """
    from scipy.spatial import cKDTree

    _, index = cKDTree(points.numpy()).query(points.numpy(), k=neighbours)
    return squared[torch.from_numpy(index)].mean(-1).sqrt()


def frame_distances(run: Path, data: Path, seed: int) -> dict:
    """The middle held-out frame's points and their local RMS distances in metres: {gt_points, to_pred, pred_points, to_gt}."""
    scale_run, frames = load_evaluation(run, data, "test", progress=False)[:2]
    model = scale_run.model
    with torch.no_grad():
        inputs, gt_p, gt_n, gt_c = frames.batch(torch.tensor([len(frames) // 2]))
        out = model(inputs, random_patch_grid(model.config.patch_points, seed)).flat()
        errors = point_errors(out.points[0], None, None, gt_p[0], gt_n[0], gt_c[0])
    pred_points = out.points[0].float()
    return {
        "gt_points": gt_p[0],
        "to_pred": local_rms(gt_p[0], errors["to_pred"]),
        "pred_points": pred_points,
        "to_gt": local_rms(pred_points, errors["to_gt"]),
    }


def error_figure(runs: list[Path], datas: list[Path], seed: int, out: Path, max_mm: float = 20.0) -> None:
    """One row per run: ground truth by distance to the model, the model by distance to the ground truth, front and back."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from smplpix.camera import frame_bounds
    from smplpix.raster_select import make_rasteriser
    from smplpix.runs import atomic_write

    colormap = matplotlib.colormaps["magma"]
    width, height = 224, 384  # a standing body: tall panels
    titles = [f"{what}, {side}" for what in ("truth → model", "model → truth") for side in ("front", "back")]
    figure, axes = plt.subplots(len(runs), 4, figsize=(7, 3.2 * len(runs) + 0.8), squeeze=False)
    with make_rasteriser("auto") as rasteriser:
        for row, (run, data) in enumerate(zip(runs, datas)):
            frame = frame_distances(run, data, seed)
            points = frame["gt_points"]
            low, high = points.min(0).values, points.max(0).values
            cells = []
            # splats about the points' spacing (20,000 and 9,840 points over ~1.8 m²), so the surface reads as one
            for key_points, key_distance, radius in (("gt_points", "to_pred", 0.007), ("pred_points", "to_gt", 0.012)):
                scaled = (frame[key_distance] * 1000 / max_mm).clamp(0, 1).numpy()
                colors = torch.from_numpy(colormap(scaled)[:, :3]).float()
                for azimuth in (0.0, 180.0):
                    camera = frame_bounds(low, high, width, height, azimuth_degrees=azimuth, margin=0.5)
                    image = rasteriser.rasterise(
                        frame[key_points], colors, camera, background=(0.85, 0.85, 0.85), radius_m=radius
                    ).rgb
                    cells.append(image.clamp(0, 1).numpy())
            for column, image in enumerate(cells):
                axis = axes[row][column]
                axis.imshow(image)
                axis.set_xticks([])
                axis.set_yticks([])
                if row == 0:
                    axis.set_title(titles[column], fontsize=9)
            axes[row][0].set_ylabel(run.name, fontsize=11)
    figure.subplots_adjust(wspace=0.03, hspace=0.03)
    scale = plt.cm.ScalarMappable(norm=matplotlib.colors.Normalize(0, max_mm), cmap=colormap)
    bar = figure.colorbar(scale, ax=axes.ravel().tolist(), orientation="horizontal", fraction=0.03, pad=0.02)
    bar.set_label(
        f"distance to the nearest point of the other cloud, RMS over {NEIGHBOURS} neighbours "
        f"(mm; {max_mm:.0f} and above: brightest)"
    )
    atomic_write(out, lambda tmp: figure.savefig(tmp, format="png", dpi=90, bbox_inches="tight"))
    print(f"wrote {out}")


def table(sums: dict) -> str:
    """Markdown rows by descending share of the Chamfer."""
    chamfer = sums["to_gt"] + sums["to_pred"]
    total = chamfer.sum()
    normal_total, color_total = sums["normal"].sum(), sums["color"].sum()
    lines = [
        "| part | points | share of Chamfer | Chamfer per point ÷ body's | normal diff. ×1e-1 | colour L1 |",
        "|---|---|---|---|---|---|",
    ]
    for i in np.argsort(-chamfer):
        share_points = sums["pred_points"][i]
        if share_points == 0:
            continue
        # the part's own mean over its points in both directions, against the body's mean
        per_point = (sums["to_gt"][i] + sums["to_pred"][i]) / (share_points + sums["gt_points"][i]) / (total / 2)
        normal = 10 * sums["normal"][i] / share_points
        color = sums["color"][i] / share_points
        lines.append(
            f"| {BODY_PARTS[i]} | {100 * share_points:.1f} % | {100 * chamfer[i] / total:.1f} % | "
            f"{per_point:.2f}× | {normal:.2f} | {color:.3f} |"
        )
    lines.append(
        f"| **all** | 100 % | 100 % ({total * 1e4:.3f} ×1e-4 m²) | 1.00× | {10 * normal_total:.2f} | {color_total:.3f} |"
    )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True, type=Path, nargs="+", help="SCALE runs or shipped model folders")
    parser.add_argument("--data", required=True, type=Path, nargs="+", help="one data set per run, in the same order")
    parser.add_argument("--max-frames", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, help="the per-part sums (with one run)")
    parser.add_argument("--figure", type=Path, help="draw the distances on the body instead of the table")
    args = parser.parse_args()
    if len(args.run) != len(args.data):
        parser.error(f"--run has {len(args.run)} folders and --data {len(args.data)}: give one data set per run")
    if args.json and len(args.run) > 1:
        parser.error("--json takes one --run")
    torch.set_num_threads(1)
    if args.figure:
        error_figure(args.run, args.data, args.seed, args.figure)
        return
    for run, data in zip(args.run, args.data):
        sums = part_errors(run, data, args.max_frames, args.seed)
        print(f"{run} on {data} (test split, {sums['frames']} frames, seed {args.seed}):\n")
        print(table(sums))
        if args.json:
            args.json.write_text(
                json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in sums.items()})
            )


if __name__ == "__main__":
    main()
