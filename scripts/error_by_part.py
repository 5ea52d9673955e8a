"""Where a SCALE model's held-out error is: Chamfer, normal and colour error by body part.

    .venv/bin/python scripts/error_by_part.py --run scale_render/assets/models/shortlong \
        --data /work/data2/shortlong [--max-frames 40] [--seed 0] [--json out.json]

The evaluation's Chamfer is a mean over the model's points (each to its nearest ground-truth
point) plus a mean over the ground-truth points (each to its nearest model point). This script
splits both sums by body part: a model point belongs to its patch's part (the body face under
the patch's UV pixel), a ground-truth point to the part of its nearest model point. A part's
share of the Chamfer is what the total would lose if that part's error were zero; "per point"
is its mean error, to compare with the whole body's. The normal and colour errors are split as
the model points are. One sampling seed (``eval`` averages three), test split.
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
from scale_render.evaluate import random_patch_grid  # noqa: E402
from scale_render.model.losses import point_errors  # noqa: E402
from scale_render.scale_run import load_scale_run  # noqa: E402
from scale_render.train import load_split  # noqa: E402


def part_errors(run: Path, data: Path, max_frames: int, seed: int) -> dict:
    """Per-part sums over the frames: {part: {pred_points, gt_points, to_gt, to_pred, normal, color}}."""
    scale_run = load_scale_run(run)
    model, layout = scale_run.model, scale_run.layout
    frames = load_split(
        data, "test", scale_run.body, layout, scale_run.config.model.frame_mode, gt_points=10**9, seed=0, progress=False
    )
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
    parser.add_argument("--run", required=True, type=Path)
    parser.add_argument("--data", required=True, type=Path)
    parser.add_argument("--max-frames", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(1)
    sums = part_errors(args.run, args.data, args.max_frames, args.seed)
    print(f"{args.run} on {args.data} (test split, {sums['frames']} frames, seed {args.seed}):\n")
    print(table(sums))
    if args.json:
        args.json.write_text(json.dumps({k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in sums.items()}))


if __name__ == "__main__":
    main()
