"""Measure the cloth simulation: speed, stretch, penetration and stability of the skirt and the
jacket hem on the Anny body through CMU 131_01 at 30 fps, and the solver against the energy
minimum of a hanging tube (the independent check of tests/data/test_cloth.py).

    .venv/bin/python scripts/bench_cloth.py                 # defaults, whole clip (249 frames)
    .venv/bin/python scripts/bench_cloth.py --substeps 16   # the cheaper setting
    .venv/bin/python scripts/bench_cloth.py --start 126 --frames 80 --garments skirt   # the tests' walk

Seconds per frame are for ClothSim.step alone (posing the body, sampling and the metric are
outside the clock); the pre-roll and settling of ``reset`` is reported separately. Timings on a
shared CPU vary with the load; the load average is printed next to them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scale_render.assets import ASSETS  # noqa: E402
from scale_render.body.anny_body import AnnyBody  # noqa: E402
from scale_render.geometry import sample_surface  # noqa: E402
from scale_render.motion import load_motion  # noqa: E402
from scale_render.synth import cloth as C  # noqa: E402


def bench_garment(body, tube, poses, trans, substeps: int, iterations: int, samples: int, every: int) -> dict:
    posed = body.pose_numpy(poses, trans)
    sim = C.ClothSim(body, tube, fps=30, substeps=substeps, iterations=iterations)
    start = time.perf_counter()
    sim.reset(torch.as_tensor(poses[0]), torch.as_tensor(trans[0]))
    reset_s = time.perf_counter() - start
    surface = C.BodySurface(body.faces, body.num_vertices)
    arms = torch.tensor([C.BODY_PARTS.index(p) for p in C.ONE_SIDED_PARTS])
    g = torch.Generator().manual_seed(0)
    step_s, strain_max, strain_mean, strain_p95, speed_max = [], [], [], [], []
    inside, inside_trunk_legs, nan = [], [], False
    for f in range(1, len(poses)):
        start = time.perf_counter()
        vertices = sim.step(posed, f)
        step_s.append(time.perf_counter() - start)
        strain = sim.cloth.edge_strain()
        strain_max.append(float(strain.max()))
        strain_mean.append(float(strain.abs().mean()))
        strain_p95.append(float(strain.quantile(0.95)))
        speed_max.append(float(sim.cloth.v.norm(dim=1).max()))
        nan |= bool(torch.isnan(vertices).any())
        if f % every == 0:
            faces = tube.render_faces
            face_ids, bary = sample_surface(vertices, faces, samples, generator=g)
            points = (bary[..., None] * vertices[faces[face_ids]]).sum(1)
            hits = surface.update(posed.vertices[f]).query(points)
            below = hits.signed_distance < 0
            inside.append(float(below.float().mean()))
            inside_trunk_legs.append(float((below & ~torch.isin(body.face_parts[hits.face], arms)).float().mean()))
    return {
        "particles": tube.rings * tube.segments,
        "colours": sim.cloth.num_colours,
        "reset_s": reset_s,
        "s_per_frame": float(np.mean(step_s)),
        "s_per_frame_median": float(np.median(step_s)),
        "strain_max": max(strain_max),
        "strain_max_median": float(np.median(strain_max)),
        "strain_mean": float(np.mean(strain_mean)),
        "strain_p95_worst": max(strain_p95),
        "inside_mean": float(np.mean(inside)),
        "inside_worst": max(inside),
        "inside_trunk_legs_mean": float(np.mean(inside_trunk_legs)),
        "speed_max": max(speed_max),
        "speed_median": float(np.median(speed_max)),
        "nan": nan,
    }


def bench_reference() -> dict:
    """The hanging-tube scene of the tests: XPBD (default substeps) vs the energy minimum."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "data"))
    import test_cloth as T

    rest, faces, pinned = T.hanging_tube_scene()
    rest_t = torch.tensor(rest, dtype=torch.float32)
    mass = C.vertex_areas(rest_t, faces).double().numpy()
    expected = T.reference_equilibrium(rest, faces, pinned, mass, 0.05, 0.5)
    inv_mass = torch.tensor(1 / mass, dtype=torch.float32)
    inv_mass[pinned] = 0
    cloth = C.XPBDCloth(
        rest_t, faces, inv_mass, stretch_compliance=0.05, bend_compliance=0.5, dt=1 / (30 * C.SUBSTEPS), damping=4.0
    )
    for _ in range(90 * C.SUBSTEPS):
        cloth.substep(rest_t[pinned])
    x = cloth.x.double().numpy()
    return {
        "mean_distance_m": float(np.linalg.norm(x - expected, axis=1).mean()),
        "lowest_point_error_m": float(abs(x[:, 2].min() - expected[:, 2].min())),
        "elongation_m": float(rest[:, 2].min() - x[:, 2].min()),
        "reference_elongation_m": float(rest[:, 2].min() - expected[:, 2].min()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--clip", default=str(ASSETS / "motion" / "131_01.bvh"))
    parser.add_argument("--start", type=int, default=0, help="first frame")
    parser.add_argument("--frames", type=int, default=0, help="number of frames (0: to the end)")
    parser.add_argument("--substeps", type=int, default=C.SUBSTEPS)
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--garments", nargs="+", default=["skirt", "jacket_hem"], choices=["skirt", "jacket_hem"])
    parser.add_argument("--samples", type=int, default=10000, help="surface samples per evaluated frame")
    parser.add_argument("--every", type=int, default=5, help="evaluate penetration every N frames")
    args = parser.parse_args()

    torch.set_num_threads(os.cpu_count() or 1)  # what the machine gives; the cloth itself runs on one
    body = AnnyBody()
    motion = load_motion(args.clip).resample(30)
    end = args.start + args.frames if args.frames else None
    poses, trans = motion.poses[args.start : end], motion.trans[args.start : end]
    print(
        f"{Path(args.clip).name}: frames {args.start}–{args.start + len(poses) - 1} at 30 fps; "
        f"substeps {args.substeps}, "
        f"iterations {args.iterations}; load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"
    )
    for name in args.garments:
        tube = getattr(C, name)(body)
        r = bench_garment(body, tube, poses, trans, args.substeps, args.iterations, args.samples, args.every)
        print(f"\n{name}: {r['particles']} particles ({tube.rings}×{tube.segments}), {r['colours']} colour groups")
        print(
            f"  s/frame            {r['s_per_frame']:.4f} mean, {r['s_per_frame_median']:.4f} median "
            f"(reset: pre-roll 15 + settle 30 frames, {r['reset_s']:.2f} s)"
        )
        print(
            f"  edge stretch       max {r['strain_max']:.3f} (median over frames {r['strain_max_median']:.3f}), "
            f"95th percentile worst frame {r['strain_p95_worst']:.3f}, mean |strain| {r['strain_mean']:.4f}"
        )
        print(
            f"  inside the body    {100 * r['inside_mean']:.3f} % of sampled points (worst frame "
            f"{100 * r['inside_worst']:.2f} %), of which trunk and legs {100 * r['inside_trunk_legs_mean']:.3f} %"
        )
        print(
            f"  stability          NaN {r['nan']}, max particle speed {r['speed_max']:.2f} m/s "
            f"(median over frames {r['speed_median']:.2f} m/s)"
        )
    ref = bench_reference()
    print(
        f"\nreference (hanging tube vs energy minimum): mean distance {1000 * ref['mean_distance_m']:.2f} mm, "
        f"lowest point {1000 * ref['lowest_point_error_m']:.2f} mm, elongation {1000 * ref['elongation_m']:.1f} mm "
        f"vs {1000 * ref['reference_elongation_m']:.1f} mm"
    )


if __name__ == "__main__":
    main()
