"""The viewer's frame cache: an LRU bounded in bytes, and SCALE's output kept and replayed through it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from scale_render.render import load_render_scale_run
from scale_render.render_config import DEFAULT_OUTFIT
from viewer.cache import FrameCache
from viewer.painting import CachedPainter, CompactDressed
from viewer.state import ViewState, rotate_joint


@dataclass
class Block:
    nbytes: int


def test_it_evicts_the_least_recently_used_to_stay_within_its_bytes():
    cache = FrameCache(max_bytes=100)
    for frame in range(3):
        cache.put((frame, b""), Block(40))
    assert len(cache) == 2 and cache.used_bytes == 80 and (0, b"") not in cache  # the oldest went
    assert cache.get((1, b"")) is not None  # 1 is now the most recently used
    cache.put((3, b""), Block(40))
    assert (1, b"") in cache and (2, b"") not in cache
    cache.put((4, b""), Block(101))  # larger than the whole budget: not kept, nothing evicted
    assert (4, b"") not in cache and cache.used_bytes == 80
    cache.put((1, b""), Block(10))  # replacing a value frees its old bytes
    assert cache.used_bytes == 50


def test_it_counts_hits_and_misses_and_clears():
    cache = FrameCache(max_bytes=1000)
    cache.put("a", Block(10))
    assert cache.get("a") is not None and cache.get("b") is None
    assert (cache.hits, cache.misses, cache.hit_rate()) == (1, 1, 0.5)
    cache.clear()
    assert len(cache) == 0 and cache.used_bytes == 0 and cache.get("a") is None
    with pytest.raises(ValueError, match="negative"):
        FrameCache(-1)


@pytest.fixture(scope="module")
def scale_run():
    return load_render_scale_run(DEFAULT_OUTFIT, None)


def posed_frame(scale_run, state: ViewState):
    pose = np.zeros((24, 3), dtype=np.float32)
    pose[16] = [0.0, 0.0, -1.2]  # left shoulder down: an arm along the body
    pose = rotate_joint(pose, state.pose_offsets)
    return scale_run.body.pose_numpy(pose[None], np.array([[3.0, 0.0, 1.0]], dtype=np.float32))


def test_a_frame_seen_before_replays_from_the_cache_and_a_pose_edit_misses(scale_run):
    from scale_render.render_config import RenderConfig
    from smplpix.raster_select import CPURasteriser

    cache = FrameCache(max_bytes=64 * 2**20)
    config = RenderConfig(motion="", frames_dir=".", modes=["points"], size=128)
    painter = CachedPainter(config, scale_run, CPURasteriser(), {}, cache)
    state = ViewState()
    posed = posed_frame(scale_run, state)
    fresh = scale_run.dress_posed(posed, per_patch=painter.per_patch)

    painter.key = (0, state.pose_edit_key())
    first = painter.dress(posed)
    again = painter.dress(posed)
    assert (cache.hits, cache.misses, len(cache)) == (1, 1, 1)
    assert torch.equal(first.points, again.points)  # the same picture on every pass
    # float16 offsets from the centroid: sub-millimetre, though the body stands 3 m from the origin
    assert (first.points - fresh.points).abs().max() < 1e-3
    assert torch.equal(first.patch_index, fresh.patch_index) and first.patch_index.dtype == torch.int64
    assert (first.normals - fresh.normals).abs().max() < 1e-2 and (first.colors - fresh.colors).abs().max() < 1e-2
    assert cache.used_bytes == CompactDressed.of(fresh).nbytes < fresh.points.numel() * 4 * 2.5

    state.set_joint_rotation(16, [0.0, 0.0, 60.0])  # an edit: another key, SCALE runs again
    edited = posed_frame(scale_run, state)
    painter.key = (0, state.pose_edit_key())
    moved = painter.dress(edited)
    assert (cache.hits, cache.misses, len(cache)) == (1, 2, 2)
    assert (moved.points - first.points).abs().max() > 0.1  # the arm moved
    painter.key = None  # no frame identity: SCALE runs and nothing is kept
    painter.dress(posed)
    assert (cache.hits, cache.misses, len(cache)) == (1, 2, 2)


def test_the_look_ahead_thread_dresses_the_next_frames_into_the_cache(scale_run):
    import time

    from scale_render.render_config import RenderConfig
    from smplpix.raster_select import CPURasteriser
    from viewer.painting import LookAhead

    cache = FrameCache(max_bytes=64 * 2**20)
    config = RenderConfig(motion="", frames_dir=".", modes=["points"], size=128)
    painter = CachedPainter(config, scale_run, CPURasteriser(), {}, cache)
    state = ViewState()
    poses = np.zeros((3, 24, 3), dtype=np.float32)
    poses[:, 16, 2] = [-1.2, -0.6, 0.0]  # the left arm rises frame by frame
    trans = np.array([0.0, 0.0, 1.0], dtype=np.float32)
    look_ahead = LookAhead(painter)
    try:
        look_ahead.want([((i, state.pose_edit_key()), poses[i], trans) for i in range(3)])
        deadline = time.monotonic() + 120
        while not look_ahead.idle() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert look_ahead.dressed == 3 and len(cache) == 3
        # the window's own paint of frame 2 is now a hit, with what it would have computed itself
        painter.key = (2, state.pose_edit_key())
        posed = scale_run.body.pose_numpy(poses[2][None], trans[None])
        cached = painter.dress(posed)
        assert cache.hits == 1
        fresh = scale_run.dress_posed(posed, per_patch=painter.per_patch)
        assert (cached.points - fresh.points).abs().max() < 1e-3
        look_ahead.want([((0, state.pose_edit_key()), poses[0], trans)])  # cached already: skipped
        time.sleep(0.2)
        assert look_ahead.dressed == 3
    finally:
        look_ahead.close()
    assert not look_ahead._thread.is_alive()
