"""Files the product ships: real CMU motion clips (free for research and commercial use) and the
trained models (``models/<outfit>/`` SCALE, ``models/renderer/`` the neural renderer)."""

from pathlib import Path

ASSETS = Path(__file__).resolve().parent
DEFAULT_MOTION = ASSETS / "motion" / "131_01.bvh"
"""The default clip: CMU subject 131 'start walk stop' (see motion/LICENSE.txt)."""
MODELS = ASSETS / "models"


def shipped_outfits() -> list[str]:
    """The outfits with a shipped SCALE model (every model folder but the renderer's)."""
    return (
        sorted(p.name for p in MODELS.iterdir() if p.name != "renderer" and (p / "model.safetensors").exists())
        if MODELS.exists()
        else []
    )


def shipped_scale_model(name: str) -> Path | None:
    """The folder of the shipped SCALE model of outfit ``name``, None when there is none."""
    return MODELS / name if name in shipped_outfits() else None
