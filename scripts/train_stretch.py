"""Carry the shipped models (SCALE, then the renderer) one budgeted stretch further; ship what beats them.

    .venv/bin/python scripts/train_stretch.py --work /work --minutes 45 [--outfits blazerlong,shortlong,skirt]
        [--config stretch.json] [--jobs 3] [--renderer-minutes 20 --renderer-512-minutes 15] [--ship]
        [--device cuda]

Training on a 2-core CPU goes on in stretches (a machine may be gone between sessions). For each
outfit this script
1. makes the synthetic data set when ``WORK/data/OUTFIT`` is missing (the command of
   ``docs/scale_models.md``); ``--extra-data DIR...`` adds the training frames of ``DIR/OUTFIT``
   (more motions of the outfit; held-out numbers stay those of ``WORK/data/OUTFIT``);
2. trains ``WORK/stretch/OUTFIT`` warm-started from the shipped model (``train --init-from``)
   for ``--minutes`` of step time, with its held-out curve (``eval_log.csv``); the outfits run
   side by side (``--jobs``, one torch thread each);
3. evaluates it as the docs do (``eval --split test --seeds 3``);
4. with ``--ship``, replaces the shipped model where the new one beats it: lower colour L1 and
   normal difference, and a Chamfer distance no more than 2 % above the old one (the spread of
   the evaluation between seeds). ``training.json`` beside the weights adds up the stretches,
   ``eval_test.json`` is the evaluation of the weights as shipped (float16);
5. with ``--renderer-minutes``, trains the renderer on pairs from the better SCALE model of each outfit (the stretch's or the shipped one),
   warm-started from the shipped renderer: 256² pairs, then (``--renderer-512-minutes``) 512²
   pairs at native density in random 256² crops, so the network also paints 512² natively;
   evaluates the shipped and the new renderer on the same held-out inputs at 256² and 512²
   (``eval-renderer``) and, with ``--ship``, ships the new one where its masked PSNR at 256² is
   higher.

Every step resumes: an existing stretch run is continued (``--resume``) or, when finished, kept.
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

from train_shipped import CLI, OUTFITS, PRESET, copy_run, evaluate, make_data  # noqa: E402

MODELS = REPO / "scale_render" / "assets" / "models"
STRETCH = {
    "model": {"color": "texture"},
    "lr_schedule": "cosine",
    "lr": 1e-4,  # a warm restart at the preset's 3e-4 undoes its first 15-20 minutes (fourth stretch: 1e-4)
    "color_lr": 0.05,  # the texture's rate scaled down with the network's (the preset's 0.1 bumps colour)
    "warmup": 0.05,
    "ema_decay": 0.995,  # the final weights are a moving average: no restart bump (learning_curves.md, section 8)
    "normal_color_from": 0,
    "epochs": 100000,
    "threads": 1,
    "eval_minutes": 5.0,
    "eval_frames": 40,
}
"""The stretch's settings over the ``cpu`` preset (see docs/learning_curves.md for why)."""


def train_command(
    outfit: str, data: Path, run: Path, minutes: float, config: Path, extra: list[Path] | None = None
) -> list[str]:
    """The stretch's command (warm-started from the shipped model); ``extra``: more training
    sets of the outfit (their train/ frames add to ``data``'s, which alone is evaluated)."""
    return [
        *CLI,
        "train",
        "--preset",
        PRESET,
        "--config",
        str(config),
        "--data",
        str(data),
        *(str(d) for d in extra or []),
        "--out",
        str(run),
        "--eval-data",
        str(data),
        "--max-minutes",
        str(minutes),
        "--init-from",
        outfit,
    ]


def resume_command(run: Path) -> list[str]:
    """Continue an interrupted stretch (on its own config.json)."""
    return [*CLI, "train", "--resume", "--out", str(run)]


def training_minutes(run: Path) -> tuple[float, int]:
    from smplpix.runs import CSVLog

    rows = CSVLog(run / "log.csv").rows()
    return sum(float(r["step_seconds"]) for r in rows) / 60, len(rows)


def beats(new: dict, old: dict) -> bool:
    return (
        new["color_l1"] < old["color_l1"]
        and new["normal_diff_1e1"] < old["normal_diff_1e1"]
        and new["chamfer_l2_1e4"] <= 1.02 * old["chamfer_l2_1e4"]
    )


def ship(outfit: str, run: Path, data: Path, command: list[str]) -> None:
    """Copy the run into the package (float16 weights) and add its stretch to ``training.json``;
    ``eval_test.json`` is of the weights as shipped (on ``data``), so ``eval`` on the shipped
    folder gives its numbers (float16 moves them in the third decimal)."""
    from smplpix.runs import atomic_write_text

    target = MODELS / outfit
    history_path = target / "training.json"
    history = (
        json.loads(history_path.read_text())
        if history_path.exists()
        else {"stretches": [{"what": "scripts/train_shipped.py --epochs 4 (the first shipped model)", "epochs": 4}]}
    )
    minutes, steps = training_minutes(run)
    settings = json.loads(Path(command[command.index("--config") + 1]).read_text())
    history["stretches"].append(
        {
            "what": " ".join(command[1:]).replace(str(REPO) + "/", ""),
            "settings": settings,
            "minutes": round(minutes, 1),
            "steps": steps,
        }
    )
    copy_run(run, target, data)
    atomic_write_text(history_path, json.dumps(history, indent=2))


def shipped_result(work: Path, outfit: str) -> dict:
    """The shipped model evaluated on this stretch's data: its own eval_test.json may come from
    another data set (an older generator version), and a model is only compared on the same one."""
    return evaluate(MODELS / outfit, work / "data" / outfit, work / "stretch" / f"{outfit}_shipped_eval.json")


def better_scale_model(work: Path, outfit: str) -> Path:
    """The stretch's SCALE run of an outfit where it beats the shipped model (evaluated), else the shipped one."""
    run = work / "stretch" / outfit
    if (run / "eval_test.json").exists() and beats(
        json.loads((run / "eval_test.json").read_text()), shipped_result(work, outfit)
    ):
        return run
    return MODELS / outfit


RENDERER_EVAL_FRAMES = "12"  # held-out frames per outfit (evenly spread), × 4 held-out views


RENDERER_SETS = (("21", "renderer_data"), ("22", "renderer_data2"))
"""The renderer's dense training sets: seed and folder under WORK (the evaluation's is seed 11)."""


def renderer_datas(args, outfit: str) -> list[Path]:
    """The data sets an outfit's renderer pairs come from, made where missing.

    ``--renderer-data scale`` (default): the SCALE training set ``WORK/data/OUTFIT`` (20,000
    points a frame). ``dense``: two sets of 6 procedural motions × 16 frames with 160,000
    ground-truth points per frame, so the targets are as dense as the evaluation's reference
    (``docs/renderer.md``, "Dense targets": SSIM in the mask +0.05 to +0.09, PSNR in the mask
    flat on SCALE's points, +0.2 to +0.5 dB on ground-truth points).
    """
    if args.renderer_data == "scale":
        return [args.work / "data" / outfit]
    sets = []
    for seed, folder in RENDERER_SETS:
        data = args.work / folder / outfit
        if not (data / "meta.json").exists() or not json.loads((data / "meta.json").read_text()).get("complete"):
            subprocess.run(
                [*CLI, "synth", "--outfit", outfit, "--procedural", "6", "--seed", seed, "--frames-per-seq", "16"]
                + ["--points", "160000", "--out", str(data)],
                cwd=REPO,
                check=True,
            )
        sets.append(data)
    return sets


def renderer_stage(args, outfits: list[str]) -> None:
    """Step 5: the renderer on the shipped SCALE models' pairs (see the module docstring)."""
    from smplpix.runs import atomic_write_text

    work = args.work / "stretch" / "renderer"
    scale_runs, datas = [], []
    for outfit in outfits:
        sets = renderer_datas(args, outfit)
        scale_runs += [str(better_scale_model(args.work, outfit))] * len(sets)  # paired with each set
        datas += [str(data) for data in sets]
    common = [
        "--scale-run",
        *scale_runs,
        "--data",
        *datas,
        "--lr-schedule",
        "cosine",
        # a third of the default 1e-3: warm-started at the full rate, a few steps undid a shipped
        # renderer's training (the GPU script's CPU rehearsal: 16.86 → 15.72 dB in the mask)
        "--lr",
        "3e-4",
        "--epochs",
        "100000",
        "--batch-size",
        "8",
        "--device",
        args.device,
        "--threads",
        str(args.renderer_threads),
    ]
    stages = [
        (
            "r256",
            [
                "--size",
                "256",
                "--views",
                "2",
                "--frame-step",
                str(args.renderer_frame_step),
                "--init-from",
                "shipped",
                "--max-minutes",
                str(args.renderer_minutes),
            ],
        )
    ]
    if args.renderer_512_minutes:
        stages.append(
            (
                "r512",
                [
                    "--size",
                    "512",
                    "--views",
                    "1",
                    "--crop",
                    "256",
                    "--frame-step",  # a 512² pair costs 4× a 256² one to make (the dense sets are smaller)
                    str((2 if args.renderer_data == "dense" else 3) * args.renderer_frame_step),
                    "--init-from",
                    str(work / "r256"),
                    "--max-minutes",
                    str(args.renderer_512_minutes),
                ],
            )
        )
    for name, extra in stages:
        run = work / name
        if (run / "model.safetensors").exists():
            continue
        command = [*CLI, "train-renderer", "--out", str(run), *common, *extra]
        if (run / "checkpoint.safetensors").exists():
            command = [*CLI, "train-renderer", "--out", str(run), "--resume"]
        print(" ".join(command), flush=True)
        subprocess.run(command, cwd=REPO, check=True)
    results = {}
    for name, run in [("shipped", MODELS / "renderer"), *((n, work / n) for n, _ in stages)]:
        for size in ("256", "512"):
            path = work / f"eval_{name}_{size}.json"
            if not path.exists():
                subprocess.run(
                    [
                        *CLI,
                        "eval-renderer",
                        "--run",
                        str(run),
                        "--data",
                        *datas,
                        "--scale-run",
                        *scale_runs,
                        "--max-frames",
                        RENDERER_EVAL_FRAMES,
                        "--size",
                        size,
                        "--json",
                        str(path),
                    ],
                    cwd=REPO,
                    check=True,
                )
            results[f"{name}_{size}"] = json.loads(path.read_text())
    summary = {key: r["methods"]["network"] for key, r in results.items()}
    atomic_write_text(work / "summary.json", json.dumps(summary, indent=2))
    for key, m in summary.items():
        print(
            f"renderer {key}: PSNR in mask {m['psnr_masked']:.2f} dB, SSIM in mask {m['ssim_masked']:.4f}", flush=True
        )
    best = max((n for n, _ in stages), key=lambda n: summary[f"{n}_256"]["psnr_masked"])
    if args.ship and summary[f"{best}_256"]["psnr_masked"] > summary["shipped_256"]["psnr_masked"]:
        target = MODELS / "renderer"
        for name in ("model.safetensors", "model.json", "config.json", "pairs.json"):
            shutil.copy2(work / best / name, target / name)
        shutil.copy2(work / f"eval_{best}_256.json", target / "eval_test.json")
        print(f"shipped renderer {best}", flush=True)


def extra_sets(args, outfit: str) -> list[Path]:
    """The ``--extra-data`` training sets of an outfit (complete ones: a set still being made is refused)."""
    sets = [folder / outfit for folder in args.extra_data if (folder / outfit / "meta.json").exists()]
    for data in sets:
        if not json.loads((data / "meta.json").read_text()).get("complete"):
            sys.exit(f"train_stretch: error: {data}/meta.json: not complete (run its synth command to the end)")
    return sets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default="/work", type=Path, help="data and run folders (not committed)")
    parser.add_argument("--outfits", default=",".join(OUTFITS))
    parser.add_argument("--minutes", type=float, default=45.0, help="step time of this stretch, per outfit")
    parser.add_argument("--config", type=Path, help="JSON settings over the stretch defaults")
    parser.add_argument("--jobs", type=int, default=3, help="outfits trained side by side")
    parser.add_argument("--ship", action="store_true", help="replace the shipped models that the stretch beats")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--renderer-minutes", type=float, default=0.0, help="renderer stage at 256² (0: none)")
    parser.add_argument("--renderer-512-minutes", type=float, default=0.0, help="then at 512² in crops (0: none)")
    parser.add_argument("--renderer-threads", type=int, default=2)
    parser.add_argument(
        "--renderer-frame-step", type=int, default=1, help="pairs from every N-th training frame (3N at 512²)"
    )
    parser.add_argument(
        "--renderer-data",
        choices=("scale", "dense"),
        default="scale",
        help="renderer pairs from the SCALE training sets or from dense sets made for it (160,000 points a frame)",
    )
    parser.add_argument("--skip-scale", action="store_true", help="only the renderer stage")
    parser.add_argument(
        "--extra-data",
        type=Path,
        nargs="*",
        default=[],
        help="folders of more training sets: DIR/OUTFIT, where it exists, adds its train/ frames to the outfit's",
    )
    args = parser.parse_args()
    outfits = args.outfits.split(",")
    if args.skip_scale:
        renderer_stage(args, outfits)
        return
    settings = {**STRETCH, "device": args.device, **(json.loads(args.config.read_text()) if args.config else {})}
    config = args.work / "stretch" / "settings.json"
    config.parent.mkdir(parents=True, exist_ok=True)
    config.write_text(json.dumps(settings, indent=2))
    running = []
    for outfit in outfits:
        data = args.work / "data" / outfit
        if not (data / "meta.json").exists():
            make_data(outfit, args.work)
        run = args.work / "stretch" / outfit
        if (run / "model.safetensors").exists():
            continue
        command = (
            resume_command(run)
            if (run / "checkpoint.safetensors").exists()
            else train_command(outfit, data, run, args.minutes, config, extra_sets(args, outfit))
        )
        print(" ".join(command), flush=True)
        log = open(args.work / "stretch" / f"{outfit}.log", "a")
        running.append(subprocess.Popen(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT))
        if len(running) >= args.jobs:
            running.pop(0).wait()
    for process in running:
        process.wait()
    for outfit in outfits:
        run = args.work / "stretch" / outfit
        new = evaluate(run, args.work / "data" / outfit, run / "eval_test.json")
        old = shipped_result(args.work, outfit)
        minutes, steps = training_minutes(run)
        verdict = beats(new, old)
        print(
            f"{outfit}: {minutes:.1f} min, {steps} steps; Chamfer {old['chamfer_l2_1e4']:.3f} → {new['chamfer_l2_1e4']:.3f}, "
            f"normal {old['normal_diff_1e1']:.3f} → {new['normal_diff_1e1']:.3f}, colour {old['color_l1']:.4f} → "
            f"{new['color_l1']:.4f}: {'beats' if verdict else 'does not beat'} the shipped model",
            flush=True,
        )
        if args.ship and verdict:
            command = train_command(
                outfit, args.work / "data" / outfit, run, args.minutes, config, extra_sets(args, outfit)
            )
            ship(outfit, run, args.work / "data" / outfit, command)
            print(f"shipped {MODELS / outfit}", flush=True)
    if args.renderer_minutes:
        renderer_stage(args, outfits)


if __name__ == "__main__":
    main()
