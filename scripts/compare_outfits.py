"""One SCALE model for several outfits against one model per outfit, and a new outfit fitted from a few scans.

    .venv/bin/python scripts/compare_outfits.py --work W --minutes M [--fit-minutes F] [--scans 5,20,100]
        [--held-out skirt] [--jobs 3] [--device cpu] [--doc]

``W/data/OUTFIT`` holds the three built-in data sets (``scripts/train_stretch.py`` makes them).
Everything trains from scratch with the shipped models' stretch settings (``cpu`` preset, UV
texture, cosine rate after a 10 % warm-up), so the two sides of each comparison differ only in
what is compared:

1. **Equal total budget**: one multi-outfit model on the three data sets for ``M`` minutes of
   step time against the three single-outfit models for ``M / 3`` minutes each; and the
   outfit code, a vector per outfit against a UV map per outfit (``uvmap``), ``M`` minutes each.
2. **A new outfit from a few scans**: a multi-outfit model on the other two outfits (``2M / 3``
   minutes), then ``fit-outfit`` for the held-out one from its first N training frames (evenly
   spread) for ``F`` minutes, against a single-outfit model trained on the same N frames for the
   same ``F`` minutes.

Every run is evaluated on its outfit's held-out sequences (``eval --split test --seeds 3``); the
tables go to ``W/compare_outfits.md`` and, with ``--doc``, into ``docs/scale_models.md`` between
its ``compare-outfits`` markers. Every step resumes: a finished run or evaluation is kept.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "scripts"))

from train_shipped import OUTFITS, PRESET, run_logged, write_between_markers  # noqa: E402
from train_shipped import evaluate as stretch_evaluate  # noqa: E402
from train_stretch import (  # noqa: E402
    RENDERER_EVAL_FRAMES,
    STRETCH,
    ship,  # noqa: E402
)
from train_stretch import training_minutes as stretch_training_minutes  # noqa: E402

CLI = [sys.executable, "-m", "scale_render"]
DOC = REPO / "docs" / "scale_models.md"
METRICS = (
    ("chamfer_l2_1e4", "Chamfer ×1e-4 m²", 3),
    ("normal_diff_1e1", "normal ×1e-1", 3),
    ("color_l1", "colour L1", 4),
)


def settings_file(work: Path, device: str, outfit_code: str = "vector") -> Path:
    """The training settings every run here shares (from scratch: no warm start), with outfit
    codes of kind ``outfit_code`` (``vector`` or ``uvmap``) where a run has several outfits."""
    path = work / "compare" / ("settings.json" if outfit_code == "vector" else f"settings_{outfit_code}.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    settings = {**STRETCH, "lr": 3e-4, "device": device}
    settings["model"] = {**settings["model"], "outfit_code": outfit_code}
    path.write_text(json.dumps(settings, indent=2))
    return path


def train(run: Path, datas: list[Path], minutes: float, settings: Path) -> Path:
    """``train`` (or its resume) of one run; kept when finished."""
    if not (run / "model.safetensors").exists():
        if (run / "checkpoint.safetensors").exists():
            command = [*CLI, "train", "--resume", "--out", str(run)]
        else:
            command = [*CLI, "train", "--preset", PRESET, "--config", str(settings), "--data", *map(str, datas)]
            command += ["--out", str(run), "--max-minutes", str(minutes)]
        run_logged(run, command)
    return run


def fit(run: Path, base: Path, data: Path, name: str, minutes: float) -> Path:
    """``fit-outfit`` of outfit ``name`` onto ``base`` (or its resume); kept when finished."""
    if not (run / "model.safetensors").exists():
        if (run / "checkpoint.safetensors").exists():
            command = [*CLI, "fit-outfit", "--resume", "--out", str(run)]
        else:
            command = [*CLI, "fit-outfit", "--run", str(base), "--data", str(data), "--name", name]
            command += ["--out", str(run), "--max-minutes", str(minutes), "--threads", "1"]
        run_logged(run, command)
    return run


def evaluate(run: Path, data: Path, outfit: str | None = None) -> dict:
    """Held-out errors of ``run`` on ``data`` (a multi-outfit run: in ``outfit``), kept beside it."""
    return stretch_evaluate(run, data, run / f"eval_{data.name}.json", outfit)


def ship_multi(run: Path, datas: dict[str, Path], minutes: float, settings: Path) -> None:
    """Ship the three-outfit ``run`` as :data:`~scale_render.assets.MULTI_OUTFIT`, its
    ``eval_test.json`` holding each outfit's held-out result."""
    from scale_render.assets import MODELS, MULTI_OUTFIT
    from smplpix.runs import atomic_write_text

    results = {o: evaluate(run, data, o) for o, data in datas.items()}
    atomic_write_text(run / "eval_test.json", json.dumps({"outfits": results}, indent=2))
    (MODELS / MULTI_OUTFIT).mkdir(parents=True, exist_ok=True)
    if not (MODELS / MULTI_OUTFIT / "training.json").exists():  # trained from scratch: no earlier stretch
        atomic_write_text(MODELS / MULTI_OUTFIT / "training.json", json.dumps({"stretches": []}))
    command = [*CLI, "train", "--preset", PRESET, "--config", str(settings), "--data", *map(str, datas.values())]
    ship(MULTI_OUTFIT, run, [*command[2:], "--out", str(run), "--max-minutes", str(minutes)])


def renderer_psnr(run: Path, data: Path) -> float:
    """The shipped renderer's PSNR in the body mask on ``run``'s points of ``data``'s held-out
    frames (a multi-outfit run dresses them in ``data``'s outfit), kept beside the run."""
    result_path = run / f"renderer_{data.name}.json"
    if not result_path.exists():
        command = [*CLI, "eval-renderer", "--run", str(REPO / "scale_render/assets/models/renderer")]
        command += ["--data", str(data), "--scale-run", str(run), "--max-frames", RENDERER_EVAL_FRAMES]
        subprocess.run([*command, "--json", str(result_path)], cwd=REPO, check=True)
    return json.loads(result_path.read_text())["methods"]["network"]["psnr_masked"]


def training_minutes(run: Path) -> float:
    return stretch_training_minutes(run)[0]


def few_scans(data: Path, scans: int, out: Path) -> Path:
    """A data set of ``data``'s first ``scans`` training frames, evenly spread (links), and all
    of its held-out ones."""
    from scale_render.data.packed import list_samples

    if (out / "meta.json").exists():
        return out
    frames = list_samples(data, "train")
    chosen = [frames[round(i * (len(frames) - 1) / max(1, scans - 1))] for i in range(min(scans, len(frames)))]
    (out / "train").mkdir(parents=True, exist_ok=True)
    for frame in chosen:
        (out / "train" / frame.name).symlink_to(frame.resolve())
    (out / "test").symlink_to((data / "test").resolve())
    (out / "meta.json").write_text((data / "meta.json").read_text())
    return out


def row(label: str, result: dict, minutes: float, psnr: float | None = None) -> str:
    cells = [f"{result[key]:.{digits}f}" for key, _, digits in METRICS]
    cells += [] if psnr is None else [f"{psnr:.2f}"]
    return f"| {label} | {minutes:.1f} | " + " | ".join(cells) + " |"


def header(first: str, psnr: bool = False) -> list[str]:
    names = [title for _, title, _ in METRICS] + (["renderer PSNR in mask, dB"] if psnr else [])
    return [f"| {first} | minutes | {' | '.join(names)} |", "|---|---|" + "---|" * len(names)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/work"))
    parser.add_argument("--minutes", type=float, default=90.0, help="the multi-outfit model's step time")
    parser.add_argument("--fit-minutes", type=float, default=10.0, help="step time of each few-scan fit")
    parser.add_argument("--scans", default="5,20,100", help="training frames of the held-out outfit")
    parser.add_argument("--held-out", default="skirt", choices=OUTFITS)
    parser.add_argument("--jobs", type=int, default=3, help="runs trained side by side (one thread each)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--doc", action="store_true", help="write the tables into docs/scale_models.md")
    parser.add_argument(
        "--ship", action="store_true", help="ship the three-outfit model as scale_render/assets/models/multi_outfit"
    )
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    root = args.work / "compare"
    datas = {o: args.work / "data" / o for o in OUTFITS}
    settings = settings_file(args.work, args.device)
    kept = [o for o in OUTFITS if o != args.held_out]
    scans = [int(n) for n in args.scans.split(",")]
    subsets = {n: few_scans(datas[args.held_out], n, root / "data" / f"{args.held_out}_{n}") for n in scans}

    def measured(run: Path, data: Path, outfit: str | None, renderer: bool) -> None:
        evaluate(run, data, outfit)
        if renderer:
            renderer_psnr(run, data)

    def multi(name: str = "multi", config: Path = settings) -> None:
        train(root / name, list(datas.values()), args.minutes, config)
        for o in OUTFITS:
            measured(root / name, datas[o], o, renderer=name == "multi")

    def without_then_fits() -> None:  # the fits need only this base: they start when it ends
        base = train(root / f"multi_without_{args.held_out}", [datas[o] for o in kept], 2 * args.minutes / 3, settings)
        for n in scans:
            fit(root / f"fit_{n}", base, subsets[n], args.held_out, args.fit_minutes)
            measured(root / f"fit_{n}", datas[args.held_out], args.held_out, renderer=False)

    def single(o: str) -> None:
        measured(train(root / f"single_{o}", [datas[o]], args.minutes / 3, settings), datas[o], None, renderer=True)

    def alone(n: int) -> None:
        run = train(root / f"alone_{n}", [subsets[n]], args.fit_minutes, settings)
        measured(run, datas[args.held_out], None, renderer=False)

    # Longest first, so that two or three side by side finish close together; every run is
    # evaluated as soon as it ends, and the tables below only read the kept results.
    with ThreadPoolExecutor(args.jobs) as pool:
        jobs = [pool.submit(multi), pool.submit(without_then_fits)]
        jobs += [pool.submit(multi, "multi_uvmap", settings_file(args.work, args.device, "uvmap"))]
        jobs += [pool.submit(single, o) for o in OUTFITS] + [pool.submit(alone, n) for n in scans]
        for job in jobs:
            job.result()

    lines = [
        f"Equal total budget: one model for the three outfits ({args.minutes:g} minutes of step time) against"
        f" one model per outfit ({args.minutes / 3:g} minutes each), trained from scratch alike; held-out"
        " sequences, 3 seeds; the shipped renderer painting each model's points of"
        f" {RENDERER_EVAL_FRAMES} held-out frames at 256², 4 held-out views.",
        "",
        *header("outfit: model", psnr=True),
    ]
    digits = [d for _, _, d in METRICS] + [2]
    sums = {"multi": [0.0] * len(digits), "single": [0.0] * len(digits)}
    for o in OUTFITS:
        for kind, run in (("multi", root / "multi"), ("single", root / f"single_{o}")):
            result = evaluate(run, datas[o], o if kind == "multi" else None)
            psnr = renderer_psnr(run, datas[o])
            for i, value in enumerate([result[key] for key, _, _ in METRICS] + [psnr]):
                sums[kind][i] += value / len(OUTFITS)
            minutes = training_minutes(run) / (len(OUTFITS) if kind == "multi" else 1)
            label = f"{o}: {'multi-outfit (its share)' if kind == 'multi' else 'single-outfit'}"
            lines.append(row(label, result, minutes, psnr))
    for kind, values in sums.items():
        lines.append(f"| mean: {kind} | | " + " | ".join(f"{v:.{d}f}" for v, d in zip(values, digits)) + " |")
    lines += [
        "",
        f"The outfit code: one learned vector per outfit (`vector`, above) against a learned map of"
        f" a few channels per patch (`uvmap`, as in POP), the same {args.minutes:g} minutes on the three"
        " outfits; held-out sequences, 3 seeds.",
        "",
        *header("outfit: code"),
    ]
    for o in OUTFITS:
        for code, run in (("vector", root / "multi"), ("uvmap", root / "multi_uvmap")):
            lines.append(row(f"{o}: {code}", evaluate(run, datas[o], o), training_minutes(run) / len(OUTFITS)))
    lines += [
        "",
        f"A new outfit from a few scans: {args.held_out} held out of a multi-outfit model trained on"
        f" {' and '.join(kept)} ({2 * args.minutes / 3:g} minutes); `fit-outfit` fits only its code and texture"
        f" from its first N training frames for {args.fit_minutes:g} minutes, beside a single-outfit model"
        " trained on the same frames for the same time; held-out sequences of the whole data set.",
        "",
        *header("scans: model"),
    ]
    for n in scans:
        lines.append(
            row(
                f"{n}: fit-outfit",
                evaluate(root / f"fit_{n}", datas[args.held_out], args.held_out),
                training_minutes(root / f"fit_{n}"),
            )
        )
        lines.append(
            row(
                f"{n}: trained alone",
                evaluate(root / f"alone_{n}", datas[args.held_out]),
                training_minutes(root / f"alone_{n}"),
            )
        )
    if args.ship:
        ship_multi(root / "multi", datas, args.minutes, settings)
    command = " ".join(sys.argv[1:])
    lines += ["", f"`.venv/bin/python scripts/compare_outfits.py {command}`"]
    text = "\n".join(lines) + "\n"
    (root / "compare_outfits.md").write_text(text)
    print(text)
    if args.doc:
        write_between_markers(DOC, "compare-outfits", text, "Several outfits against one each, measured", "###")


if __name__ == "__main__":
    main()
