"""Train SCALE and the paper's ablations with equal budgets and write a Table-1-shaped table.

    .venv/bin/python scripts/ablate.py --data DATA --out runs/ablate [--preset cpu] [--epochs E]
        [--variants full,no_articulation,...] [--table docs/ablation.md] [--threads N]

Each variant is one run folder under --out (resumable: a finished variant is not retrained, an
interrupted one continues from its checkpoint), evaluated on the test split with 3 sampling
seeds. The table lists Chamfer-L2 (×1e-4 m²), normal difference (×1e-1) and colour L1.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

VARIANTS: dict[str, dict] = {
    "full": {},
    "no_articulation": {"articulation": False},
    "no_uv": {"use_uv_coords": False},
    "pointnet": {"encoder": "pointnet"},
    "no_normal": {"predict_normals": False},
    "global_pcn": {"encoder": "global"},
    "vert_offset": {"vert_offset": True, "uv_res": 64},
}
LABELS = {
    "full": "SCALE (full model)",
    "no_articulation": "no articulation (world offsets)",
    "no_uv": "no u_k",
    "pointnet": "PointNet encoder",
    "no_normal": "no normal prediction",
    "global_pcn": "global pose code + PCN-style decoder",
    "vert_offset": "Vert-Offset (K = valid pixels of 64², M = 1)",
}


def run_variant(name: str, data: str, out: Path, preset: str, epochs: int | None, extra: dict | None = None) -> dict:
    from scale_render.config import make_config
    from scale_render.evaluate import evaluate_run
    from scale_render.train import train

    run = out / name
    overrides = {**(extra or {}), "data": data, "out": str(run), "model": dict(VARIANTS[name])}
    if epochs:
        overrides["epochs"] = epochs
    config = make_config(preset, overrides)
    if not (run / "model.safetensors").exists():
        train(config, resume=(run / "checkpoint.safetensors").exists())
    result_path = run / "eval_test.json"
    if not result_path.exists():
        result = evaluate_run(run, data, "test", seeds=3)
        result_path.write_text(json.dumps(result, indent=2))
    return json.loads(result_path.read_text())


def table(results: dict[str, dict], title: str) -> str:
    lines = [
        f"### {title}",
        "",
        "| variant | Chamfer-L2 (×1e-4 m²) ↓ | normal diff. (×1e-1) ↓ | colour L1 ↓ | points |",
        "|---|---|---|---|---|",
    ]
    for name, r in results.items():
        normal = f"{r['normal_diff_1e1']:.3f}" if "normal_diff_1e1" in r else "–"
        color = f"{r['color_l1']:.4f}" if "color_l1" in r else "–"
        lines.append(f"| {LABELS[name]} | {r['chamfer_l2_1e4']:.3f} | {normal} | {color} | {r['points_per_frame']} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--preset", default="cpu")
    parser.add_argument("--epochs", type=int)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    parser.add_argument("--table", help="write the markdown table here")
    parser.add_argument("--threads", type=int, default=0, help="torch threads per run (0 = all cores)")
    args = parser.parse_args()
    results = {}
    for name in args.variants.split(","):
        if name not in VARIANTS:
            raise SystemExit(f"unknown variant '{name}': expected one of {', '.join(VARIANTS)}")
        results[name] = run_variant(
            name, args.data, Path(args.out), args.preset, args.epochs, {"threads": args.threads}
        )
        print(table(results, f"{Path(args.data).name} (test split)"), flush=True)
    if args.table:
        Path(args.table).write_text(table(results, f"{Path(args.data).name} (test split)") + "\n")


if __name__ == "__main__":
    main()
