"""Train SCALE and the paper's ablations with equal budgets and write a Table-1-shaped table.

    .venv/bin/python scripts/ablate.py --data DATA --out runs/ablate [--minutes 40 | --epochs 4]
        [--variants full,no_uv,...] [--jobs 2] [--table docs/ablation.md]

Each variant is one run folder under --out, trained from scratch with the settings of the
shipped preset (``cpu``: UV texture colour, normal and colour terms from the first step) and
evaluated on the test split with 3 sampling seeds. The budget is either ``--minutes`` of step
time per variant (cosine learning rate from 3e-4 after a 10 % warm-up, the held-out curve every
``--eval-minutes`` on 40 frames, so the table also says how each gap moves with the budget) or
``--epochs`` (the preset's constant rate). ``--jobs`` variants train side by side, one torch
thread each. Every step resumes: a finished run or evaluation is kept, an interrupted run
continues from its checkpoint.

The table lists Chamfer-L2 (×1e-4 m²), normal difference (×1e-1) and colour L1, each variant's
Chamfer over the full model's, and the same ratio in the paper (Table 1 and the supplementary
Vert-Offset table) for the data set's outfit; with ``--table`` it goes into that markdown file
between ``<!-- ablation-NAME: begin/end -->`` markers (NAME: the data set and budget).
"""

from __future__ import annotations

import argparse
import json
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

from train_shipped import evaluate, run_logged, write_between_markers  # noqa: E402
from train_stretch import training_minutes  # noqa: E402

CLI = [sys.executable, "-m", "scale_render"]
PRESET = "cpu"

VARIANTS: dict[str, dict] = {
    "full": {},
    "no_articulation": {"articulation": False},
    "no_uv": {"use_uv_coords": False},
    "pointnet": {"encoder": "pointnet"},
    "no_normal": {"predict_normals": False},
    "global_pcn": {"encoder": "global"},
    # The paper's Vert-Offset: 16× the patches (a 128² map instead of 32²), one point each, so
    # the same number of points; the texture keeps its 512² (4 texels per patch side).
    "vert_offset": {"vert_offset": True, "uv_res": 128, "color_texels": 4},
    # the same with the decoder normalised per frame: with one point per patch its BatchNorm
    # leans on the statistics of the frame it decodes (scripts/batchnorm_probe.py)
    "vert_offset_frame": {"vert_offset": True, "uv_res": 128, "color_texels": 4, "decoder_norm": "frame"},
    # the official code's UNet width (32 against the cpu preset's 16): is u_k's cost a matter of
    # the encoder's capacity?
    "full_unet32": {"unet_width": 32},
    "no_uv_unet32": {"use_uv_coords": False, "unet_width": 32},
    # patches where the surface is: Anny's own UV map gives the head a third of the patches; the
    # area-balanced atlas (docs/uv_atlas.md) at 64², against the native one at 64², M = 4 each
    # (6,656 and 9,816 points; 8 texels per patch side keep the 512² texture)
    "balanced64": {"atlas": "balanced", "uv_res": 64, "patch_points": 4, "color_texels": 8},
    "native64": {"uv_res": 64, "patch_points": 4, "color_texels": 8},
}
PAPER_ROW = {
    "vert_offset_frame": "vert_offset",
    "full_unet32": "full",
    "no_uv_unet32": "no_uv",
    "balanced64": "full",
    "native64": "full",
}  # the paper's row a variant is compared with
LABELS = {
    "full": "SCALE (full model)",
    "no_articulation": "no articulation (world offsets)",
    "no_uv": "no u_k",
    "pointnet": "PointNet encoder (with u_k)",
    "no_normal": "no normal prediction",
    "global_pcn": "global pose code + PCN-style decoder",
    "vert_offset": "Vert-Offset (K = valid pixels of 128², M = 1)",
    "vert_offset_frame": "Vert-Offset, decoder normalised per frame",
    "full_unet32": "SCALE, UNet width 32",
    "no_uv_unet32": "no u_k, UNet width 32",
    "balanced64": "area-balanced atlas, 64², M = 4",
    "native64": "native atlas, 64², M = 4",
}
# Chamfer-L2 (×1e-4 m²) and normal difference (×1e-1) in the paper: Table 1 rows (SCALE, e, f,
# g, i, c) and the supplementary Vert-Offset table. None: the variant predicts no normals.
PAPER: dict[str, dict[str, tuple[float, float | None]]] = {
    "blazerlong": {
        "full": (1.07, 1.22),
        "no_articulation": (1.92, 1.70),
        "no_uv": (1.08, 1.22),
        "pointnet": (1.46, 1.34),
        "no_normal": (1.08, None),
        "global_pcn": (1.43, 1.59),
        "vert_offset": (1.13, 1.20),
    },
    "shortlong": {
        "full": (0.89, 1.12),
        "no_articulation": (1.43, 1.53),
        "no_uv": (0.89, 1.12),
        "pointnet": (1.03, 1.16),
        "no_normal": (0.99, None),
        "global_pcn": (1.09, 1.40),
        "vert_offset": (0.91, 1.09),
    },
    "skirt": {
        "full": (2.69, 0.94),
        "no_articulation": (2.71, 0.96),
        "no_uv": (2.71, 0.94),
        "pointnet": (2.72, 0.95),
        "no_normal": (2.72, None),
        "global_pcn": (3.07, 1.32),
        "vert_offset": (2.78, 0.97),
    },
}


def settings(name: str, minutes: float | None, epochs: int | None, eval_minutes: float, threads: int = 1) -> dict:
    """The variant's training settings over the ``cpu`` preset."""
    values: dict = {"model": {"color": "texture", **VARIANTS[name]}, "threads": threads, "normal_color_from": 0}
    if minutes:
        values.update(lr=3e-4, lr_schedule="cosine", warmup=0.1, epochs=100000, eval_minutes=eval_minutes)
    if epochs:
        values["epochs"] = epochs
    return values


def run_variant(
    name: str,
    data: Path,
    out: Path,
    minutes: float | None,
    epochs: int | None,
    eval_minutes: float = 10.0,
    threads: int = 1,
) -> dict:
    """Train (or resume, or keep) one variant and evaluate it; returns its result with the steps
    it had."""
    run = out / name
    if not (run / "model.safetensors").exists():
        if (run / "checkpoint.safetensors").exists():
            command = [*CLI, "train", "--resume", "--out", str(run)]
        else:
            config = out / f"{name}.json"
            config.parent.mkdir(parents=True, exist_ok=True)
            config.write_text(json.dumps(settings(name, minutes, epochs, eval_minutes, threads), indent=2))
            command = [*CLI, "train", "--preset", PRESET, "--config", str(config), "--data", str(data)]
            command += ["--out", str(run)]
            command += ["--max-minutes", str(minutes), "--eval-data", str(data)] if minutes else []
        run_logged(run, command)
    _, steps = training_minutes(run)
    return {**evaluate(run, data, run / "eval_test.json"), "steps": steps}


def curve_ratios(out: Path, names: list[str]) -> list[str]:
    """Each variant's held-out Chamfer over the full model's at every evaluation of the
    training curve (same step time, 40 frames, one seed): how each gap moves with the budget."""
    from smplpix.runs import CSVLog

    curves = {
        n: [r for r in CSVLog(out / n / "eval_log.csv").rows() if int(r["step"]) > 1]  # not the untrained start
        for n in names
        if (out / n / "eval_log.csv").exists()
    }
    if "full" not in curves:
        return []
    full = curves.pop("full")
    minutes = [f"{float(r['train_seconds']) / 60:.3g}" for r in full]
    lines = ["| variant | " + " | ".join(f"{m} min" for m in minutes) + " |", "|---" * (len(minutes) + 1) + "|"]
    for name, rows in curves.items():
        cells = [f"{float(r['chamfer_l2_1e4']) / float(f['chamfer_l2_1e4']):.2f}×" for r, f in zip(rows, full)]
        lines.append(f"| {LABELS[name]} | " + " | ".join(cells) + " |")
    return lines


def table(results: dict[str, dict], outfit: str) -> str:
    paper = PAPER.get(outfit, {})
    lines = [
        "| variant | Chamfer-L2 (×1e-4 m²) ↓ | normal diff. (×1e-1) ↓ | colour L1 ↓ | points | steps"
        " | Chamfer ÷ full | paper: Chamfer (÷ full) | paper: normal |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    full = results.get("full", {}).get("chamfer_l2_1e4")
    for name, r in results.items():
        normal = f"{r['normal_diff_1e1']:.3f}" if "normal_diff_1e1" in r else "–"
        color = f"{r['color_l1']:.4f}" if "color_l1" in r else "–"
        ratio = f"{r['chamfer_l2_1e4'] / full:.2f}×" if full else "–"
        paper_cells = "– | –"
        paper_row = paper.get(PAPER_ROW.get(name, name))
        if paper_row:
            chamfer, paper_normal = paper_row
            paper_cells = f"{chamfer:.2f} ({chamfer / paper['full'][0]:.2f}×) | "
            paper_cells += f"{paper_normal:.2f}" if paper_normal is not None else "–"
        lines.append(
            f"| {LABELS[name]} | {r['chamfer_l2_1e4']:.3f} | {normal} | {color} | {r['points_per_frame']}"
            f" | {r['steps']} | {ratio} | {paper_cells} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, type=Path)
    parser.add_argument("--out", required=True, type=Path)
    budget = parser.add_mutually_exclusive_group(required=True)
    budget.add_argument("--minutes", type=float, help="step time per variant (cosine schedule)")
    budget.add_argument("--epochs", type=int, help="epochs per variant (the preset's constant rate)")
    parser.add_argument("--eval-minutes", type=float, default=10.0, help="held-out curve every this many minutes")
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--jobs", type=int, default=1, help="variants trained side by side (one thread each)")
    parser.add_argument("--table", type=Path, help="write the table into this markdown file")
    args = parser.parse_args()
    names = args.variants.split(",")
    for name in names:
        if name not in VARIANTS:
            raise SystemExit(f"--variants: unknown variant '{name}': expected one of {', '.join(VARIANTS)}")
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {
            n: pool.submit(run_variant, n, args.data, args.out, args.minutes, args.epochs, args.eval_minutes)
            for n in names
        }
        results = {n: f.result() for n, f in futures.items()}
    outfit = json.loads((args.data / "meta.json").read_text()).get("outfit", args.data.name)
    budget = f"{args.minutes:g} minutes of step time" if args.minutes else f"{args.epochs} epochs"
    text = f"### {outfit}, {budget} per variant (test split)\n\n{table(results, outfit)}\n"
    ratios = curve_ratios(args.out, names)
    if ratios:
        text += "\nChamfer over the full model's along the training curves (40 held-out frames, one seed):\n\n"
        text += "\n".join(ratios) + "\n"
    print(text, flush=True)
    if args.table:
        tag = f"{args.data.name}-{args.minutes:g}min" if args.minutes else f"{args.data.name}-{args.epochs}ep"
        write_between_markers(args.table, f"ablation-{tag}", text, f"Ablations, {budget}")


if __name__ == "__main__":
    main()
