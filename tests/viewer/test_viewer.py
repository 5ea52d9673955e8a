"""The viewer opens a real window under Xvfb; keys and clicks on its panels (sent with xdotool) take
screenshots, switch modes and camera presets, scrub the timeline, record a video and open files."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.clips import clip_path

pytestmark = pytest.mark.skipif(
    not (shutil.which("Xvfb") and shutil.which("xdotool")), reason="needs Xvfb and xdotool (make test installs them)"
)


@pytest.fixture
def display():
    for number in range(91, 120):
        if not Path(f"/tmp/.X11-unix/X{number}").exists() and not Path(f"/tmp/.X{number}-lock").exists():
            break
    server = subprocess.Popen(
        ["Xvfb", f":{number}", "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    for _ in range(100):
        if Path(f"/tmp/.X11-unix/X{number}").exists():
            break
        time.sleep(0.05)
    yield f":{number}"
    server.terminate()
    server.wait(timeout=10)


def xdotool(display: str, *args: str) -> str:
    return subprocess.run(
        ["xdotool", *args], env={**os.environ, "DISPLAY": display}, capture_output=True, text=True, timeout=20
    ).stdout.strip()


def wait_for(predicate, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.25)
    return None


class Viewer:
    """A ``scale-render view`` process on ``display``, its stdout read as it comes (trace lines on)."""

    def __init__(self, display: str, shots: Path):
        self.display = display
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "scale_render",
                "view",
                "--motion",
                str(clip_path("02_04.bvh")),
                "--size",
                "128",
                "--screenshot-dir",
                str(shots),
            ],
            env={**os.environ, "DISPLAY": display, "SCALE_RENDER_VIEW_TRACE": "1"},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        # read continuously: the per-frame trace lines would otherwise fill the pipe and block it
        threading.Thread(target=lambda: self.lines.extend(self.process.stdout), daemon=True).start()
        self.window = wait_for(lambda: xdotool(display, "search", "--name", "scale-render view").split("\n")[0], 90)

    def line(self, pattern: str, after: int = 0, timeout: float = 30, latest: bool = False) -> re.Match | None:
        """The first (``latest``: the last) output line from line ``after`` on matching ``pattern``,
        waiting for one."""

        def find():
            lines = self.lines[after:]
            for line in reversed(lines) if latest else lines:
                found = re.match(pattern, line)
                if found:
                    return found
            return None

        return wait_for(find, timeout)

    def widget_centre(self, name: str, fraction: float = 0.5) -> tuple[str, str]:
        """Where to click a control (as last laid out): ``fraction`` of the way across it, at mid-height."""
        found = self.line(rf"view: widget {name} (\d+) (\d+) (\d+) (\d+)", latest=True)  # the panel may scroll
        assert found, f"no widget {name} in {self.lines[-20:]}"
        x0, y0, x1, y1 = map(int, found.groups())
        return str(int(x0 + fraction * (x1 - x0))), str((y0 + y1) // 2)

    def key(self, name: str) -> None:
        xdotool(self.display, "key", "--window", self.window, name)

    def click(self, name: str) -> None:
        xdotool(self.display, "mousemove", "--window", self.window, *self.widget_centre(name), "click", "1")

    def screenshot(self) -> tuple[np.ndarray, int]:
        """Press P; the picture saved and the frame it shows."""
        after = len(self.lines)
        self.key("p")
        found = self.line(r"view: screenshot (\S+) \(frame (\d+),", after)
        assert found, self.lines[-20:]
        return np.asarray(Image.open(found.group(1))).astype(int), int(found.group(2))


def test_window_panels_keys_timeline_and_recording(display, tmp_path):
    viewer = Viewer(display, tmp_path / "shots")
    try:
        assert viewer.window, "no window appeared"
        assert viewer.line(r"view: painted \d+ points", timeout=60)
        viewer.key("space")  # pause: the next shots show the same frame
        time.sleep(1)
        front, paused_at = viewer.screenshot()
        viewer.click("camera back")  # a GUI button
        time.sleep(1.5)
        back, frame = viewer.screenshot()
        assert frame == paused_at
        viewer.key("2")  # keys still work after a click on the panels: normals
        time.sleep(1.5)
        normals, _ = viewer.screenshot()
        # the point-size slider, pressed near the right end of its bar: bigger splats cover more of the picture
        for fraction in (0.7, None):  # the slider is the left ~3/4 of the widget, its label the rest
            if fraction is None:
                time.sleep(1.5)
                bigger, _ = viewer.screenshot()
                fraction = 0.37  # back to the middle of its log scale: 1x
            at = viewer.widget_centre("point size", fraction)
            xdotool(
                display, "mousemove", "--window", viewer.window, *at, "mousedown", "1", "sleep", "0.3", "mouseup", "1"
            )

        start, middle = viewer.widget_centre("timeline", 0.02), viewer.widget_centre("timeline", 0.9)
        xdotool(display, "mousemove", "--window", viewer.window, *start, "mousedown", "1")
        xdotool(display, "mousemove", "--window", viewer.window, *middle, "sleep", "0.5", "mouseup", "1")
        time.sleep(1.5)
        scrubbed, scrubbed_at = viewer.screenshot()
        assert front.shape == (128, 128, 3)

        after = len(viewer.lines)
        viewer.click("record")
        assert viewer.line(r"view: recording", after)
        time.sleep(1.0)
        viewer.click("record")
        recorded = viewer.line(r"view: recorded (\S+) \((\d+) frames\)", after)
        assert recorded, viewer.lines[-20:]

        after = len(viewer.lines)
        xdotool(display, "mousemove", "--window", viewer.window, *viewer.widget_centre("path"), "click", "1")
        xdotool(display, "key", "--window", viewer.window, "End")
        xdotool(display, "type", "--window", viewer.window, "_missing.bvh")  # → .../02_04.bvh_missing.bvh
        viewer.click("open")
        refused = viewer.line(r"view: cannot open (.*)", after)
        time.sleep(1)
        still_open, _ = viewer.screenshot()  # the window stays and still paints
        viewer.key("Escape")
        viewer.process.wait(timeout=30)
    finally:
        if viewer.process.poll() is None:
            viewer.process.kill()
    output = "".join(viewer.lines[-30:])
    assert viewer.process.returncode == 0, output
    assert (front.max(-1) > 40).mean() > 0.02, output  # a body is drawn
    assert np.abs(front - back).mean() > 2.0  # the "back" preset turned the camera
    assert np.abs(back - normals).mean() > 2.0  # points → normals changed the picture
    assert (bigger.max(-1) > 40).mean() > 1.2 * (normals.max(-1) > 40).mean()  # the point-size slider
    assert scrubbed_at > 0.6 * 121 and np.abs(scrubbed - normals).mean() > 1.0  # the timeline moved the frame
    frames = list(imageio_frames(Path(recorded.group(1))))
    # about 1 s of the window's frames (paused: repainted from the last picture, so many of them)
    assert 3 <= len(frames) == int(recorded.group(2)) <= 600 and frames[0].shape == (128, 128, 3)
    assert refused and "02_04.bvh_missing.bvh" in refused.group(1) and "no such file" in refused.group(1), "".join(
        line for line in viewer.lines if "painted" not in line
    )
    assert still_open.shape == front.shape


def imageio_frames(path: Path):
    """The decoded frames of a video file."""
    import imageio.v2 as imageio

    with imageio.get_reader(str(path), format="FFMPEG") as reader:
        yield from reader


def test_without_a_display_it_says_how_to_get_one():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run(
        [sys.executable, "-m", "scale_render", "view"], env=env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "xvfb-run" in lines[0]


def test_an_unreachable_display_is_one_line():
    env = {**os.environ, "DISPLAY": ":93"}  # set, but no X server answers there
    result = subprocess.run(
        [sys.executable, "-m", "scale_render", "view", "--size", "64"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "DISPLAY=:93" in lines[0] and "xvfb-run" in lines[0], lines
