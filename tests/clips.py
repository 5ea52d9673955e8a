"""Where tests find the real CMU clips: ../shared/data/motion when present, else the package's copies."""

from pathlib import Path

from scale_render.assets import ASSETS

SHARED_MOTION = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motion"
CLIP_DIR = SHARED_MOTION if SHARED_MOTION.is_dir() else ASSETS / "motion"


def clip_path(name: str) -> Path:
    """``name`` like ``"02_04.bvh"``."""
    return CLIP_DIR / name
