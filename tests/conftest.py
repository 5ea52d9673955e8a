"""Shared fixtures: the Anny body is built once per machine (cache) and loaded once per session."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def anny_body():
    from scale_render.body.anny_body import AnnyBody

    return AnnyBody()


@pytest.fixture(scope="session")
def cmu_clips() -> dict[str, Path]:
    """The real CMU clips (from ../shared, else the copies shipped in the package)."""
    from tests.clips import CLIP_DIR

    return {p.stem: p for p in sorted(CLIP_DIR.glob("*.bvh"))}
