"""Where the project keeps data it builds once (the compact Anny model): ``$SCALE_RENDER_CACHE``."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache root: ``$SCALE_RENDER_CACHE`` or ``~/.cache/scale_render``."""
    root = os.environ.get("SCALE_RENDER_CACHE")
    return Path(root).expanduser() if root else Path.home() / ".cache" / "scale_render"
