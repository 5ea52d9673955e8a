"""Compare VGG-free renderer losses by measurement: same pairs, network, steps and seed per loss.

    .venv/bin/python scripts/compare_renderer_losses.py --pairs-run /work/renderer/ours --out /work/losses
        [--pairs 600] [--epochs 2] [--threads 1]

Takes the first ``--pairs`` training pairs of a renderer run, trains the default network with
each loss below, evaluates each with ``eval-renderer`` on the run's held-out frames (subsampled)
and prints a markdown table (PSNR/SSIM, whole image and body mask).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LOSSES = {
    "L1": {"l1": 1.0, "ms_ssim": 0.0, "gradient": 0.0, "laplacian": 0.0},
    "L1 + MS-SSIM + gradient (default)": {"l1": 1.0, "ms_ssim": 0.5, "gradient": 0.5, "laplacian": 0.0},
    "L1 + Laplacian pyramid": {"l1": 1.0, "ms_ssim": 0.0, "gradient": 0.0, "laplacian": 1.0},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs-run", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--pairs", type=int, default=600)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--eval-frames", type=int, default=12)
    args = parser.parse_args()
    sys.path.insert(0, str(REPO))
    from scale_render.neural import evaluate_renderer
    from smplpix.config import renderer_config_from_dict
    from smplpix.pairs import FIELDS, ImagePairs
    from smplpix.train import train_renderer

    source = Path(args.pairs_run)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    subset = out / "pairs_subset.safetensors"
    if not subset.exists():
        pairs = ImagePairs.load(source / "pairs_train.safetensors")
        step = max(1, len(pairs) // args.pairs)
        ImagePairs(*(getattr(pairs, f)[::step][: args.pairs] for f in FIELDS)).save(subset)
    rows = ["| loss | PSNR ↑ | SSIM ↑ | PSNR in mask ↑ | SSIM in mask ↑ |", "|---|---|---|---|---|"]
    for name, weights in LOSSES.items():
        run = out / name.split(" (")[0].replace(" + ", "_").replace(" ", "_").lower()
        if not (run / "model.safetensors").exists():
            config = renderer_config_from_dict(
                {
                    "pairs": str(subset),
                    "out": str(run),
                    "loss": weights,
                    "epochs": args.epochs,
                    "batch_size": 8,
                    "threads": args.threads,
                }
            )
            train_renderer(config, resume=(run / "checkpoint.safetensors").exists())
        shutil.copy2(source / "pairs.json", run / "pairs.json")
        result_path = run / "eval_test.json"
        if not result_path.exists():
            result = evaluate_renderer(run, max_frames=args.eval_frames)
            result_path.write_text(json.dumps(result, indent=2))
        m = json.loads(result_path.read_text())["methods"]["network"]
        rows.append(f"| {name} | {m['psnr']:.2f} | {m['ssim']:.4f} | {m['psnr_masked']:.2f} | {m['ssim_masked']:.4f} |")
        print("\n".join(rows), flush=True)
    (out / "table.md").write_text("\n".join(rows) + "\n")


if __name__ == "__main__":
    main()
