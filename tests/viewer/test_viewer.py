"""The viewer opens a real window under Xvfb; keys (sent with xdotool) take screenshots and switch modes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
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
        ["Xvfb", f":{number}", "-screen", "0", "800x600x24", "-nolisten", "tcp"],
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


def test_window_screenshots_and_mode_switch(display, tmp_path):
    shots = tmp_path / "shots"
    viewer = subprocess.Popen(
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
        env={**os.environ, "DISPLAY": display},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        window = wait_for(lambda: xdotool(display, "search", "--name", "scale-render view").split("\n")[0], 90)
        assert window, "no window appeared"
        time.sleep(2)  # a few frames painted
        xdotool(display, "key", "--window", window, "space")  # pause: both shots show the same frame
        time.sleep(1)
        xdotool(display, "key", "--window", window, "p")
        assert wait_for(lambda: len(list(shots.glob("*.png"))) == 1, 30)
        xdotool(display, "key", "--window", window, "2")  # normals
        time.sleep(2)
        xdotool(display, "key", "--window", window, "p")
        assert wait_for(lambda: len(list(shots.glob("*.png"))) == 2, 30)
        xdotool(display, "key", "--window", window, "Escape")
        viewer.wait(timeout=30)
    finally:
        if viewer.poll() is None:
            viewer.kill()
        output = viewer.communicate()[0]
    first, second = (np.asarray(Image.open(p)).astype(int) for p in sorted(shots.glob("*.png")))
    body = slice(40, None)  # below the text overlay
    assert (first[body].max(-1) > 40).mean() > 0.02, output  # a body is drawn
    assert np.abs(first[body] - second[body]).mean() > 2.0  # points → normals changed the picture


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
