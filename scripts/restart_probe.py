"""What a warm restart does to a shipped SCALE model in its first steps (docs/learning_curves.md, section 9).

    .venv/bin/python scripts/restart_probe.py --model skirt --data /work/data2/skirt --lr 2e-4 [--prime 20] [--steps 60]

From the shipped model, ``--steps`` training steps with a fresh Adam (the learning rate rising
linearly over the first fifth of them to ``--lr``; the colour texture's rate scaled by the same
factor), evaluated on 40 held-out frames half-way and at the end. With ``--prime N``, N steps at
a rate of zero come first: Adam's moments fill up before anything moves, as if its state had
been shipped beside the weights. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import torch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="shipped model (or SCALE run folder)")
    parser.add_argument("--data", required=True, help="its packed dataset")
    parser.add_argument("--lr", type=float, required=True, help="peak learning rate of the decoder")
    parser.add_argument("--prime", type=int, default=0, help="steps at a rate of zero first")
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    from scale_render.evaluate import evaluate_model
    from scale_render.scale_run import load_scale_run
    from scale_render.train import batch_losses, load_split, make_optimizer

    torch.set_num_threads(args.threads)
    run = load_scale_run(args.model)
    config, model = run.config, run.model
    mode = config.model.frame_mode
    held_out = load_split(args.data, "test", run.body, run.layout, mode, 10**9, 0, progress=False, max_frames=40)
    frames = load_split(args.data, "train", run.body, run.layout, mode, config.gt_points, 0, progress=False)

    def evaluate() -> list[float]:
        model.eval()
        result = evaluate_model(model, held_out, seeds=1, progress=False)
        model.train()
        return [round(result[k], 4) for k in ("chamfer_l2_1e4", "normal_diff_1e1", "color_l1")]

    optimizer = make_optimizer(model, config)
    base = [group["lr"] for group in optimizer.param_groups]
    order = torch.Generator().manual_seed(7)
    warmup = max(1, args.steps // 5)
    started, evaluations = time.time(), [(0, evaluate())]
    model.train()
    for step in range(args.prime + args.steps):
        moving = step - args.prime + 1  # steps that move the weights, so far
        factor = 0.0 if moving < 1 else min(1.0, moving / warmup) * args.lr / config.lr
        for group, lr in zip(optimizer.param_groups, base):
            group["lr"] = lr * factor
        indices = torch.randperm(len(frames), generator=order)[: config.batch_size]
        total, _ = batch_losses(model, frames, indices, config, epoch=10**6, step=step)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        if moving in (args.steps // 2, args.steps):
            evaluations.append((moving, evaluate()))
    print(
        json.dumps(
            {
                "model": args.model,
                "lr": args.lr,
                "prime": args.prime,
                "steps": args.steps,
                "held_out (step, [chamfer 1e-4, normal 1e-1, colour])": evaluations,
                "seconds": round(time.time() - started),
            }
        )
    )


if __name__ == "__main__":
    main()
