"""``docs/fidelity.png``: per outfit, one held-out frame from one held-out view, side by side:
ground truth | SCALE's points | the renderer network at 256² | the network natively at 512².

    .venv/bin/python scripts/fidelity_figure.py --data-root /work/data [--renderer-run RUN]
        [--scale-root scale_render/assets/models] [--out docs/fidelity.png]

Everything is shown at 512² (the 256² network output is enlarged with nearest-neighbour
sampling, so its real resolution shows). SCALE's points are splatted at the ground truth's
size (the ``points`` mode of ``render``).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
OUTFITS = ("blazerlong", "shortlong", "skirt")
AZIMUTH = 45.0  # one of the evaluation's held-out views


def main() -> None:
    from PIL import Image

    from scale_render.data.packed import list_samples, read_sample
    from scale_render.neural import PairMaker, frame_camera, load_pair_config
    from scale_render.render import SHIPPED_RENDERER, label, points_splat_radius, to_uint8
    from smplpix.raster_select import make_rasteriser
    from smplpix.runs import atomic_write
    from smplpix.train import load_renderer
    from smplpix.unet import paint

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data-root", type=Path, default=Path("/work/data"))
    parser.add_argument("--scale-root", type=Path, default=REPO / "scale_render" / "assets" / "models")
    parser.add_argument("--renderer-run", type=Path, default=SHIPPED_RENDERER)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "fidelity.png")
    parser.add_argument("--frame", type=float, default=0.5, help="which held-out frame, as a fraction of the split")
    args = parser.parse_args()

    body = None  # the first SCALE model's, shared
    network, _ = load_renderer(args.renderer_run)
    base = load_pair_config(args.renderer_run)
    rows = []
    with make_rasteriser("auto") as rasteriser, torch.no_grad():
        for outfit in OUTFITS:
            paths = list_samples(args.data_root / outfit, "test")
            sample = read_sample(paths[int(args.frame * (len(paths) - 1))])
            cells = []
            for size in (256, 512):
                config = dataclasses.replace(
                    base,
                    scale_runs=[str(args.scale_root / outfit)],
                    datas=[str(args.data_root / outfit)],
                    size=size,
                    density=0.0,
                    per_patch=0,
                )
                maker = PairMaker(config, config.scale_runs[0], rasteriser, body)
                body = maker.body
                camera = frame_camera(torch.as_tensor(sample.body_verts), size, AZIMUTH)
                view = maker.frame(sample, None, None, cameras=[camera])[0]
                rgb = view["input"].rgb[None]
                out = paint(network, rgb, view["input"].depth[None], view["input"].mask[None])[0].permute(1, 2, 0)
                if size == 512:
                    dressed = maker.scale_run.dress(sample.pose[None], sample.trans[None])
                    points = dressed.points[0]
                    radius = points_splat_radius(points.numpy())
                    splat = rasteriser.rasterise(points, dressed.colors[0], camera, radius_m=radius).rgb
                    cells = (
                        [("ground truth", view["target"].rgb), ("SCALE points", splat)]
                        + cells
                        + [("network, native 512 px", out)]
                    )
                else:
                    cells.append(("network 256 px (enlarged)", out.repeat_interleave(2, 0).repeat_interleave(2, 1)))
            rows.append(
                np.concatenate(
                    [
                        label(to_uint8(image), f"{outfit}: {name}" if i == 0 else name)
                        for i, (name, image) in enumerate(cells)
                    ],
                    axis=1,
                )
            )
    picture = Image.fromarray(np.concatenate(rows, axis=0))
    atomic_write(args.out, lambda tmp: picture.save(tmp, format="PNG"))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
