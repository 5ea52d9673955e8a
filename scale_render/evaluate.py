"""``scale-render eval``: SCALE's metrics on held-out sequences, as the paper reports them.

Chamfer-L2 (m², reported ×1e-4), normal difference (L1 between the predicted unit normal and the
nearest ground-truth normal, reported ×1e-1) and colour L1 (mean absolute RGB error per channel,
in [0, 1]) on the points the model generates at its training density (K × M). Each of
``seeds`` rounds draws the M positions inside every patch uniformly at random with its own seed;
the metrics are averaged over the rounds and over the frames. ``adaptive``: the same K × M
points spread over each frame's patches in proportion to their areas (``infer --adaptive``),
instead of M on every patch.
"""

from __future__ import annotations

from pathlib import Path

import torch

from scale_render.model.losses import frame_errors


def frame_metrics(
    pred_points: torch.Tensor,
    pred_normals: torch.Tensor | None,
    pred_colors: torch.Tensor | None,
    gt_points: torch.Tensor,
    gt_normals: torch.Tensor,
    gt_colors: torch.Tensor,
) -> dict[str, float]:
    """Metrics of one frame. pred_*: P×3, gt_*: N×3 (same frame of reference)."""
    errors = frame_errors(pred_points, pred_normals, pred_colors, gt_points, gt_normals, gt_colors)
    out = {"chamfer_l2": float(errors["chamfer"])}
    if "normal" in errors:
        out["normal_diff"] = float(errors["normal"])
    if "color" in errors:
        out["color_l1"] = float(errors["color"]) / 3  # per channel
    return out


def random_patch_grid(points_per_patch: int, seed: int) -> torch.Tensor:
    """M positions p drawn uniformly in [0, 1]² (the same for every patch of a round)."""
    return torch.rand(points_per_patch, 2, generator=torch.Generator().manual_seed(seed))


def evaluate_run(
    run: str | Path,
    data: str | Path,
    split: str = "test",
    seeds: int = 3,
    batch_size: int = 4,
    progress: bool = True,
    device: str = "cpu",
    bf16: bool = False,
    outfit: str | None = None,
    adaptive: bool = False,
) -> dict:
    """Evaluate a trained run on a split. Returns the paper-scaled numbers (and raw means).

    With ``bf16`` the network runs under bfloat16 autocast (the fast inference path). A
    multi-outfit run decodes the frames in ``outfit`` (an outfit or a blend), by default in the
    dataset's own outfit (its meta.json ``outfit``).
    """
    from smplpix.hardware import use_bf16

    bf16 = use_bf16(bf16, device)
    scale_run, frames, weights = load_evaluation(run, data, split, outfit, device, progress)
    result = evaluate_model(scale_run.model, frames, seeds, batch_size, progress, device, bf16, adaptive)
    return {**result, "run": str(run), "split": split, **({"outfit_weights": weights} if weights else {})}


def load_evaluation(
    run: str | Path, data: str | Path, split: str, outfit: str | None = None, device: str = "cpu", progress: bool = True
):
    """A run and a split of ``data`` as the evaluation reads them: (ScaleRun, frames with all of
    each frame's ground-truth points, the outfit weights or None). The data must be of the run's body."""
    from scale_render.body.spec import check_same_body, dataset_body
    from scale_render.data.packed import read_meta
    from scale_render.scale_run import data_outfit_weights, load_scale_run
    from scale_render.train import load_split

    scale_run = load_scale_run(run, device=device)
    meta = read_meta(data)
    check_same_body(dataset_body(meta, data), scale_run.body, data)
    weights = data_outfit_weights(scale_run.outfits, meta, data, outfit)
    frames = load_split(
        data,
        split,
        scale_run.body,
        scale_run.layout,
        scale_run.config.model.frame_mode,
        gt_points=10**9,
        seed=0,
        progress=progress,
        outfit_weights=weights,
    )
    return scale_run, frames, weights


def evaluate_model(
    model,
    frames,
    seeds: int = 3,
    batch_size: int = 4,
    progress: bool = True,
    device: str = "cpu",
    bf16: bool = False,
    adaptive: bool = False,
) -> dict:
    """The metrics of an eval-mode model on loaded frames (``train.FrameTensors``), averaged
    over ``seeds`` rounds of random positions p and over the frames; ``adaptive``: the points
    spread by patch area, frame by frame (:func:`scale_render.infer.area_pairs`)."""
    from scale_render.infer import area_pairs
    from smplpix.runs import progress_bar

    sums: dict[str, float] = {}
    count = 0
    points_per_patch = model.config.patch_points
    total = model.num_patches * points_per_patch
    batch_size = 1 if adaptive else batch_size  # each frame its own spread
    with torch.no_grad():
        for seed in range(seeds):
            grid = None if adaptive else random_patch_grid(points_per_patch, seed).to(device)  # adaptive: pairs
            for start in progress_bar(
                range(0, len(frames), batch_size), desc=f"eval seed {seed}", disable=not progress
            ):
                index = torch.arange(start, min(start + batch_size, len(frames)))
                inputs, gt_p, gt_n, gt_c = frames.batch(index, device)
                with torch.autocast(device.split(":")[0], dtype=torch.bfloat16, enabled=bf16):
                    pairs = area_pairs(model, inputs, total, seed) if adaptive else None
                    out = model(inputs, grid, pairs).flat().float()
                for b in range(index.shape[0]):
                    m = frame_metrics(
                        out.points[b],
                        None if out.normals is None else out.normals[b],
                        None if out.colors is None else out.colors[b],
                        gt_p[b],
                        gt_n[b],
                        gt_c[b],
                    )
                    for k, v in m.items():
                        sums[k] = sums.get(k, 0.0) + v
                    count += 1
    means = {k: v / count for k, v in sums.items()}
    result = {
        "chamfer_l2_1e4": means["chamfer_l2"] * 1e4,
        "frames": len(frames),
        "seeds": seeds,
        "points_per_frame": total,
        "precision": "bf16" if bf16 else "fp32",
        "density": "area" if adaptive else "patch",
    }
    if "normal_diff" in means:
        result["normal_diff_1e1"] = means["normal_diff"] * 10
    if "color_l1" in means:
        result["color_l1"] = means["color_l1"]
    return result
