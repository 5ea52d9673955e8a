"""Painting through a :class:`viewer.cache.FrameCache`: SCALE's output of each frame is kept
compactly, so a frame seen before (same pose edit) is painted without running SCALE again.

:class:`CachedPainter` is the renderer's own :class:`~scale_render.render.FramePainter`
(one way of painting each mode); only its SCALE step, :meth:`FramePainter.dress`, is answered
from the cache.
"""

from __future__ import annotations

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

    def dress(self, posed) -> DressedBodies:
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
