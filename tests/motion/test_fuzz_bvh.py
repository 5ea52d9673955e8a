"""Mutated real BVH text: the loader returns a valid Motion or raises InputError, nothing else."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scale_render.errors import InputError
from scale_render.motion import load_motion
from tests.clips import clip_path

CLIP = clip_path("02_04.bvh")
ROWS = 20


def _seed_text() -> bytes:
    """02_04.bvh cut to its HIERARCHY and first ROWS frames (Frames: adjusted): small, fast, valid."""
    lines = CLIP.read_bytes().splitlines(keepends=True)
    motion = next(i for i, line in enumerate(lines) if line.strip() == b"MOTION")
    head = lines[: motion + 1] + [b"Frames: %d\n" % ROWS] + [lines[motion + 2]]
    return b"".join(head + lines[motion + 3 : motion + 3 + ROWS])


SEED = _seed_text() if CLIP.exists() else b""

TOKENS = [
    "nan",
    "NaN",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e999",
    "0",
    "-0",
    "1e-320",
    "99999999999",
    "abc",
    "{",
    "}",
    "ROOT",
    "JOINT",
    "End",
    "Site",
    "OFFSET",
    "CHANNELS",
    "CHANNELS 7",
    "MOTION",
    "Frames:",
    "Frame Time:",
    "Xrotation",
    "Yposition",
    "Hips",
    "LeftUpLeg",
    "",
    "\x00",
    "²",
    "1_0",
    "0x10",
    "+",
    "-",
    ".",
    "e5",
    "3 Zrotation Yrotation Xrotation",
]


@st.composite
def mutation(draw, size: int):
    kind = draw(st.sampled_from(["delete", "duplicate", "replace_token", "insert_bytes", "truncate", "swap_lines"]))
    a = draw(st.integers(0, max(size - 1, 0)))
    b = draw(st.integers(a, min(size, a + draw(st.sampled_from([1, 8, 64, 512, 4096])))))
    if kind == "replace_token":
        text = draw(
            st.one_of(
                st.sampled_from(TOKENS),
                st.text(max_size=12),
                st.floats(allow_nan=True, allow_infinity=True).map(repr),
                st.integers(-(10**30), 10**30).map(str),
            )
        )
        return kind, a, b, text.encode("utf-8", "surrogatepass")
    if kind == "insert_bytes":
        return kind, a, b, draw(st.binary(min_size=1, max_size=32))
    return kind, a, b, b""


def _apply(data: bytes, mut) -> bytes:
    kind, a, b, payload = mut
    if kind == "delete":
        return data[:a] + data[b:]
    if kind == "duplicate":
        return data[:b] + data[a:b] + data[b:]
    if kind == "insert_bytes":
        return data[:a] + payload + data[a:]
    if kind == "truncate":
        return data[:a]
    if kind == "swap_lines":
        lines = data.splitlines(keepends=True)
        i, j = a % max(len(lines), 1), b % max(len(lines), 1)
        if lines:
            lines[i], lines[j] = lines[j], lines[i]
        return b"".join(lines)
    # replace_token: the whitespace-separated token starting at or after a
    start = a
    while start < len(data) and data[start : start + 1].isspace():
        start += 1
    end = start
    while end < len(data) and not data[end : end + 1].isspace():
        end += 1
    return data[:start] + payload + data[end:]


def _check_result(path: str) -> None:
    try:
        motion = load_motion(path)
    except InputError as exc:
        assert path in str(exc)
        return
    f = motion.num_frames
    assert f >= 1
    assert motion.poses.shape == (f, 24, 3) and motion.trans.shape == (f, 3)
    assert np.isfinite(motion.poses).all() and np.isfinite(motion.trans).all()
    assert motion.fps > 0 and np.isfinite(motion.fps)


def test_seed_is_valid():
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "seed.bvh"
        path.write_bytes(SEED)
        motion = load_motion(path)
    assert motion.num_frames == ROWS and motion.fps == 120.0


@settings(max_examples=200, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_bvh_is_motion_or_input_error(data):
    text = SEED
    for _ in range(data.draw(st.integers(1, 4), label="mutations")):
        text = _apply(text, data.draw(mutation(len(text)), label="mutation"))
    with tempfile.TemporaryDirectory() as d, warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy RuntimeWarning is a parser bug too
        path = str(Path(d) / "fuzz.bvh")
        Path(path).write_bytes(text)
        _check_result(path)
