"""Painting through a :class:`viewer.cache.FrameCache`: SCALE's output of each frame is kept
compactly, so a frame seen before (same pose edit) is painted without running SCALE again.

:class:`CachedPainter` is the renderer's own :class:`~scale_render.render.FramePainter`
(one way of painting each mode); only its SCALE step, :meth:`FramePainter.dress`, is answered
from the cache.
"""

from __future__ import annotations

import threading
from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np
import torch

from scale_render.infer import DressedBodies
from scale_render.render import FramePainter
from viewer.cache import FrameCache


@dataclass
class CompactDressed:
    """One frame's SCALE output in about a third of its float32 size.

    Points are stored as float16 offsets from their centroid (``origin``), so their precision
    (~0.5 mm within a metre) does not depend on how far the body walked.
    """

    origin: np.ndarray  # 3 float32: the centroid of the points
    offsets: np.ndarray  # P×3 float16: points − origin
    normals: np.ndarray | None  # P×3 float16
    colors: np.ndarray | None  # P×3 float16 in [0, 1]
    patch_index: np.ndarray  # P int16 (int32 past 32767 patches)

    @classmethod
    def of(cls, dressed: DressedBodies) -> CompactDressed:
        """The first (only) body of ``dressed``, compacted."""
        points = dressed.points[0].detach().float().cpu().numpy()
        origin = points.mean(0).astype(np.float32)
        patch_index = dressed.patch_index.cpu().numpy()
        index_type = np.int16 if patch_index.max(initial=0) < np.iinfo(np.int16).max else np.int32
        return cls(
            origin=origin,
            offsets=(points - origin).astype(np.float16),
            normals=half(dressed.normals),
            colors=half(dressed.colors),
            patch_index=patch_index.astype(index_type),
        )

    @property
    def nbytes(self) -> int:
        arrays = (self.origin, self.offsets, self.normals, self.colors, self.patch_index)
        return sum(a.nbytes for a in arrays if a is not None)

    def expand(self, vertices: torch.Tensor) -> DressedBodies:
        """Back to a one-body :class:`DressedBodies` (float32) on the posed body ``vertices`` (1×V×3)."""
        points = torch.from_numpy(self.offsets.astype(np.float32) + self.origin)
        return DressedBodies(
            points=points[None],
            normals=full(self.normals),
            colors=full(self.colors),
            patch_index=torch.from_numpy(self.patch_index.astype(np.int64)),
            vertices=vertices,
        )


def half(values: torch.Tensor | None) -> np.ndarray | None:
    """The first body of B×P×3 ``values`` as float16 (None stays None)."""
    return None if values is None else values[0].detach().float().cpu().numpy().astype(np.float16)


def full(values: np.ndarray | None) -> torch.Tensor | None:
    """P×3 float16 → 1×P×3 float32 tensor (None stays None)."""
    return None if values is None else torch.from_numpy(values.astype(np.float32))[None]


class CachedPainter(FramePainter):
    """A :class:`FramePainter` whose SCALE step (:meth:`dress`) goes through a :class:`FrameCache`.

    A miss returns the compacted result too, so a frame looks the same on every pass.
    """

    def __init__(self, config, scale_run, rasteriser, timings: dict[str, float], cache: FrameCache, network=None):
        super().__init__(config, scale_run, rasteriser, timings, network)
        self.cache = cache
        self.key: Hashable | None = None  # the frame being painted; None: do not cache
        self.look_ahead: LookAhead | None = None  # set by a LookAhead dressing for this painter

    def dress(self, posed) -> DressedBodies:
        if self.key is not None and self.look_ahead is not None:
            self.look_ahead.finish(self.key)  # being dressed ahead already: wait rather than do it twice
        cached = self.cache.get(self.key) if self.key is not None else None
        if cached is None:
            cached = CompactDressed.of(super().dress(posed))
            if self.key is not None:
                self.cache.put(self.key, cached)
        return cached.expand(posed.vertices)

    def paint_frame(self, key: Hashable, pose: np.ndarray, trans: np.ndarray, camera, mode: str) -> torch.Tensor:
        """The image (H×W×3 in [0, 1]) of one ``mode`` of a frame identified by ``key`` (e.g.
        (frame index, pose-edit digest)), its SCALE output cached under that key."""
        self.key = key
        try:
            return self.paint(pose, trans, camera, [mode])[mode]
        finally:
            self.key = None

    def splat_frame(self, key: Hashable, pose: np.ndarray, trans: np.ndarray, camera, mode: str):
        """What a splat mode draws of a frame (points, colours, radius; see ``FramePainter.splat``),
        for a window that draws them itself; SCALE's output is cached as for :meth:`paint_frame`."""
        self.key = key
        try:
            posed, dressed = self.pose_and_dress(pose, trans, dress=mode != "body")
            return self.splat(mode, posed, dressed, camera)
        finally:
            self.key = None


class LookAhead:
    """Dresses the frames the window will show next in a background thread, into the painter's
    cache, while the window shows this one: SCALE's work of the next frame overlaps the
    rasterising and drawing of this one, and a paused clip fills the cache ahead of the playhead.

    torch and the decoder kernel release the GIL while they compute, and every call allocates its
    own buffers, so the thread dresses beside the window's own paints. Each request replaces the
    last (the playhead moved on); frames already cached are skipped; a frame the window needs
    while the thread dresses it is waited for (:meth:`finish`), not dressed twice; a failure is
    left for the window's own paint of that frame to report.
    """

    def __init__(self, painter: CachedPainter):
        self.painter = painter
        self.dressed = 0  # frames the thread put in the cache
        self._current: Hashable | None = None  # the key of the frame it is dressing now
        painter.look_ahead = self
        self._wanted: list[tuple[Hashable, np.ndarray, np.ndarray]] = []
        self._changed = threading.Condition()
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="scale-render look-ahead", daemon=True)
        self._thread.start()

    def want(self, frames: list[tuple[Hashable, np.ndarray, np.ndarray]]) -> None:
        """Dress these (key, pose 24×3, trans 3) next, in order, unless already cached."""
        with self._changed:
            self._wanted = [frame for frame in frames if frame[0] not in self.painter.cache]
            self._changed.notify_all()

    def idle(self) -> bool:
        """Whether nothing is left to dress."""
        with self._changed:
            return not self._wanted and self._current is None

    def _run(self) -> None:
        while True:
            with self._changed:
                while not self._wanted and not self._stopped:
                    self._changed.wait()
                if self._stopped:
                    return
                key, pose, trans = self._wanted.pop(0)
                if key in self.painter.cache:
                    continue
                self._current = key
            try:
                posed = self.painter.body.pose_numpy(pose[None], trans[None])
                compact = CompactDressed.of(FramePainter.dress(self.painter, posed))
            except Exception:  # noqa: BLE001 (the window's paint of this frame reports it)
                compact = None
            with self._changed:
                if compact is not None:
                    self.painter.cache.put(key, compact)
                    self.dressed += 1
                self._current = None
                self._changed.notify_all()

    def finish(self, key: Hashable, timeout: float = 60.0) -> None:
        """Return once the thread is not dressing ``key`` (at once if it is not)."""
        with self._changed:
            self._changed.wait_for(lambda: self._current != key, timeout=timeout)

    def close(self) -> None:
        """Stop the thread (after the frame it is dressing, if any)."""
        with self._changed:
            self._stopped = True
            self._changed.notify_all()
        self._thread.join(timeout=30)
        self.painter.look_ahead = None
