"""Files of a run, written so that none is ever half-written: atomic writes, images, configs."""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path
from typing import Any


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
    """The ``config.json`` of a run as a dict (``FileNotFoundError`` when missing)."""
    return json.loads((Path(run) / "config.json").read_text())
