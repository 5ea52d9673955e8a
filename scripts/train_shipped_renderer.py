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
    command = [CLI, "train-renderer", "--scale-run", *scale_runs, "--data", *datas, "--out", str(out),
               "--size", "256", "--views", "2", *extra, *resume]
    print(" ".join(command), flush=True)
    subprocess.run(command, cwd=REPO, check=True)


def evaluate(run: Path, strip: Path | None = None, bf16: bool = False) -> dict:
    result_path = run / "eval_test.json"
    if not result_path.exists():
        command = [CLI, "eval-renderer", "--run", str(run), "--json", str(result_path)]
        if strip:
            command += ["--strip", str(strip)]
        if bf16:
            command += ["--bf16"]
        subprocess.run(command, cwd=REPO, check=True)
    return json.loads(result_path.read_text())


def training_minutes(run: Path) -> float:
    import csv

    with open(run / "log.csv", newline="") as f:
        return sum(float(r["step_seconds"]) for r in csv.DictReader(f)) / 60


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default="/work/renderer")
    parser.add_argument("--data-root", default="/work/data")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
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
    train(smplpix, scale_runs, datas, ["--smplpix-size", "--config", str(budget), "--batch-size", "8",
                                       "--threads", str(args.threads)])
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
        f"{reference_row['ssim']:.4f} | {reference_row['psnr_masked']:.2f} | {reference_row['ssim_masked']:.4f} |")
    (work / "table.md").write_text(table + "\n")
    print(table)


if __name__ == "__main__":
    main()
