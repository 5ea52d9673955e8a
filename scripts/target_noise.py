"""How noisy a ground-truth image made of point splats is: the renderer's targets drawn from a
dataset's 20,000 points per frame, against a dense reference from 160,000 points (the same
frames: the dense set is sampled 8× denser), inside the body.

    .venv/bin/python scripts/target_noise.py --dense /work/data_dense --points 20000

For each held-out frame and each of the four held-out views it splats (a) a random 20,000-point
subset one point per pixel (the old targets), (b) the same subset 2× supersampled (the targets
now), (c) all 160,000 points 2× supersampled (the reference), and prints PSNR/SSIM in the mask
of (a) and (b) against (c): the best any renderer could score against such targets.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from scale_render.data.packed import list_samples, read_sample
from scale_render.neural import EVAL_AZIMUTHS, frame_camera, median_spacing
from smplpix.metrics import psnr, ssim
from smplpix.raster import supersampled_splat
from smplpix.raster_select import make_rasteriser

OUTFITS = ("blazerlong", "shortlong", "skirt")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dense", type=Path, required=True, help="folder of dense datasets, one per outfit")
    parser.add_argument("--points", type=int, default=20000, help="points of the sparse targets")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    result = {}
    with make_rasteriser("auto") as rasteriser, torch.no_grad():
        for outfit in OUTFITS:
            sums = {"one_point": [0.0, 0.0], "supersampled": [0.0, 0.0]}
            count = 0
            for path in list_samples(args.dense / outfit, "test"):
                sample = read_sample(path)
                points = torch.as_tensor(sample.points, dtype=torch.float32)
                colours = torch.as_tensor(sample.colors, dtype=torch.float32)
                subset = torch.randperm(points.shape[0], generator=torch.Generator().manual_seed(0))[: args.points]
                sparse_radius = median_spacing(sample.points[subset.numpy()])
                dense_radius = median_spacing(sample.points)
                for azimuth in EVAL_AZIMUTHS:
                    camera = frame_camera(torch.as_tensor(sample.body_verts), args.size, azimuth)
                    reference = supersampled_splat(rasteriser, points, colours, camera, dense_radius, 2)
                    mask = reference.mask[None]
                    truth = reference.rgb.permute(2, 0, 1)[None]
                    for name, factor in (("one_point", 1), ("supersampled", 2)):
                        image = supersampled_splat(
                            rasteriser, points[subset], colours[subset], camera, sparse_radius, factor
                        ).rgb.permute(2, 0, 1)[None]
                        sums[name][0] += float(psnr(image, truth, mask))
                        sums[name][1] += float(ssim(image, truth, mask))
                    count += 1
            result[outfit] = {
                name: {"psnr_masked": round(p / count, 2), "ssim_masked": round(s / count, 4)}
                for name, (p, s) in sums.items()
            }
            result[outfit]["images"] = count
            print(outfit, json.dumps(result[outfit]), flush=True)
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
