"""How fast the viewer starts and plays, measured in a real window under Xvfb.

    .venv/bin/python scripts/bench_viewer.py [--motion CLIP] [--size 512] [--json OUT]

Starts ``scale-render view`` on a fresh Xvfb display with ``SCALE_RENDER_VIEW_TRACE=1`` (the window
prints ``view: painted FRAME MODE MS ms cache hit|miss`` per painted frame), lets the clip play
once (SCALE runs for every frame: the first pass) and once more (every frame from the cache: the
second pass), then presses 4 (neural mode) and lets it play a while. Prints the start-up time
(process start → first painted frame; the body cache must exist, so run any command once
before), and frames per second shown on each pass. Needs Xvfb and xdotool; run it with nothing
else on the CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def free_display() -> str:
    for number in range(90, 140):
        if not Path(f"/tmp/.X11-unix/X{number}").exists() and not Path(f"/tmp/.X{number}-lock").exists():
            return f":{number}"
    raise SystemExit("bench_viewer: no free X display number")


def fps(paints: list[tuple[float, int, str]]) -> float:
    """Frames per second shown over a run of painted frames (their first to last time stamp)."""
    if len(paints) < 2:
        return 0.0
    return round((len(paints) - 1) / (paints[-1][0] - paints[0][0]), 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motion", default=str(REPO / "scale_render" / "assets" / "motion" / "02_04.bvh"))
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--neural-seconds", type=float, default=20.0)
    parser.add_argument("--look-ahead", type=int, help="view --look-ahead (default: the viewer's)")
    parser.add_argument("--read-back", action="store_true", help="view --read-back (points painted off-screen)")
    parser.add_argument("--json")
    args = parser.parse_args()
    display = free_display()
    server = subprocess.Popen(
        ["Xvfb", display, "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    time.sleep(1.0)
    env = {**os.environ, "DISPLAY": display, "SCALE_RENDER_VIEW_TRACE": "1"}
    began = time.monotonic()
    window = subprocess.Popen(
        [
            *(sys.executable, "-m", "scale_render", "view", "--motion", args.motion, "--size", str(args.size)),
            *(() if args.look_ahead is None else ("--look-ahead", str(args.look_ahead))),
            *(("--read-back",) if args.read_back else ()),
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    paints: list[tuple[float, int, str]] = []  # (seconds since start, frame, mode)

    def read() -> None:
        for line in window.stdout:
            words = line.split()
            if line.startswith("view: painted") and len(words) >= 4:
                paints.append((time.monotonic() - began, int(words[2]), words[3]))

    threading.Thread(target=read, daemon=True).start()

    def xdotool(*words: str) -> str:
        return subprocess.run(["xdotool", *words], env=env, capture_output=True, text=True).stdout.strip()

    try:
        while not paints:
            if window.poll() is not None:
                raise SystemExit("bench_viewer: the viewer exited before painting")
            time.sleep(0.1)
        frames = None
        while True:  # two passes: until the playhead has wrapped twice
            wraps = [i for i in range(1, len(paints)) if paints[i][1] < paints[i - 1][1]]
            if len(wraps) >= 2:
                frames = wraps
                break
            time.sleep(0.2)
        first, second = paints[: frames[0]], paints[frames[0] : frames[1]]
        win = xdotool("search", "--name", "scale-render view").split("\n")[0]
        xdotool("key", "--window", win, "4")
        time.sleep(args.neural_seconds)
        neural = [p for p in paints if p[2] == "neural"][1:]  # the first is the switch
        xdotool("key", "--window", win, "Escape")
        window.wait(timeout=30)
    finally:
        if window.poll() is None:
            window.kill()
        server.terminate()
    result = {
        "motion": Path(args.motion).name,
        "size": args.size,
        "look_ahead": args.look_ahead,
        "read_back": args.read_back,
        "startup_s": round(paints[0][0], 2),
        "clip_frames": len(first),
        "points_fps_first_pass": fps(first),
        "points_fps_second_pass": fps(second),
        "neural_fps": fps(neural),
    }
    from smplpix.hardware import machine_info

    result["machine"] = machine_info()
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
