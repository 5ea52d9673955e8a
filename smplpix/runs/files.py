"""Files of a run, written so that none is ever half-written: atomic writes, images, configs."""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path
from typing import Any

_UMASK = os.umask(0o022)
os.umask(_UMASK)


def atomic_write(path: str | Path, write) -> None:
    """Call ``write(tmp)`` on a fresh temporary path beside ``path``, flush it to disk, then rename
    it into place: ``path`` never holds a half-written file, and a crash leaves no stray temporary.
    Every file the project writes goes through here (the one exception, the video writer, streams
    through ffmpeg into its own partial file and renames it the same way)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; the file gets the mode any new file would
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


def save_image(image, path: str | Path) -> None:
    """An H×W×3 uint8 array (or a PIL image) to ``path`` atomically, the format from its suffix (PNG by default)."""
    from PIL import Image

    path = Path(path)
    picture = image if isinstance(image, Image.Image) else Image.fromarray(image)
    fmt = {"jpg": "JPEG", "jpeg": "JPEG"}.get(path.suffix.lstrip(".").lower(), path.suffix.lstrip(".").upper() or "PNG")
    atomic_write(path, lambda tmp: picture.save(tmp, format=fmt))


def save_config(run: Path, config: Any) -> None:
    """``config.json`` of a dataclass config (nested dataclasses become nested objects)."""
    atomic_write_text(Path(run) / "config.json", json.dumps(dataclasses.asdict(config), indent=2, sort_keys=True))


def load_config_dict(run: Path) -> dict:
    """The ``config.json`` of a run as a dict (``FileNotFoundError`` when missing; a file that is
    not a JSON object raises :class:`~smplpix.errors.RunError`)."""
    from smplpix.errors import RunError

    path = Path(run) / "config.json"
    try:
        values = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise RunError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(values, dict):
        raise RunError(f"{path}: expected a JSON object of settings, got {type(values).__name__}")
    return values


RESUMABLE_CHANGES = ("epochs", "max_minutes", "threads", "checkpoint_minutes", "device", "eval_minutes")
"""Settings a resumed run may change (a longer run, another budget, other threads); every other
setting is the run's own, from its ``config.json``."""


def resumed_settings(run: Path, given: dict, upgrade=None) -> dict:
    """The saved settings of ``run`` with the ``given`` ones applied where a resume may change
    them (:data:`RESUMABLE_CHANGES`, each change printed); a given value that contradicts another
    saved setting raises :class:`~smplpix.errors.RunError` naming the field. ``upgrade``: brings
    a config saved by an older version to today's form first (``dict -> dict``), so that the
    same setting written the old way is no contradiction."""
    from smplpix.errors import RunError

    if not (Path(run) / "config.json").exists():
        raise RunError(f"{run}: no run to resume here (no config.json)")
    saved = load_config_dict(run)
    if upgrade is not None:
        saved = upgrade(saved)
    for key, value in given.items():
        if key in RESUMABLE_CHANGES:
            if saved.get(key) != value:
                print(f"resume: {key} {saved.get(key)!r} → {value!r}", flush=True)
                saved[key] = value
        elif key in saved and saved[key] != (  # nested settings (``model``) are given in part
            {**saved[key], **value} if isinstance(value, dict) and isinstance(saved[key], dict) else value
        ):
            raise RunError(
                f"{Path(run) / 'config.json'}: {key} is {saved[key]!r}, the command asks for {value!r}; "
                f"a resumed run keeps its settings (it may change: {', '.join(RESUMABLE_CHANGES)})"
            )
    return saved
