"""What a perfect model scores: the evaluation's floor set by sampling, not by any network.

    .venv/bin/python scripts/metric_floor.py --data /work/data_dense/blazerlong /work/data_dense/shortlong \
        /work/data_dense/skirt [--pred-points 9840] [--gt-points 20000] [--max-frames 24]

``scale-render eval`` compares a model's P points (9,840 for the shipped preset) with the N
ground-truth points of a frame (20,000 in the training sets). Even a model that put every point
exactly on the true surface, with the true normal and colour, would not score zero: each of its
points is some distance from the nearest of N samples, each sample some distance from the
nearest of P points, and the normal and colour there are those of a neighbour. This script
draws both sets from the same surface, a frame of a dense set (``synth --points 160000``), as
two disjoint random subsets, and scores them with the evaluation's own ``frame_errors``.

Two spreads of the perfect prediction: ``random`` (a Poisson sample of the surface) and
``even`` (one point per cell of a voxel grid sized to give about P points, closer to SCALE's
patches, which tile the surface). The ground truth is always a random subset, as a scan's is.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scale_render.data.packed import list_samples, read_sample  # noqa: E402
from scale_render.model.losses import frame_errors  # noqa: E402


def even_subset(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of about ``count`` points, one per occupied cell of a cubic grid (a random one in
    each), the cell size found by bisection so the occupied cells number about ``count``."""
    low, high = 1e-4, 1.0
    for _ in range(30):
        size = (low * high) ** 0.5
        cells = np.unique(np.floor(points / size).astype(np.int64), axis=0).shape[0]
        if abs(cells - count) < 0.01 * count:
            break
        low, high = (size, high) if cells > count else (low, size)
    keys = np.floor(points / size).astype(np.int64)
    order = rng.permutation(points.shape[0])  # a random representative per cell
    _, first = np.unique(keys[order], axis=0, return_index=True)
    return order[first]


def floor_of_frame(sample, pred_points: int, gt_points: int, spread: str, rng) -> dict[str, float]:
    """The metrics of a perfect prediction of one frame (the evaluation's units)."""
    order = rng.permutation(sample.points.shape[0])
    gt, rest = order[:gt_points], order[gt_points:]
    pred = rest[:pred_points] if spread == "random" else rest[even_subset(sample.points[rest], pred_points, rng)]
    t = {k: torch.from_numpy(getattr(sample, k)).double() for k in ("points", "normals", "colors")}
    errors = frame_errors(
        t["points"][pred], t["normals"][pred], t["colors"][pred], t["points"][gt], t["normals"][gt], t["colors"][gt]
    )
    return {
        "chamfer_l2_1e4": float(errors["chamfer"]) * 1e4,
        "normal_diff_1e1": float(errors["normal"]) * 10,
        "color_l1": float(errors["color"]) / 3,
        "pred": int(pred.shape[0]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", nargs="+", required=True, type=Path, help="dense packed sets (160,000 points)")
    parser.add_argument("--pred-points", type=int, default=9840, help="the model's points per frame")
    parser.add_argument("--gt-points", type=int, default=20000, help="the ground truth's points per frame")
    parser.add_argument("--max-frames", type=int, default=24)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print("| outfit | spread of the perfect points | Chamfer-L2 (×1e-4 m²) | normal diff. (×1e-1) | colour L1 |")
    print("|---|---|---|---|---|")
    for data in args.data:
        paths = list_samples(data, "train") + list_samples(data, "test")
        paths = [paths[i] for i in np.linspace(0, len(paths) - 1, min(args.max_frames, len(paths))).round().astype(int)]
        samples = [read_sample(p) for p in paths]
        need = args.pred_points + args.gt_points
        if samples[0].points.shape[0] < 2 * need:
            raise SystemExit(f"{data}: {samples[0].points.shape[0]} points per frame; a dense set needs {2 * need}")
        for spread in ("random", "even"):
            rng = np.random.default_rng(args.seed)
            rows = [floor_of_frame(s, args.pred_points, args.gt_points, spread, rng) for s in samples]
            mean = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
            print(
                f"| {data.name} | {spread} ({mean['pred']:.0f} points) | {mean['chamfer_l2_1e4']:.3f} | "
                f"{mean['normal_diff_1e1']:.3f} | {mean['color_l1']:.4f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
