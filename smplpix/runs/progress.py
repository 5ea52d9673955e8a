"""Progress bars that suit where they are read: a live bar in a terminal, plain lines in a log.

tqdm redraws its bar with ``\\r`` on every update. In a terminal that is one line that moves; in a
log file (CI, ``nohup``, a scheduler) it is one line per frame glued together, kilobytes of it.
When the stream is not a terminal, :func:`progress_bar` prints one plain line (``\\n``-ended) at most
every :data:`LOG_SECONDS`, or every tenth of the total, whichever comes first, and the final state.
"""

from __future__ import annotations

import sys
import time
from typing import IO, Iterable

LOG_SECONDS = 10.0
"""Seconds between two lines of a bar that writes to a log."""
LOG_FORMAT = "{desc}: {percentage:3.0f}% {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}, {rate_fmt}{postfix}]"
"""A log's line (a ``bar_format`` given by the caller loses its ``|{bar}|`` there)."""


class _LogLines:
    """A file for tqdm that turns its ``\\r`` redraws into lines, at most one per interval or tenth.

    tqdm writes ``\\r`` + status (and, on close, a newline); the bar calls :meth:`flush_line`
    with its progress so that this file knows whether a tenth has passed.
    """

    def __init__(self, stream: IO[str], total: float | None):
        self.stream = stream
        self.total = total
        self.last_time = -float("inf")
        self.last_tenth = -1
        self.last_n: float | None = None
        self.pending = ""

    def write(self, text: str) -> int:
        status = text.replace("\r", "").strip("\n")
        if status.strip():
            self.pending = status
        return len(text)

    def emit(self, n: float, force: bool = False) -> None:
        if not self.pending or (force and n == self.last_n):
            return
        now = time.monotonic()
        tenth = int(10 * n / self.total) if self.total else -1
        if force or now - self.last_time >= LOG_SECONDS or tenth > self.last_tenth:
            self.stream.write(self.pending + "\n")
            self.stream.flush()
            self.last_time, self.last_tenth, self.last_n, self.pending = now, tenth, n, ""

    def flush(self) -> None:
        pass


def is_terminal(stream: IO[str]) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # closed or foreign streams
        return False


def progress_bar(iterable: Iterable | None = None, *, stream: IO[str] | None = None, **options):
    """``tqdm(iterable, **options)`` on ``stream`` (default stderr): a live bar in a terminal, else
    plain lines at most every :data:`LOG_SECONDS` or tenth of ``total`` (see the module docstring).

    ``options`` are tqdm's (``total``, ``desc``, ``unit``, ``disable``, ``initial``, ``bar_format``, ...).
    """
    from tqdm import tqdm

    stream = stream or sys.stderr
    if is_terminal(stream):
        return tqdm(iterable, file=stream, dynamic_ncols=True, **options)
    total = options.get("total")
    if total is None and iterable is not None and hasattr(iterable, "__len__"):
        total = len(iterable)
    lines = _LogLines(stream, total)

    class _LogBar(tqdm):
        def display(self, msg=None, pos=None):
            super().display(msg, pos)
            lines.emit(self.n, force=self.n == self.total)
            return True

        def close(self):
            if self.disable:
                return
            super().close()  # its last display has been emitted; the rest is tqdm's newline
            lines.emit(self.n, force=True)

    # a log gets no bar drawing (a row of hashes there)
    options["bar_format"] = options["bar_format"].replace("|{bar}|", "") if "bar_format" in options else LOG_FORMAT
    # mininterval 0: every update reaches _LogLines, which decides which become lines
    return _LogBar(iterable, file=lines, mininterval=0, miniters=1, **options)
