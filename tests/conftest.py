"""Shared fixtures: the Anny body is built once per machine (cache) and loaded once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
MOTION_DIR = SHARED / "data" / "motion"


@pytest.fixture(scope="session")
def anny_body():
    from scale_render.body.anny_body import AnnyBody

    return AnnyBody()


@pytest.fixture(scope="session")
def cmu_clips() -> dict[str, Path]:
    """The real CMU clips (from ../shared, else the copies shipped in the package)."""
    from scale_render.assets import ASSETS

    folder = MOTION_DIR if MOTION_DIR.is_dir() else ASSETS / "motion"
    return {p.stem: p for p in sorted(folder.glob("*.bvh"))}
