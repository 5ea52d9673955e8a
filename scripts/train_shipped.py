"""Make the shipped SCALE models: data, training with equal budgets, evaluation, the docs table.

    .venv/bin/python scripts/train_shipped.py [--work /work/shipped] [--outfits blazerlong,shortlong,skirt]

For each built-in outfit it generates the synthetic set (``scale-render synth``, the command is
printed and stored), trains the full model and the two ablations the shipped table compares
against (no articulation; global pose code + PCN-style decoder) with the same preset and
epochs, evaluates them on the held-out sequences with 3 sampling seeds, copies the full model
into ``scale_render/assets/models/<outfit>/`` and writes its table into ``docs/scale_models.md``
(between the ``first-models`` markers; the rest of that page is left as it is). Every stage
resumes: finished data, runs and evaluations are kept, an interrupted run continues from its
checkpoint.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))


OUTFITS = ("blazerlong", "shortlong", "skirt")
COMPARED = ("full", "no_articulation", "global_pcn")
MOTIONS = ("scale_render/assets/motion/131_01.bvh", "scale_render/assets/motion/02_04.bvh")
SYNTH_ARGS = ("--procedural", "6", "--frames-per-seq", "40", "--points", "20000")
PRESET = "cpu"
CLI = [sys.executable, "-m", "scale_render"]  # this checkout's package (cwd=REPO), whatever the venv points at


def synth_command(outfit: str, data: Path) -> list[str]:
    return [
        str(REPO / ".venv/bin/scale-render"),
        "synth",
        "--outfit",
        outfit,
        "--motion",
        *MOTIONS,
        *SYNTH_ARGS,
        "--out",
        str(data),
    ]


def make_data(outfit: str, work: Path) -> Path:
    data = work / "data" / outfit
    subprocess.run(synth_command(outfit, data), cwd=REPO, check=True)
    return data


def ship(outfit: str, run: Path, data: Path) -> Path:
    """Copy a finished run into the package assets as outfit ``outfit`` (:func:`copy_run`)."""
    target = REPO / "scale_render" / "assets" / "models" / outfit
    target.mkdir(parents=True, exist_ok=True)
    copy_run(run, target, data)
    return target


def copy_run(run: Path, target: Path, data: Path) -> None:
    """A finished run's weights (as float16: half the size; loading casts them back) and config
    into ``target``, and as its ``eval_test.json`` the evaluation of those float16 weights on
    ``data`` (float16 moves the numbers in the third decimal), so ``eval`` on ``target`` gives them."""
    from safetensors.torch import load_file, save_file

    from smplpix.runs import atomic_write, atomic_write_text

    tensors = {
        k: v.half() if v.is_floating_point() else v for k, v in load_file(str(run / "model.safetensors")).items()
    }
    atomic_write(
        target / "model.safetensors", lambda tmp: save_file(tensors, str(tmp), metadata={"format": "scale-render"})
    )
    for name in ("model.json", "config.json"):
        shutil.copy2(run / name, target / name)
    # kept in the run, so a run trained again in its place is evaluated again
    as_shipped = evaluate(target, data, run / "eval_as_shipped.json")
    atomic_write_text(target / "eval_test.json", json.dumps(as_shipped, indent=2))


def evaluate(run: Path, data: Path, result_path: Path, outfit: str | None = None) -> dict:
    """``eval --split test --seeds 3`` of a run on a data set (a multi-outfit run: in ``outfit``),
    kept in ``result_path``."""
    if not result_path.exists():
        run = run.relative_to(REPO) if run.is_relative_to(REPO) else run  # recorded as the repository names it
        command = [*CLI, "eval", "--run", str(run), "--data", str(data), "--split", "test", "--seeds", "3"]
        command += ["--outfit", outfit] if outfit else []
        subprocess.run([*command, "--json", str(result_path)], cwd=REPO, check=True)
    return json.loads(result_path.read_text())


def table(results: dict[str, dict[str, dict]], epochs: int) -> str:
    from ablate import LABELS  # ablate imports this module's helpers

    lines = [
        "| outfit | variant | Chamfer-L2 (×1e-4 m²) ↓ | normal diff. (×1e-1) ↓ | colour L1 ↓ | full model's Chamfer gain |",
        "|---|---|---|---|---|---|",
    ]
    for outfit, variants in results.items():
        full = variants["full"]["chamfer_l2_1e4"]
        for name, r in variants.items():
            gain = "–" if name == "full" else f"{100 * (1 - full / r['chamfer_l2_1e4']):+.1f} %"
            normal = f"{r['normal_diff_1e1']:.3f}" if "normal_diff_1e1" in r else "–"
            lines.append(
                f"| {outfit} | {LABELS[name]} | {r['chamfer_l2_1e4']:.3f} | {normal} | {r['color_l1']:.4f} | {gain} |"
            )
    frames = {o: v["full"]["frames"] for o, v in results.items()}
    return (
        "\n".join(lines)
        + f"\n\nTest frames per outfit: {frames}; preset `{PRESET}`, {epochs} epochs per variant, 3 sampling seeds.\n"
    )


DOC = REPO / "docs" / "scale_models.md"


def run_logged(run: Path, command: list[str]) -> None:
    """Run the command that makes ``run`` (from the repository), its output appended to
    ``RUN.log`` beside the run folder; the command itself is printed."""
    import subprocess

    run.parent.mkdir(parents=True, exist_ok=True)
    print(" ".join(command).replace(str(REPO) + "/", ""), flush=True)
    with open(run.parent / f"{run.name}.log", "a") as out:
        subprocess.run(command, cwd=REPO, check=True, stdout=out, stderr=subprocess.STDOUT)


def write_between_markers(doc_path: Path, name: str, text: str, heading: str, level: str = "##") -> None:
    """Put ``text`` between the ``<!-- NAME: begin -->`` and ``<!-- NAME: end -->`` markers of a
    markdown file (a new section titled ``heading`` at the end when they are missing), atomically."""
    from smplpix.runs import atomic_write_text

    begin, end = f"<!-- {name}: begin -->", f"<!-- {name}: end -->"
    doc = Path(doc_path).read_text() if Path(doc_path).exists() else ""
    if begin in doc and end in doc:
        doc = doc[: doc.index(begin) + len(begin)] + "\n" + text + doc[doc.index(end) :]
    else:
        doc = doc.rstrip("\n") + f"\n\n{level} {heading}\n\n{begin}\n{text}{end}\n"
    atomic_write_text(Path(doc_path), doc.lstrip("\n"))


def write_docs(results: dict[str, dict[str, dict]], epochs: int, work: Path) -> None:
    """The table, its commands and how to read it, between the ``first-models`` markers of
    ``docs/scale_models.md`` (appended in a section of its own when they are missing)."""
    from smplpix.runs import atomic_write_text

    commands = "\n".join(
        "    " + " ".join(synth_command(o, Path(f"{work}/data/{o}"))[1:]).replace(str(REPO) + "/", "") for o in results
    )
    text = f"""{table(results, epochs)}
Made by `.venv/bin/python scripts/train_shipped.py --work {work} --epochs {epochs}`: per outfit,
the data command (`.venv/bin/scale-render` + the line below), the full model and two ablations
with the same preset and budget, each evaluated on the held-out sequences (`scale-render eval
--run RUN --data DATA --split test --seeds 3`):

{commands}

The gain column is how much lower the full model's Chamfer distance is than the variant's.
These are small CPU models trained for minutes on short synthetic sets (see `docs/synth.md`),
not the paper's 800-epoch runs; the comparison is between equal budgets.
"""
    if not DOC.exists():
        atomic_write_text(DOC, "# Shipped SCALE models\n")
    write_between_markers(DOC, "first-models", text, "The first models and their ablations")


def main() -> None:
    from ablate import run_variant  # ablate imports this module's helpers

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default="/work/shipped", help="data and run folders (not committed)")
    parser.add_argument("--outfits", default=",".join(OUTFITS))
    parser.add_argument("--epochs", type=int, default=4)
    parser.add_argument("--threads", type=int, default=0, help="torch threads per run (0 = all cores)")
    args = parser.parse_args()
    work = Path(args.work)
    outfits = args.outfits.split(",")
    results: dict[str, dict[str, dict]] = {o: {} for o in outfits}
    # the full models first (the renderer trains on them), then the comparisons
    for variants in (COMPARED[:1], COMPARED[1:]):
        for outfit in outfits:
            data = make_data(outfit, work)
            for variant in variants:
                results[outfit][variant] = run_variant(
                    variant, data, work / "runs" / outfit, None, args.epochs, threads=args.threads
                )
                print(json.dumps({outfit: {variant: results[outfit][variant]}}), flush=True)
            if variants[0] == "full":
                print("shipped", ship(outfit, work / "runs" / outfit / "full", data), flush=True)
            else:
                write_docs(results, args.epochs, work)
    print(table(results, args.epochs))


if __name__ == "__main__":
    main()
