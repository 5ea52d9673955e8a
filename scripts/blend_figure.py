"""``docs/outfit_blend.png``: one clip dressed by the multi-outfit SCALE model in a blend of two
outfits, at weights 0, 0.5 and 1 of the second (one row each), painted by the shipped renderer.

    .venv/bin/python scripts/blend_figure.py [--scale-run multi_outfit] [--outfits blazerlong,skirt]
        [--weights 0,0.5,1] [--motion CLIP] [--columns 4] [--size 256] [--out docs/outfit_blend.png]

Each row is ``render --outfit A:1-w,B:w`` of the same frames and turntable views (the clip
resampled so that ``--columns`` frames span it), so rows differ only in the blend.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    from scale_render.assets import DEFAULT_MOTION, MULTI_OUTFIT
    from scale_render.motion import load_motion
    from scale_render.render import load_render_scale_run, render_motion
    from scale_render.render_config import RenderConfig
    from scale_render.viz import contact_sheet
    from smplpix.runs import save_image

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale-run", default=MULTI_OUTFIT, help="a multi-outfit SCALE run (default: the shipped one)")
    parser.add_argument("--outfits", default="blazerlong,skirt", help="the two outfits blended: A,B")
    parser.add_argument("--weights", default="0,0.5,1", help="weights of B, one row each")
    parser.add_argument("--motion", default=str(DEFAULT_MOTION))
    parser.add_argument("--columns", type=int, default=4, help="frames per row, spread over the clip")
    parser.add_argument("--size", type=int, default=256)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "outfit_blend.png")
    args = parser.parse_args()
    first, second = args.outfits.split(",")
    weights = [float(w) for w in args.weights.split(",")]

    seconds = load_motion(args.motion, fps=30.0).num_frames / 30.0
    fps = (args.columns - 0.5) / seconds  # about `columns` frames over the clip
    scale_run = load_render_scale_run(None, args.scale_run)
    images, labels = [], []
    for weight in weights:
        choice = f"{first}:{1 - weight:g},{second}:{weight:g}"
        with tempfile.TemporaryDirectory() as scratch:  # the row's video itself is not kept
            config = RenderConfig(
                motion=args.motion,
                out=str(Path(scratch) / "row.mp4"),
                outfit=choice,
                scale_run=args.scale_run,
                size=args.size,
                fps=fps,
                turntable=seconds,
            )
            result = render_motion(config, progress=False, scale_run=scale_run.with_outfit(choice), keep=args.columns)
        for index, frame in result["kept"]:
            images.append(frame)
            labels.append(f"w = {weight:g}, t = {index / fps:.1f} s")
    title = f"--outfit {first}:1-w,{second}:w of {Path(args.scale_run).name}, w = {', '.join(map(str, weights))}"
    sheet = contact_sheet(images, labels, columns=args.columns, title=title)
    save_image(sheet, args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
