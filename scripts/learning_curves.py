"""Plot held-out learning curves of SCALE runs (their ``eval_log.csv``) and print their table.

    .venv/bin/pip install matplotlib
    .venv/bin/python scripts/learning_curves.py --runs mlp=/work/runs/curves/mlp texture=/work/runs/curves/texture \
        --out docs/learning_curves.png [--title "blazerlong, cpu preset"] [--log] [--from-minutes 5]

A run records its curve when trained with ``--eval-data DATA`` (``eval_minutes``, ``eval_frames``
in its config): Chamfer-L2, normal difference and colour L1 on evenly spaced held-out frames
against the minutes of step time trained so far. A run with a weight average (``--ema-decay``)
logs both weights: it is drawn twice, the average solid and the trained weights dashed. The
markdown table (first and last row of each run) goes to standard output.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

METRICS = (
    ("chamfer_l2_1e4", "Chamfer-L2 ×1e-4 m²"),
    ("normal_diff_1e1", "normal diff. ×1e-1"),
    ("color_l1", "colour L1"),
)


def read_curve(run: Path) -> list[dict[str, float]]:
    path = run / "eval_log.csv"
    if not path.exists():
        sys.exit(f"learning_curves: {path}: no eval_log.csv (train with --eval-data)")
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items() if v != ""} for row in csv.DictReader(f)]


def split_average(name: str, rows: list[dict[str, float]]) -> dict[str, list[dict[str, float]]]:
    """A run's curves by name: one, or with a weight average's ``raw_*`` columns, the average's
    and the trained weights'."""
    if not any(k.startswith("raw_") for row in rows for k in row):
        return {name: rows}
    average = [{k: v for k, v in row.items() if not k.startswith("raw_")} for row in rows]
    trained = [
        {"step": row["step"], "train_seconds": row["train_seconds"]}
        | {k[len("raw_") :]: v for k, v in row.items() if k.startswith("raw_")}
        for row in rows
    ]
    return {f"{name} (average)": average, f"{name} (trained weights)": trained}


def plot(
    curves: dict[str, list[dict[str, float]]], out: Path, title: str, log: bool = False, from_minutes: float = 0.0
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(5 * len(METRICS), 3.6), constrained_layout=True)
    runs = list(dict.fromkeys(name.split(" (")[0] for name in curves))  # a run's two curves share its colour
    for ax, (key, label) in zip(axes, METRICS):
        for name, rows in curves.items():
            points = [
                (r["train_seconds"] / 60, r[key]) for r in rows if key in r and r["train_seconds"] >= 60 * from_minutes
            ]
            if points:
                style = "--" if name.endswith("(trained weights)") else "-"
                colour = f"C{runs.index(name.split(' (')[0]) % 10}"
                ax.plot(*zip(*points), style, color=colour, marker="o", markersize=3, label=name)
        ax.set_xlabel("training minutes (step time)")
        ax.set_ylabel(label)
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend()
    fig.suptitle(title)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.tmp{out.suffix}")
    fig.savefig(tmp, dpi=110)
    tmp.replace(out)


def table(curves: dict[str, list[dict[str, float]]]) -> str:
    lines = ["| run | minutes | steps | Chamfer ×1e-4 m² | normal ×1e-1 | colour L1 |", "|---|---|---|---|---|---|"]
    for name, rows in curves.items():
        for tag, row in (("start", rows[0]), ("end", rows[-1])):
            cells = [f"{row[k]:.3f}" if k in row else "–" for k, _ in METRICS]
            lines.append(
                f"| {name} ({tag}) | {row['train_seconds'] / 60:.1f} | {int(row['step'])} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", nargs="+", required=True, metavar="NAME=RUN")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--title", default="held-out learning curves")
    parser.add_argument("--log", action="store_true", help="logarithmic y axes (runs from scratch start far above)")
    parser.add_argument("--from-minutes", type=float, default=0.0, help="draw the curves from this training minute on")
    args = parser.parse_args()
    curves = {}
    for item in args.runs:
        name, _, run = item.partition("=")
        curves.update(split_average(name, read_curve(Path(run or name))))
    plot(curves, args.out, args.title, args.log, args.from_minutes)
    print(table(curves))


if __name__ == "__main__":
    main()
