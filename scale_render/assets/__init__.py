"""Files the product ships: real CMU motion clips (free for research and commercial use) and the
trained models (``models/<outfit>/`` SCALE, ``models/multi_outfit/`` one SCALE model for
several outfits, ``models/renderer/`` the neural renderer)."""

import json
from pathlib import Path

ASSETS = Path(__file__).resolve().parent
DEFAULT_MOTION = ASSETS / "motion" / "131_01.bvh"
"""The default clip: CMU subject 131 'start walk stop' (see motion/LICENSE.txt)."""
MODELS = ASSETS / "models"
MULTI_OUTFIT = "multi_outfit"
"""The folder (and ``--scale-run`` name) of the shipped multi-outfit SCALE model."""


def shipped_outfits() -> list[str]:
    """The outfits with a shipped single-outfit SCALE model (every model folder but the
    renderer's and the multi-outfit model's)."""
    return (
        sorted(
            p.name
            for p in MODELS.iterdir()
            if p.name not in ("renderer", MULTI_OUTFIT) and (p / "model.safetensors").exists()
        )
        if MODELS.exists()
        else []
    )


def shipped_multi_outfits() -> list[str]:
    """The outfits of the shipped multi-outfit model, in code order ([] when none is shipped);
    read from its config without loading anything."""
    folder = MODELS / MULTI_OUTFIT
    if not (folder / "model.safetensors").exists():
        return []
    return list(json.loads((folder / "config.json").read_text())["model"]["outfits"])


def shipped_scale_model(name: str) -> Path | None:
    """The folder of the shipped SCALE model ``name`` (an outfit's, or :data:`MULTI_OUTFIT`),
    None when there is none."""
    if name == MULTI_OUTFIT:
        return MODELS / name if shipped_multi_outfits() else None
    return MODELS / name if name in shipped_outfits() else None


def shipped_model_for(choice: dict[str, float]) -> Path | None:
    """The shipped SCALE model that dresses in ``choice`` (outfit name → weight): one outfit's
    own model where it has one, else the multi-outfit model when it holds every outfit named."""
    if len(choice) == 1 and next(iter(choice)) in shipped_outfits():
        return MODELS / next(iter(choice))
    if choice and set(choice) <= set(shipped_multi_outfits()):
        return MODELS / MULTI_OUTFIT
    return None
