"""The ``view`` subcommand, registered with ``scale-render`` through the ``scale_render.commands``
entry point (so the CLI never imports the viewer by name: imports stay one-way)."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    """Add ``view`` to the CLI's subparsers."""
    from scale_render.render_config import DEFAULT_OUTFIT
    from viewer import state

    p = sub.add_parser(
        "view",
        help="a window: play a motion, orbit, switch modes, pose joints by hand",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description=state.__doc__,
    )
    p.add_argument("--motion", help="motion file (default: the shipped CMU 131_01 clip)")
    p.add_argument(
        "--outfit",
        help=f"shipped outfit to dress in (default {DEFAULT_OUTFIT}): its own model, else the shipped multi-outfit "
        "model's; a blend A:0.5,B:0.5 of the multi-outfit model's outfits; with --scale-run, "
        "that run's outfit or blend (default: its first)",
    )
    p.add_argument(
        "--scale-run",
        help="a SCALE run folder instead of a shipped outfit (multi_outfit: the shipped multi-outfit model)",
    )
    p.add_argument("--renderer-run", help="a renderer run folder (default: the shipped renderer)")
    p.add_argument("--mode", default="points", choices=state.MODE_KEYS, help="mode at start")
    p.add_argument("--size", type=int, default=512, help="window side in pixels")
    p.add_argument("--fps", type=float, default=30.0, help="playback rate of the motion")
    p.add_argument("--screenshot-dir", default=".", help="where P saves screenshots")
    p.add_argument("--window", default="pyglet", choices=["pyglet", "glfw"], help="window backend")
    p.add_argument(
        "--look-ahead",
        type=int,
        metavar="FRAMES",
        help="frames after the shown one that a background thread dresses into the cache (0: none; "
        f"default {state.LOOK_AHEAD} with {state.LOOK_AHEAD_MIN_CORES} or more cores, else 0: on two cores "
        "the thread slows the first pass)",
    )
    p.add_argument(
        "--cache-mb",
        type=float,
        default=512.0,
        help="memory (MB) for SCALE's output of frames already seen, so they replay without SCALE; 0: none",
    )
    p.add_argument(
        "--read-back",
        action="store_true",
        help="paint the points modes off-screen and upload the picture, as the neural mode does "
        "(by default the window draws their points itself)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import sys

    from scale_render.assets import DEFAULT_MOTION
    from scale_render.errors import InputError
    from viewer.app import run_viewer
    from viewer.state import ViewerOptions, default_look_ahead, display_problem

    problem = display_problem()
    if problem:
        print(f"scale-render view: {problem}", file=sys.stderr)
        return 2
    if args.size < 64 or args.size % 16:
        raise InputError("--size", f"expected a multiple of 16 of at least 64, got {args.size}")
    if not args.cache_mb >= 0:
        raise InputError("--cache-mb", f"expected 0 or more megabytes, got {args.cache_mb:g}")
    return run_viewer(
        ViewerOptions(
            motion=args.motion or str(DEFAULT_MOTION),
            outfit=args.outfit,
            scale_run=args.scale_run,
            renderer_run=args.renderer_run,
            mode=args.mode,
            size=args.size,
            fps=args.fps,
            screenshot_dir=args.screenshot_dir,
            window=args.window,
            cache_mb=args.cache_mb,
            look_ahead=default_look_ahead() if args.look_ahead is None else args.look_ahead,
            draw_points=not args.read_back,
        )
    )
