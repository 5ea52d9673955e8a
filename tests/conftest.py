"""Shared fixtures: the Anny body is built once per machine (cache) and loaded once per session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

# The fuzz tests draw new examples on every run, so a developer's `make test` keeps finding bugs
# (three so far); CI runs them derandomised (HYPOTHESIS_PROFILE=ci in .ci/run), so a commit that
# passed passes again there.
settings.register_profile("ci", derandomize=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def pytest_configure(config):
    """Under ``pytest -n N`` each worker computes on one thread: N workers of torch's default
    (every core each) on an N-core machine fight over the cores, and a small training took 10×
    as long that way (a worker's subprocesses inherit the setting)."""
    if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
    workers = config.getoption("numprocesses", default=None)
    if not os.environ.get("PYTEST_XDIST_WORKER") and workers not in (None, 0, "0"):
        # the one-time body build, once, on every core, before the workers start: otherwise each
        # worker that needs the body first builds it too, side by side (2 × 1.5 GB, half the cores)
        from scale_render.body.anny_body import ensure_anny_model_data

        ensure_anny_model_data()


@pytest.fixture(scope="session")
def anny_body():
    from scale_render.body.anny_body import AnnyBody

    return AnnyBody()


@pytest.fixture(scope="session")
def cmu_clips() -> dict[str, Path]:
    """The real CMU clips (from ../shared, else the copies shipped in the package)."""
    from tests.clips import CLIP_DIR

    return {p.stem: p for p in sorted(CLIP_DIR.glob("*.bvh"))}
