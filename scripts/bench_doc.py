"""Run the three benchmarks and write this machine's section of docs/bench.md from their JSON.

    .venv/bin/python scripts/bench_doc.py [--cpu native|avx2] [--out docs/bench.md] [--json-dir out/bench]

Runs ``scale-render bench scale``, ``bench render`` and ``bench pipeline`` (with --json) one
after the other, timing each, then writes their figures as one markdown section named after the
machine: the section between ``<!-- machine: NAME -->`` and ``<!-- end machine -->`` is replaced,
or appended when new, and the sections of other machines stay as they are, so that no figure is
read against the wrong machine. ``--cpu avx2`` runs the benchmarks on this machine's AVX2-only
path (``smplpix.hardware.AVX2_ENVIRONMENT``: torch, MKL and oneDNN capped at AVX2, the portable
decoder kernel, no bf16) and adds estimates for a slower AVX2 machine, scaled by the matmul rates.
Nothing else should run on the CPU meanwhile: the numbers are only as quiet as the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from datetime import date
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
CLI = str(REPO / ".venv" / "bin" / "scale-render")
SLOW_MATMUL_GFLOPS = 34.0
"""fp32 matmul rate of the slowest machine class this project runs on (2-core AVX2 EPYC: 32–36)."""


def run(what: str, json_dir: Path, env: dict) -> tuple[dict, float]:
    """One benchmark's JSON and its wall time in seconds."""
    path = json_dir / f"bench_{what}.json"
    began = time.perf_counter()
    subprocess.run([CLI, "bench", what, "--json", str(path)], cwd=REPO, check=True, env=env)
    return json.loads(path.read_text()), time.perf_counter() - began


def section(name: str, scale: dict, render: dict, pipeline: dict, walls: dict[str, float]) -> str:
    """The markdown of one machine's figures."""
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
        f"| {key.replace('_', ' ')} | {run['fps']} | "
        + " | ".join(f"{run['stages_ms'][s]:.0f}" for s in ("body", "scale", "raster", "network", "encode"))
        + " |"
        for key, run in pipeline["runs"].items()
    ]
    machine = scale["machine"]
    bf16 = f"{scale['bf16_ms_per_frame']} ms/frame" if scale["bf16_ms_per_frame"] else f"skipped: {scale['bf16']}"

    def bf16_ms(value):
        return f"{value} ms" if value else "skipped"

    spread = scale["spread"]
    peer = pipeline["peer"]
    text = f"""<!-- machine: {name} -->
## {name}

Measured {date.today().isoformat()} by `.venv/bin/python scripts/bench_doc.py{" --cpu avx2" if machine.get("forced_avx2") else ""}`:
{machine["cpu"]}, flags {", ".join(machine["flags"])}, {scale["threads"]} torch threads; float32 matmul
{scale["matmul_gflops"]} GFLOP/s measured in the run. Wall time of each benchmark: `bench scale`
{walls["scale"]:.0f} s, `bench render` {walls["render"]:.0f} s, `bench pipeline` {walls["pipeline"]:.0f} s.

### SCALE (`bench scale`)

Paper size: native 32² atlas ({scale["points"]} points = 615 patches × 16), decoder width 256, UNet
width 32. {scale["rounds"]} interleaved rounds; spread = interquartile range over the median.

| figure | value |
|---|---|
| inference, float32 (decoder kernel: `{scale["decoder_kernel"]}`) | {scale["ms_per_frame"]} ms/frame (spread {spread["ours"]:.1%}) |
| inference, bfloat16 autocast | {bf16} |
| FLOPs per frame (matrix products + convolutions) | {scale["gflop_per_frame"]} GFLOP |
| FLOP floor → ratio (target ≤ 1.5) | {scale["floor_ms"]} ms → {scale["ratio_to_floor"]}× |
| official SCALE network, rebuilt and timed in the same run | {scale["reference_ms_per_frame"]} ms/frame (spread {spread["reference"]:.1%}) → ours {scale["speedup_vs_reference"]:.2f}× faster (target ≥ 2) |
| training step, batch {scale["train_batch"]} | {scale["train_step_ms"]} ms: forward {scale["train_forward_ms"]}, loss {scale["train_loss_ms"]} (nearest neighbours {scale["train_nn_ms"]} = {100 * scale["nn_share"]:.1f} % of the step), backward + update {scale["train_backward_ms"]} |
| official network's forward + backward, batch 4, same run | {scale["reference_train_step_ms"]} ms → our whole step {scale["train_speedup_vs_reference"]:.2f}× faster per sample |

### Rasterisers and renderer network (`bench render`)

Points on the standing body, ms per frame:

| backend | 256², 13K points | 256², 100K | 512², 13K | 512², 100K |
|---|---|---|---|---|
{chr(10).join(raster_rows)}

| network | params | 256² | 512² | 512² bf16 | GFLOP at 512² | ratio to conv floor |
|---|---|---|---|---|---|---|
| ours (default `RendererConfig`) | {n["params_m"]} M | {n["ms_256"]} ms | {n["ms_512"]} ms | {bf16_ms(n["bf16_ms_512"])} | {n["gflop_512"]} | {n["ratio_to_floor"]} |
| SMPLpix size | {ref["params_m"]} M | {ref["ms_256"]} ms | {ref["ms_512"]} ms | {bf16_ms(ref["bf16_ms_512"])} | {ref["gflop_512"]} | {ref["ratio_to_floor"]} |

Convolution throughput measured in the same run: {n["conv_gflops"]} GFLOP/s (3×3, 64 channels, 128²).

### End to end (`bench pipeline`)

`render` on CMU 131_01 ({pipeline["frames"]} frames each, after a warm-up), encoding included:

| run | frames/s | body ms | SCALE ms | raster ms | network ms | encode ms |
|---|---|---|---|---|---|---|
{chr(10).join(stage_rows)}

A neural frame at 512²: ours {1000 / pipeline["neural_fps_512"]:.0f} ms; the research code's networks
timed in the same run {peer["ms_per_frame"]:.0f} ms (official SCALE {peer["scale_ms"]:.0f} ms + SMPLpix-size
UNet {peer["unet_ms"]:.0f} ms + the stages every pipeline shares, {peer["shared_ms"]:.0f} ms) →
**{pipeline["speedup_512_vs_peer"]}× faster** natively at 512² (target ≥ 10×); painted at 256² and
enlarged to 512² (`--neural-size 256`, the fast path) {1000 / pipeline["neural_fps_512_fast"]:.0f} ms →
**{pipeline["speedup_512_fast_vs_peer"]}× faster**.
"""
    if machine.get("forced_avx2"):
        factor = scale["matmul_gflops"] / SLOW_MATMUL_GFLOPS
        text += f"""
### Estimated on a {SLOW_MATMUL_GFLOPS:.0f} GFLOP/s AVX2 machine (estimates, not measurements)

The compute-bound figures above scaled by the matmul rates ({scale["matmul_gflops"]} / {SLOW_MATMUL_GFLOPS:.0f} = {factor:.2f}×):
SCALE inference ≈ {scale["ms_per_frame"] * factor:.0f} ms/frame, our renderer network at 512² ≈
{n["ms_512"] * factor:.0f} ms, a neural frame at 512² ≈ {1000 / pipeline["neural_fps_512"] * factor:.0f} ms
(upper bound: raster and encode do not scale with the matmul rate), `bench scale` ≈
{walls["scale"] * factor:.0f} s wall (target ≤ 180 s).
"""
    return text + "<!-- end machine -->\n"


def write_section(out: Path, name: str, text: str) -> None:
    """Replace the section of ``name`` in ``out`` (or append it), keeping everything else."""
    old = out.read_text() if out.exists() else "# Benchmarks\n"
    pattern = re.compile(rf"<!-- machine: {re.escape(name)} -->.*?<!-- end machine -->\n", re.S)
    new = pattern.sub(lambda _: text, old) if pattern.search(old) else old.rstrip() + "\n\n" + text
    out.write_text(new)


def main() -> None:
    from smplpix.hardware import AVX2_ENVIRONMENT, cpu_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cpu", choices=["native", "avx2"], default="native", help="avx2: the AVX2-only path")
    parser.add_argument("--out", default=str(REPO / "docs" / "bench.md"))
    parser.add_argument("--json-dir", default=str(REPO / "out" / "bench"))
    args = parser.parse_args()
    json_dir = Path(args.json_dir) / args.cpu
    json_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, **(AVX2_ENVIRONMENT if args.cpu == "avx2" else {})}
    results, walls = {}, {}
    for what in ("scale", "render", "pipeline"):
        results[what], walls[what] = run(what, json_dir, env)
    name = cpu_model() + (", forced AVX2-only path" if args.cpu == "avx2" else "")
    text = section(name, results["scale"], results["render"], results["pipeline"], walls)
    write_section(Path(args.out), name, text)
    print(text)


if __name__ == "__main__":
    main()
