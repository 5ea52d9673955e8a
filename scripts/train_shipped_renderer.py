"""Make the shipped neural renderer, compare it with an SMPLpix-size network, write docs/renderer.md.

    .venv/bin/python scripts/train_shipped_renderer.py [--work /work/renderer] [--data-root /work/data]
        [--epochs 3] [--threads 1]

1. ``train-renderer`` on pairs from the shipped SCALE models of every built-in outfit (their
   train splits, 2 random views per frame, 256²), our default network;
2. the same pairs, an SMPLpix-size network (8.6 M parameters, no pull-push input) trained for
   the same wall-clock time as 1 took;
3. ``eval-renderer`` of both on the held-out sequences from the four held-out diagonal views,
   with the three baselines; a picture strip;
4. copies run 1 into ``scale_render/assets/models/renderer/`` and writes the tables.

Every step resumes (finished runs and evaluations are kept).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUTFITS = ("blazerlong", "shortlong", "skirt")
CLI = str(REPO / ".venv" / "bin" / "scale-render")


def train(out: Path, scale_runs: list[str], datas: list[str], extra: list[str]) -> None:
    if (out / "model.safetensors").exists():
        return
    resume = ["--resume"] if (out / "checkpoint.safetensors").exists() else []
    command = [
        CLI,
        "train-renderer",
        "--scale-run",
        *scale_runs,
        "--data",
        *datas,
        "--out",
        str(out),
        "--size",
        "256",
        "--views",
        "2",
        *extra,
        *resume,
    ]
    print(" ".join(command), flush=True)
    subprocess.run(command, cwd=REPO, check=True)


EVAL_FRAMES = 20
"""Held-out frames per outfit in the evaluation (evenly spread over the test split)."""


def evaluate(run: Path, strip: Path | None = None, bf16: bool = False) -> dict:
    result_path = run / "eval_test.json"
    if not result_path.exists():
        command = [
            CLI,
            "eval-renderer",
            "--run",
            str(run),
            "--json",
            str(result_path),
            "--max-frames",
            str(EVAL_FRAMES),
        ]
        if strip:
            command += ["--strip", str(strip)]
        if bf16:
            command += ["--bf16"]
        subprocess.run(command, cwd=REPO, check=True)
    return json.loads(result_path.read_text())


def training_minutes(run: Path) -> float:
    from smplpix.runs import CSVLog

    return sum(float(r["step_seconds"]) for r in CSVLog(run / "log.csv").rows()) / 60


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default="/work/renderer")
    parser.add_argument("--data-root", default="/work/data")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--docs-only", action="store_true", help="rewrite docs/renderer.md from finished runs")
    args = parser.parse_args()
    if args.docs_only:
        work = Path(args.work)
        result = json.loads((work / "ours" / "eval_test.json").read_text())
        reference = json.loads((work / "smplpix_size" / "eval_test.json").read_text())
        write_docs(work, result, reference, training_minutes(work / "ours"), args.epochs)
        return
    sys.path.insert(0, str(REPO))
    from scale_render.neural import renderer_table

    work = Path(args.work)
    scale_runs = [f"scale_render/assets/models/{o}" for o in OUTFITS]
    datas = [f"{args.data_root}/{o}" for o in OUTFITS]
    common = ["--epochs", str(args.epochs), "--batch-size", "8", "--threads", str(args.threads)]
    ours = work / "ours"
    train(ours, scale_runs, datas, common)
    minutes = training_minutes(ours)
    smplpix = work / "smplpix_size"
    if not (smplpix / "pairs_train.safetensors").exists():  # the same pairs, without a second copy
        smplpix.mkdir(parents=True, exist_ok=True)
        os.link(ours / "pairs_train.safetensors", smplpix / "pairs_train.safetensors")
        shutil.copy2(ours / "pairs.json", smplpix / "pairs.json")
    budget = work / "smplpix_budget.json"
    budget.write_text(json.dumps({"max_minutes": round(minutes, 2), "epochs": 1000}))
    train(
        smplpix,
        scale_runs,
        datas,
        ["--smplpix-size", "--config", str(budget), "--batch-size", "8", "--threads", str(args.threads)],
    )
    docs = REPO / "docs"
    result = evaluate(ours, docs / "renderer_strip.png", bf16=True)
    reference = evaluate(smplpix)
    target = REPO / "scale_render" / "assets" / "models" / "renderer"
    target.mkdir(parents=True, exist_ok=True)
    for name in ("model.safetensors", "model.json", "config.json", "pairs.json", "eval_test.json"):
        shutil.copy2(ours / name, target / name)
    reference_row = reference["methods"]["network"]
    table = renderer_table(result) + (
        f"\n| SMPLpix-size network, same pairs and {minutes:.0f} min | {reference_row['psnr']:.2f} | "
        f"{reference_row['ssim']:.4f} | {reference_row['psnr_masked']:.2f} | {reference_row['ssim_masked']:.4f} |"
    )
    (work / "table.md").write_text(table + "\n")
    print(table)
    write_docs(work, result, reference, minutes, args.epochs)


def write_docs(work: Path, result: dict, reference: dict, minutes: float, epochs: int) -> None:
    from scale_render.neural import renderer_table
    from smplpix.runs import CSVLog

    ours_log = CSVLog(work / "ours" / "log.csv").rows()
    ref_log = CSVLog(work / "smplpix_size" / "log.csv").rows()
    m, bf = result["methods"]["network"], result["methods"].get("network_bf16")
    r = reference["methods"]["network"]
    losses = Path(work).parent / "losses" / "table.md"
    loss_text = losses.read_text() if losses.exists() else "(not measured)\n"
    bf16_line = (
        f"bfloat16 autocast changes the network's PSNR by {bf['psnr'] - m['psnr']:+.3f} dB "
        f"(SSIM {bf['ssim'] - m['ssim']:+.4f})."
        if bf
        else ""
    )
    text = f"""# The neural renderer

The shipped renderer (`scale_render/assets/models/renderer/`) was made by

    .venv/bin/python scripts/train_shipped_renderer.py --work {work} --data-root /work/data --epochs {epochs} --threads 1

which runs `scale-render train-renderer --scale-run scale_render/assets/models/{{blazerlong,shortlong,skirt}}
--data DATA/{{blazerlong,shortlong,skirt}} --size 256 --views 2 --epochs {epochs} --batch-size 8` on the
synthetic sets of `docs/scale_models.md` (their train splits: 1,320 frames, 2,640 pairs from random
cameras outside the held-out ±15° bands around the diagonals), then evaluates with
`scale-render eval-renderer --run RUN --max-frames {EVAL_FRAMES} --bf16` on held-out sequences seen from
the four held-out diagonal azimuths ({result["frames"]} frames, {result["images"]} images at {result["size"]}²).
Training took {len(ours_log)} steps and {minutes:.0f} minutes of step time (one thread, beside other jobs).

## Held-out evaluation

{renderer_table(result)}
| SMPLpix-size network (8.6 M parameters, no pull-push input), same pairs, same {minutes:.0f} min ({len(ref_log)} steps) | {r["psnr"]:.2f} | {r["ssim"]:.4f} | {r["psnr_masked"]:.2f} | {r["ssim_masked"]:.4f} |

{bf16_line} The body mask is the ground truth's coverage. Baselines: SCALE's points at one pixel
each (the network's input), the same points splatted {3 * result["size"] // 256} px wide, and pull-push
hole filling of the one-pixel splat (`smplpix.fill.pull_push`).

Picture strip (rows: the first held-out frame of each outfit — blazerlong, shortlong, skirt — from two
held-out views; columns: input splat, pull-push, network,
ground truth):

![renderer strip](renderer_strip.png)

## Losses

No pretrained network can be downloaded, so the perceptual term is VGG-free. The candidates were
compared by measurement: the default network trained with each loss on the same 400 pairs for the
same 100 steps (`.venv/bin/python scripts/compare_renderer_losses.py --pairs-run {work}/ours
--out /work/losses --pairs 400 --epochs 2 --eval-frames 5`), evaluated like the table above on 5
held-out frames per outfit:

{loss_text}
This run does not decide between them: after 100 steps none of the three networks has left the
early phase (about 12 dB, below every baseline; the shipped network needed several hundred steps
to pass them), and their order differs between the whole-image and the in-mask numbers. The
default stays L1 + MS-SSIM + gradient, the loss the shipped network was trained with; a
comparison at the shipped budget (660 steps each) is still to be run.

MS-SSIM is our own separable implementation (`smplpix.losses.ms_ssim`): kornia's `MS_SSIMLoss`
took 14.9 s for forward + backward of four 256² images here, ours 0.3–0.7 s.

## Architecture

`smplpix.unet.RendererUNet` with `RendererConfig()` defaults: input RGB + normalised depth + mask +
the pull-push-filled RGB (8 channels), folded 2×2 into 32 channels at half resolution
(`pixel_unshuffle`), a 4-level UNet (16 → 128 channels, [conv 3×3, BN, ReLU] × 2 per level,
bilinear up-sampling), `pixel_shuffle` back to full resolution, sigmoid. 0.54 M parameters,
6.8 GFLOP at 512². `render` runs it at its training size (256²) and upsamples larger frames: a
CNN's receptive field is fixed in pixels, so at 512² it left the (twice as large) holes open.
Speed: `docs/bench.md`.
"""
    (REPO / "docs" / "renderer.md").write_text(text)


if __name__ == "__main__":
    main()
