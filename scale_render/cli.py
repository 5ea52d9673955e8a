"""``scale-render``: one sub-command per user job. Parsing and messages only; the work is elsewhere."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scale_render.errors import InputError


def _add_body_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--body", default="anny", choices=["anny", "smpl"], help="body model (default: anny, embedded)")
    parser.add_argument("--smpl-model", metavar="PATH", help="your SMPL model file (.pkl or .npz) for --body smpl")
    parser.add_argument("--phenotype", metavar="K=V,...", default="",
                        help="Anny phenotype values in [0,1], e.g. gender=1,height=0.7 (default: all 0.5)")


def _parse_phenotype(text: str) -> dict[str, float]:
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            values[key.strip()] = float(value)
        except ValueError:
            raise InputError("--phenotype", f"expected NAME=VALUE pairs separated by commas, got '{item}'") from None
    return values


def _load_body(args):
    from scale_render.body import load_body

    return load_body(args.body, args.smpl_model, _parse_phenotype(args.phenotype))


def cmd_body_info(args) -> int:
    from scale_render.uv.info import body_info_text

    body = _load_body(args)
    print(body_info_text(body, args.uv_res, args.atlas))
    return 0


def cmd_motion_info(args) -> int:
    from scale_render.motion import describe_motion, load_motion

    print(describe_motion(load_motion(args.file, fps=args.fps)))
    return 0


def cmd_preview(args) -> int:
    from scale_render.motion import load_motion
    from scale_render.viz import motion_contact_sheet

    motion = load_motion(args.motion, fps=None)
    body = _load_body(args)
    sheet = motion_contact_sheet(body, motion, num_frames=args.frames)
    _save_image_atomic(sheet, Path(args.out))
    print(f"wrote {args.out}")
    return 0


def cmd_demo(args) -> int:
    from scale_render.assets import DEFAULT_MOTION
    from scale_render.body import load_body
    from scale_render.motion import describe_motion, load_motion
    from scale_render.uv.info import body_info_text
    from scale_render.viz import motion_contact_sheet

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    body = load_body("anny")
    print(body_info_text(body, 32, "native"))
    motion = load_motion(DEFAULT_MOTION)
    print(describe_motion(motion))
    sheet_path = out / "motion_sheet.png"
    _save_image_atomic(motion_contact_sheet(body, motion), sheet_path)
    print(f"demo: wrote {sheet_path} (the posed body over 8 frames of {DEFAULT_MOTION.name})")
    return 0


def _save_image_atomic(image, path: Path) -> None:
    """Write a PIL image through a temporary file so nothing half-written is left at ``path``."""
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    image.save(tmp, format=(path.suffix.lstrip(".") or "png").upper().replace("JPG", "JPEG"))
    os.replace(tmp, path)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="scale-render", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("body-info", help="vertices, faces, bones and UV-map pixels of the body model")
    _add_body_options(p)
    p.add_argument("--uv-res", type=int, default=32, choices=[16, 32, 64, 128], help="UV positional map resolution R")
    p.add_argument("--atlas", default="native", choices=["native", "balanced"],
                   help="native UV layout, or charts rescaled by 3D/UV area and repacked")
    p.set_defaults(func=cmd_body_info)

    p = sub.add_parser("motion-info", help="format, frames, fps, duration and joint mapping of a motion file")
    p.add_argument("file", help="BVH, AMASS .npz, SMPL .npz/.pkl or project .npz")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate first")
    p.set_defaults(func=cmd_motion_info)

    p = sub.add_parser("preview", help="contact sheet of the posed, shaded body over a motion")
    p.add_argument("--motion", required=True, help="motion file")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--frames", type=int, default=8, help="number of frames on the sheet")
    _add_body_options(p)
    p.set_defaults(func=cmd_preview)

    p = sub.add_parser("demo", help="the demo on the embedded defaults")
    p.add_argument("--out", default="out/demo", help="output folder")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except InputError as err:
        print(f"scale-render: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("scale-render: interrupted", file=sys.stderr)
        return 130
