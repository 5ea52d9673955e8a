"""Run the three benchmarks and write docs/bench.md from their JSON.

    .venv/bin/python scripts/bench_doc.py [--out docs/bench.md] [--json-dir out/bench]

Runs ``scale-render bench scale``, ``bench render`` and ``bench pipeline`` (with --json) one
after the other on this machine, then renders the figures as markdown. Nothing else should run
on the CPU meanwhile: the numbers are only as quiet as the machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CLI = str(REPO / ".venv" / "bin" / "scale-render")


def run(what: str, json_dir: Path) -> dict:
    path = json_dir / f"bench_{what}.json"
    subprocess.run([CLI, "bench", what, "--json", str(path)], cwd=REPO, check=True)
    return json.loads(path.read_text())


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(REPO / "docs" / "bench.md"))
    parser.add_argument("--json-dir", default=str(REPO / "out" / "bench"))
    args = parser.parse_args()
    json_dir = Path(args.json_dir)
    json_dir.mkdir(parents=True, exist_ok=True)
    scale, render, pipeline = run("scale", json_dir), run("render", json_dir), run("pipeline", json_dir)
    n, ref = render["network"], render["network"]["smplpix_size"]
    raster_rows = []
    for kind, figures in render["raster"].items():
        if "unavailable" in figures:
            raster_rows.append(f"| {kind} | unavailable: {figures['unavailable']} | | | |")
        else:
            raster_rows.append(
                f"| {kind} | {figures['ms_256_13k']} | {figures['ms_256_100k']} | {figures['ms_512_13k']} | "
                f"{figures['ms_512_100k']} |"
            )
    stage_rows = [
        f"| {name.replace('_', ' ')} | {run['fps']} | "
        + " | ".join(f"{run['stages_ms'][s]:.0f}" for s in ("body", "scale", "raster", "network", "encode"))
        + " |"
        for name, run in pipeline["runs"].items()
    ]
    text = f"""# Benchmarks

Measured on this machine ({cpu_name()}, {scale["threads"]} torch threads) by
`.venv/bin/python scripts/bench_doc.py`, which runs `scale-render bench scale|render|pipeline --json`.

## SCALE (`bench scale`)

Paper size: native 32² atlas ({scale["points"]} points = 615 patches × 16), decoder width 256, UNet width 32.

| figure | value |
|---|---|
| inference, float32 (decoder kernel: `{scale["decoder_kernel"]}`) | {scale["ms_per_frame"]} ms/frame |
| inference, bfloat16 autocast | {scale["bf16_ms_per_frame"]} ms/frame |
| FLOPs per frame (matrix products + convolutions) | {scale["gflop_per_frame"]} GFLOP |
| float32 matmul rate measured in the same run (decoder shape) | {scale["matmul_gflops"]} GFLOP/s |
| FLOP floor → ratio (target ≤ 1.5) | {scale["floor_ms"]} ms → {scale["ratio_to_floor"]}× |
| official SCALE network, rebuilt and timed in the same run | {scale["reference_ms_per_frame"]} ms/frame → ours {scale["speedup_vs_reference"]:.2f}× faster (target ≥ 2) |
| the 181 ms reported for the official code on a 2-core Zen 4 EPYC (another day's CPU) | ours {181.0 / scale["ms_per_frame"]:.2f}× faster (bf16 {181.0 / scale["bf16_ms_per_frame"]:.2f}×) |
| training step, batch {scale["train_batch"]} | {scale["train_step_ms"]} ms: forward {scale["train_forward_ms"]}, loss {scale["train_loss_ms"]} (nearest neighbours {scale["train_nn_ms"]} = {100 * scale["nn_share"]:.1f} % of the step, target ≤ 30 %), backward + update {scale["train_backward_ms"]} |
| official network's forward + backward, batch 4, same run | {scale["reference_train_step_ms"]} ms → our whole step {scale["train_speedup_vs_reference"]:.2f}× faster per sample, our forward + backward {scale["reference_train_step_ms"] / (scale["train_step_ms"] - scale["train_nn_ms"]):.2f}× (target ≥ 2) |
| the 4,100 ms reported for its training step on that CPU | our whole step {4100 / scale["train_step_ms"]:.2f}× faster per sample |

This CPU's speed drifts by up to a third within seconds (the matmul rate has read 180–310
GFLOP/s), so `bench scale` measures in {scale["rounds"]} interleaved rounds (three frames of ours, three times a frame's FLOPs
of the decoder's product, a frame of the official network's layers from
`scale_render/reference_scale.py`, three bf16 frames) and reports medians of per-round ratios; training in {scale["train_rounds"]} rounds. The official numbers
exclude its nearest-neighbour search (a CUDA Chamfer kernel); ours include the CPU KD-tree search.
Six runs of `bench scale` on 2026-12-15 gave a floor ratio of 1.23–1.28 and 2.78–2.93× over the
official network for inference; for training, 1.91–3.05× for our whole step and 2.1–3.6× for
forward + backward alone (the official network's 2.0–3.3 s varies the most).

Where the float32 inference time goes: the decoder runs in one C call (`decoder_kernel.c`,
`decoder_forward`) that takes blocks of 128 points through every layer in each thread's own
buffers on torch's MKL `sgemm`, so each Softplus pass reads what its product just wrote in L2; the
decoder alone runs at about 1.05× its FLOP floor. The rest is the UNet (about 4 ms for 0.08 GFLOP:
its 4.2 M weights are read every frame) and the articulation.

bfloat16 (`--bf16` in `eval`, autocast elsewhere) runs the decoder's products in bf16 on AMX and
the kernel's arithmetic in float32. Its accuracy on the shipped blazerlong model's 160 held-out
frames (`scale-render eval --run scale_render/assets/models/blazerlong --data /work/data/blazerlong
--split test --seeds 3 [--bf16]`, 2026-12-15): Chamfer 4.897 against 4.902 ×1e-4 m² in float32
(−0.1 %; target within 1 %), normal difference 5.791 against 5.778 ×1e-1.
The training step's ground truth is 40,000 points uniform over each posed body, 1 cm out, and the
residual head starts scaled down so predictions lie near the body as they do after the first
epoch (an untrained head puts them about 1 m away, where each query walks most of the tree).

## Rasterisers and renderer network (`bench render`)

Points on the standing body, ms per frame:

| backend | 256², 13K points | 256², 100K | 512², 13K | 512², 100K |
|---|---|---|---|---|
{chr(10).join(raster_rows)}

| network | params | 256² | 512² | 512² bf16 | GFLOP at 512² | ratio to conv floor |
|---|---|---|---|---|---|---|
| ours (default `RendererConfig`) | {n["params_m"]} M | {n["ms_256"]} ms | {n["ms_512"]} ms | {n["bf16_ms_512"]} ms | {n["gflop_512"]} | {n["ratio_to_floor"]} |
| SMPLpix size | {ref["params_m"]} M | {ref["ms_256"]} ms | {ref["ms_512"]} ms | {ref["bf16_ms_512"]} ms | {ref["gflop_512"]} | {ref["ratio_to_floor"]} |

Convolution throughput measured in the same run: {n["conv_gflops"]} GFLOP/s (3×3, 64 channels, 128²).
The official SMPLpix network takes about 1,100 ms at 512² here: ours is {n["speedup_512_vs_official_smplpix"]}× faster.

## End to end (`bench pipeline`)

`render` on CMU 131_01 ({pipeline["frames"]} frames each, after a warm-up), encoding included:

| run | frames/s | body ms | SCALE ms | raster ms | network ms | encode ms |
|---|---|---|---|---|---|---|
{chr(10).join(stage_rows)}

Targets: points ≥ 8 fps at 512², neural ≥ 3 fps at 256² and ≥ 1 fps at 512².
"""
    Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
