"""Files the product ships: real CMU motion clips (free for research and commercial use) and the
trained models (``models/<outfit>/`` SCALE, ``models/renderer/`` the neural renderer)."""

from pathlib import Path

ASSETS = Path(__file__).resolve().parent
DEFAULT_MOTION = ASSETS / "motion" / "131_01.bvh"
"""The default clip: CMU subject 131 'start walk stop' (see motion/LICENSE.txt)."""
