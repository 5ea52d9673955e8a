"""Does a SCALE run's held-out error depend on its BatchNorm statistics? Three ways to normalise, one table.

    .venv/bin/python scripts/batchnorm_probe.py --run RUN --data DATA [--frames 20] [--batch 4]

On ``--frames`` evenly spaced held-out frames (one sampling seed), the Chamfer-L2 (×1e-4 m²) and
normal difference of the run
1. as evaluated (``eval`` mode: the running statistics training left);
2. with precise statistics: the running statistics recomputed as the plain mean over one pass
   of the training split (Wu and Johnson, "Rethinking BatchNorm", 2021);
3. on batch statistics (``train`` mode, no gradient) in the UNet only, in the decoder (its
   BatchNorm over all points) only, and everywhere: each batch of ``--batch`` held-out frames
   normalised by its own statistics, which is how the network saw every training step.

A network that scores well only in 3 relies on the statistics of the batch it is in, which no
single frame at inference has (``docs/ablation.md``: Vert-Offset at a 128² map).
"""

from __future__ import annotations

import argparse

import torch


def precise_statistics(model, frames, batch_size: int = 8) -> None:
    """Recompute every BatchNorm's running statistics as the mean over one pass of ``frames``."""
    from scale_render.evaluate import random_patch_grid

    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for norm in norms:
        norm.reset_running_stats()
        norm.momentum = None  # a cumulative mean instead of an exponential one
    model.train()
    order = torch.randperm(len(frames), generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        for start in range(0, len(frames), batch_size):
            inputs, *_ = frames.batch(order[start : start + batch_size], "cpu")
            model(inputs, random_patch_grid(model.config.patch_points, start))
    model.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--data", required=True)
    parser.add_argument("--frames", type=int, default=20, help="held-out frames, evenly spaced")
    parser.add_argument("--batch", type=int, default=4, help="frames per batch of the batch-statistics row")
    args = parser.parse_args()
    from scale_render.evaluate import evaluate_model
    from scale_render.scale_run import load_scale_run
    from scale_render.train import load_split

    scale_run = load_scale_run(args.run)
    model = scale_run.model

    def split(name: str, gt_points: int, max_frames: int | None = None):
        mode = scale_run.config.model.frame_mode
        return load_split(args.data, name, scale_run.body, scale_run.layout, mode, gt_points, 0, False, max_frames)

    held_out = split("test", 10**9, args.frames)
    trained = {k: v.clone() for k, v in model.state_dict().items()}

    def scores() -> str:
        result = evaluate_model(model, held_out, 1, args.batch, progress=False)
        return f"{result['chamfer_l2_1e4']:.3f} | {result.get('normal_diff_1e1', float('nan')):.3f}"

    rows = [("as evaluated (running statistics)", scores())]
    for part in ("encoder", "decoder", "model"):  # which BatchNorms take the batch's statistics
        model.load_state_dict(trained)  # train mode moves the running statistics: each row starts from the run's
        model.eval()
        (model if part == "model" else getattr(model, part)).train()
        with torch.no_grad():
            where = "everywhere" if part == "model" else f"in the {part} only"
            rows.append((f"batch statistics {where} ({args.batch} held-out frames a batch)", scores()))
    precise_statistics(model, split("train", 16))
    rows.append(("precise statistics (one pass of the training split)", scores()))
    print(f"{args.run} on {len(held_out)} held-out frames of {args.data}\n")
    print("| normalisation | Chamfer-L2 (×1e-4 m²) | normal diff. (×1e-1) |\n|---|---|---|")
    print("\n".join(f"| {name} | {cells} |" for name, cells in rows))


if __name__ == "__main__":
    main()
