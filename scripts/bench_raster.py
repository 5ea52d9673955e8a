"""Median milliseconds per frame (readback included) of the GL and CPU point rasterisers.

    .venv/bin/python scripts/bench_raster.py [--repeats 15] [--point-size 1]

Points are sampled on a sphere framed by the camera (about half of them face it), coloured at
random; every frame turns the camera a little so nothing is cached between frames.
Prints a Markdown table (the one in docs/raster.md): median and, in brackets, best frame time.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from smplpix.camera import frame_bounds
from smplpix.raster import rasterise_points
from smplpix.raster_gl import GLPointRasteriser


def sphere(n: int) -> torch.Tensor:
    p = torch.randn(n, 3, generator=torch.Generator().manual_seed(n))
    return 0.5 * p / p.norm(dim=1, keepdim=True)


def frame_ms(draw, points, colors, cameras, point_size: float, warmup: int = 3) -> tuple[float, float]:
    """(median, best) milliseconds per frame; the best shows the cost without other load."""
    for cam in cameras[:warmup]:
        draw(points, colors, cam, point_size)
    times = []
    for cam in cameras:
        start = time.perf_counter()
        draw(points, colors, cam, point_size)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times), 1000 * min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--point-size", type=float, default=1.0)
    args = parser.parse_args()
    with GLPointRasteriser() as gl:
        print(
            f"GL renderer: {gl.renderer}; torch threads: {torch.get_num_threads()}; "
            f"point size {args.point_size:g}; median of {args.repeats} frames\n"
        )
        print("| points | image | GL ms (best) | CPU ms (best) | CPU / GL |")
        print("|---:|---:|---:|---:|---:|")
        for n in (13_000, 100_000):
            points = sphere(n)
            colors = torch.rand(n, 3, generator=torch.Generator().manual_seed(1))
            for size in (256, 512):
                cameras = [
                    frame_bounds(points.min(0).values, points.max(0).values, size, size, azimuth_degrees=7.0 * i)
                    for i in range(args.repeats)
                ]
                gl_ms, gl_best = frame_ms(gl.rasterise, points, colors, cameras, args.point_size)
                cpu_ms, cpu_best = frame_ms(rasterise_points, points, colors, cameras, args.point_size)
                print(
                    f"| {n // 1000}K | {size}² | {gl_ms:.1f} ({gl_best:.1f}) | {cpu_ms:.1f} ({cpu_best:.1f}) "
                    f"| {cpu_ms / gl_ms:.2f} |"
                )


if __name__ == "__main__":
    main()
