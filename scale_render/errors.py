"""The error of a user's mistake with a file or a value, naming it.

Anything a user can get wrong (a corrupt motion file, a missing key, a bad flag value) raises
:class:`InputError`, a :class:`smplpix.errors.UserError` like every error a user can cause; the
CLI prints its message as one line on stderr and exits with code 2. Every other exception is a
bug and keeps its traceback.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from smplpix.errors import UserError

NPZ_ERRORS = (ValueError, OSError, EOFError, zipfile.BadZipFile, NotImplementedError)
"""What ``np.load`` of a damaged or foreign ``.npz`` raises (``NotImplementedError``: a zip
feature or version the zipfile module does not read); every reader turns them into one
:class:`InputError`."""


class InputError(UserError):
    """A problem with something the user gave us, phrased so the user can fix it.

    Args:
        source: the file (or flag) at fault, shown first in the message.
        problem: what is wrong and what was expected, e.g. ``"key 'poses': expected F×72, got 10×5"``.
    """

    def __init__(self, source: str | Path | None, problem: str):
        self.source = None if source is None else str(source)
        self.problem = problem
        super().__init__(f"{self.source}: {problem}" if self.source else problem)


def check_output(path: str | Path, flag: str, folder: bool = False) -> None:
    """Refuse, before any work, an output the user named that cannot be written: a file path
    that is a directory (or a folder path that is a file), or a place without write permission."""
    import os

    path = Path(path)
    if folder and path.exists() and not path.is_dir():
        raise InputError(flag, f"{path} is a file, expected a folder")
    if not folder and path.is_dir():
        raise InputError(flag, f"{path} is a directory, expected a file name")
    parent = path if folder and path.is_dir() else path.parent
    while not parent.exists() and parent != parent.parent:  # the first existing folder decides
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(flag, f"{parent} is a file, so {path} cannot be made")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(flag, f"{parent} is not writable")


def read_user_bytes(path: str | Path, expected: str) -> bytes:
    """The bytes of a file the user named, or an :class:`InputError` that says what went wrong.

    Args:
        expected: what the file should be, for the message (e.g. ``"a .bvh file"``).
    """
    try:
        with open(path, "rb") as f:
            return f.read()
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except IsADirectoryError:
        raise InputError(path, f"is a directory, expected {expected}") from None
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
