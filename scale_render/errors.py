"""The project's one error type for a user's mistake.

Anything a user can get wrong (a corrupt motion file, a missing key, a bad flag value) raises
:class:`InputError`; the CLI prints its message as one line on stderr and exits with code 2.
Every other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

from pathlib import Path


class InputError(Exception):
    """A problem with something the user gave us, phrased so the user can fix it.

    Args:
        source: the file (or flag) at fault, shown first in the message.
        problem: what is wrong and what was expected, e.g. ``"key 'poses': expected F×72, got 10×5"``.
    """

    def __init__(self, source: str | Path | None, problem: str):
        self.source = None if source is None else str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}" if self.source else problem)
