"""A bounded least-recently-used cache of painted frames' SCALE output, sized in bytes.

Plain Python (no torch, no window): values only need an ``nbytes`` attribute. The viewer keys
it by (frame index, pose-edit digest), so a looping clip replays frames already seen without
running SCALE again. It is safe to use from two threads (the window's and the look-ahead's).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable
from typing import Any


class FrameCache:
    """At most ``max_bytes`` of values (each with ``nbytes``), the least recently used evicted first.

    A value larger than the whole budget is not kept. ``hits`` and ``misses`` count lookups.
    """

    def __init__(self, max_bytes: int):
        if max_bytes < 0:
            raise ValueError(f"a cache size cannot be negative, got {max_bytes} bytes")
        self.max_bytes = int(max_bytes)
        self.used_bytes = 0
        self.hits = 0
        self.misses = 0
        self._entries: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._entries

    def get(self, key: Hashable) -> Any | None:
        """The value under ``key`` (now the most recently used), or None (a miss)."""
        with self._lock:
            value = self._entries.get(key)
            if value is None:
                self.misses += 1
                return None
            self._entries.move_to_end(key)
            self.hits += 1
            return value

    def put(self, key: Hashable, value: Any) -> None:
        """Keep ``value`` under ``key``, evicting the least recently used until it fits."""
        with self._lock:
            if key in self._entries:
                self.used_bytes -= self._entries.pop(key).nbytes
            if value.nbytes > self.max_bytes:
                return
            while self.used_bytes + value.nbytes > self.max_bytes:
                _, evicted = self._entries.popitem(last=False)
                self.used_bytes -= evicted.nbytes
            self._entries[key] = value
            self.used_bytes += value.nbytes

    def clear(self) -> None:
        """Forget every value (e.g. another clip was opened); the hit counts stay."""
        with self._lock:
            self._entries.clear()
            self.used_bytes = 0

    def hit_rate(self) -> float:
        """The fraction of lookups that hit (0 before any)."""
        lookups = self.hits + self.misses
        return self.hits / lookups if lookups else 0.0
