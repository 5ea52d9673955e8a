"""SCALE's losses (the paper's training objective): Chamfer, normal, colour, residual; nearest
neighbours without gradient.

Nearest neighbours come from a KD-tree on CPU (scipy's cKDTree) or chunked ``torch.cdist`` on
GPU; only indices are searched, the points are then gathered in torch so gradients flow through
the predicted (and gathered) points.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from scale_render.model.config import LossWeights


def nearest_indices(queries: torch.Tensor, targets: torch.Tensor, chunk: int = 4096) -> torch.Tensor:
    """Index of the nearest target for every query, no gradient.

    Args:
        queries: Q×3. targets: T×3 (same device).
    Returns:
        Q long on the queries' device.
    """
    with torch.no_grad():
        if queries.device.type == "cpu":
            tree = cKDTree(targets.detach().double().numpy())
            # as many threads as torch may use (a run's --threads): side-by-side runs on few
            # cores then neither oversubscribe them nor start threads on every query
            workers = max(1, torch.get_num_threads())
            _, index = tree.query(queries.detach().double().numpy(), k=1, workers=workers)
            return torch.from_numpy(np.asarray(index, dtype=np.int64))
        out = []
        for start in range(0, queries.shape[0], chunk):
            out.append(torch.cdist(queries[start : start + chunk].float(), targets.float()).argmin(dim=1))
        return torch.cat(out)


def point_errors(
    pred_points: torch.Tensor,
    pred_normals: torch.Tensor | None,
    pred_colors: torch.Tensor | None,
    gt_points: torch.Tensor,
    gt_normals: torch.Tensor,
    gt_colors: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """The per-point terms of one frame's errors, before their means (:func:`frame_errors`).

    Args:
        pred_points: P×3. pred_normals, pred_colors: P×3 or None. gt_*: N×3.
    Returns:
        ``to_gt`` P (squared distance of each predicted point to its nearest ground truth),
        ``to_pred`` N (of each ground-truth point to its nearest prediction), ``to_pred_index``
        N (that prediction), and when predicted ``normal`` P (L1 of unit normals to the nearest
        ground truth's) and ``color`` P (L1 over RGB, summed over channels).
    """
    to_gt = nearest_indices(pred_points, gt_points)  # P
    to_pred = nearest_indices(gt_points, pred_points)  # N
    errors = {
        "to_gt": (pred_points - gt_points[to_gt]).pow(2).sum(-1),
        "to_pred": (gt_points - pred_points[to_pred]).pow(2).sum(-1),
        "to_pred_index": to_pred,
    }
    if pred_normals is not None:
        errors["normal"] = (pred_normals - gt_normals[to_gt]).abs().sum(-1)
    if pred_colors is not None:
        errors["color"] = (pred_colors - gt_colors[to_gt]).abs().sum(-1)
    return errors


def frame_errors(
    pred_points: torch.Tensor,
    pred_normals: torch.Tensor | None,
    pred_colors: torch.Tensor | None,
    gt_points: torch.Tensor,
    gt_normals: torch.Tensor,
    gt_colors: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """Chamfer, normal and colour errors of one frame (shared by the losses and the evaluation).

    Args:
        pred_points: P×3. pred_normals, pred_colors: P×3 or None. gt_*: N×3.
    Returns:
        ``chamfer`` (m², both directions summed), and when predicted ``normal`` (L1 of unit
        normals to the nearest ground truth's) and ``color`` (L1 over RGB, summed over channels).
    """
    terms = point_errors(pred_points, pred_normals, pred_colors, gt_points, gt_normals, gt_colors)
    errors = {"chamfer": terms["to_gt"].mean() + terms["to_pred"].mean()}
    for key in ("normal", "color"):
        if key in terms:
            errors[key] = terms[key].mean()
    return errors


def scale_losses(
    pred_points: torch.Tensor,
    pred_normals: torch.Tensor | None,
    pred_colors: torch.Tensor | None,
    residuals: torch.Tensor,
    gt_points: torch.Tensor,
    gt_normals: torch.Tensor,
    gt_colors: torch.Tensor,
    weights: LossWeights,
) -> dict[str, torch.Tensor]:
    """The loss terms of a batch, each a mean over the batch.

    Args:
        pred_points: B×P×3. pred_normals, pred_colors: B×P×3 or None. residuals: B×P×3.
        gt_points, gt_normals, gt_colors: B×N×3.
    Returns:
        dict ``chamfer`` (m², both directions summed), ``normal`` (L1), ``color`` (L1),
        ``residual`` (mean squared norm), ``total`` (weighted sum).
    """
    frames = [
        frame_errors(
            pred_points[b],
            None if pred_normals is None else pred_normals[b],
            None if pred_colors is None else pred_colors[b],
            gt_points[b],
            gt_normals[b],
            gt_colors[b],
        )
        for b in range(pred_points.shape[0])
    ]
    zero = pred_points.new_zeros(())
    terms = {
        key: torch.stack([f[key] for f in frames]).mean() if key in frames[0] else zero
        for key in ("chamfer", "normal", "color")
    }
    terms["residual"] = residuals.pow(2).sum(-1).mean()
    terms["total"] = (
        weights.chamfer * terms["chamfer"]
        + weights.residual * terms["residual"]
        + weights.normal * terms["normal"]
        + weights.color * terms["color"]
    )
    return terms
