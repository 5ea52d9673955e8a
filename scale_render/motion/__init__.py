"""Motion files in, canonical SMPL motions out (see :mod:`scale_render.motion.motion` for the conventions)."""

from scale_render.motion.amass import save_motion
from scale_render.motion.io import describe_motion, load_motion
from scale_render.motion.motion import Motion
from scale_render.motion.skeleton import SMPL_JOINTS

__all__ = ["Motion", "load_motion", "save_motion", "describe_motion", "SMPL_JOINTS"]
