"""What ``scale-render render`` draws (:class:`RenderConfig`) and its modes, apart from the
renderer so that the command line reads them without importing torch."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from scale_render.errors import InputError

MODES = ("neural", "points", "normals", "patches", "mesh", "body")

SPLAT_MODES = ("points", "normals", "patches", "body")
"""The modes that are coloured points alone (no network, no mesh): a GL window can draw them itself."""
DEFAULT_OUTFIT = "blazerlong"


@dataclass
class RenderConfig:
    """What ``scale-render render`` draws.

    Attributes:
        motion: motion file. out: output .mp4 (None: frames only, with ``frames_dir``); with
            several modes, they sit side by side in it (a grid).
        outs: instead of ``out``, one .mp4 per mode (in the order of ``modes``): the clip is posed
            and dressed once per frame for all of them.
        outfit: a shipped SCALE model (None: ``DEFAULT_OUTFIT``); with ``scale_run``, the outfit
            of a multi-outfit run or a blend 'A:0.5,B:0.5' (:mod:`scale_render.outfit_choice`;
            None: its first), ignored by a single-outfit run. scale_run: a SCALE run folder.
        renderer_run: a renderer run folder (default: the shipped one).
        modes: one mode, or several (side by side in ``out``, or one each in ``outs``).
        size: image side. fps: video frame rate (the motion is resampled to it).
        turntable: seconds per camera turn (0: fixed camera). frames: (start, stop) at ``fps``.
        raster: auto, gl or cpu. frames_dir: also write PNG frames there. device: cpu or cuda.
        elevation: camera elevation in degrees.
        neural_size: 0 (default): the renderer network paints natively at ``size``, on SCALE's
            points upsampled with the image area (``neural.native_density``; points, normals and
            patches modes get the same points). N: it paints at N² on the model's own points
            and the result is upsampled to ``size`` (the fast path; never larger than ``size``).
        bf16: run SCALE and the renderer network under bfloat16 autocast.
    """

    motion: str
    out: str | None = None
    outs: list[str] | None = None
    outfit: str | None = None
    scale_run: str | None = None
    renderer_run: str | None = None
    modes: list[str] = field(default_factory=lambda: ["neural"])
    size: int = 512
    fps: float = 30.0
    turntable: float = 8.0
    frames: tuple[int, int] | None = None
    raster: str = "auto"
    frames_dir: str | None = None
    device: str = "cpu"
    elevation: float = 8.0
    neural_size: int = 0
    bf16: bool = False

    def __post_init__(self) -> None:
        from scale_render.outfit_choice import check_outfit_flag

        check_outfit_flag(self.outfit, self.scale_run)
        for mode in self.modes:
            if mode not in MODES:
                raise InputError("--mode", f"expected one of {', '.join(MODES)}, got '{mode}'")
        if not MIN_SIZE <= self.size <= MAX_SIZE or self.size % 16:
            raise InputError("--size", f"expected a multiple of 16 from {MIN_SIZE} to {MAX_SIZE}, got {self.size}")
        if self.neural_size and (not MIN_SIZE <= self.neural_size <= MAX_SIZE or self.neural_size % 16):
            raise InputError(
                "--neural-size", f"expected 0 or a multiple of 16 from {MIN_SIZE} to {MAX_SIZE}, got {self.neural_size}"
            )
        if self.outs is not None:
            if self.out is not None:
                raise InputError("--out", "give one video for all modes (a grid) or one per mode, not both")
            if len(self.outs) != len(self.modes) or len(set(self.modes)) != len(self.modes):
                raise InputError("--out", f"expected one video per mode ({' '.join(self.modes)}), got {len(self.outs)}")
            if len({str(Path(o).resolve()) for o in self.outs}) != len(self.outs):
                raise InputError("--out", f"expected a different file for each mode, got {' '.join(self.outs)}")
        if self.out is None and not self.outs and self.frames_dir is None:
            raise InputError("--out", "give an output video (or --frames-dir for PNG frames)")
        for out in self.videos_out():
            if Path(out).suffix.lower() != ".mp4":
                raise InputError("--out", f"expected a .mp4 file name, got '{out}'")
        for flag, value, low, high in (
            ("--fps", self.fps, *FPS_RANGE),
            ("--turntable", self.turntable, *TURNTABLE_RANGE),
            ("--elevation", self.elevation, -89.0, 89.0),
        ):
            if not (math.isfinite(value) and low <= value <= high):  # NaN fails every comparison
                raise InputError(flag, f"expected a number from {low:g} to {high:g}, got {value}")

    def videos_out(self) -> list[str]:
        """The videos this render writes (``out``, else ``outs``; none for frames only)."""
        return list(self.outs) if self.outs else [self.out] if self.out else []

    def outputs(self) -> list[tuple[list[str], str | None]]:
        """What each output shows: (modes side by side, video path or None for frames only)."""
        if self.outs:
            return [([mode], out) for mode, out in zip(self.modes, self.outs)]
        return [(list(self.modes), self.out)]


MIN_SIZE, MAX_SIZE = 64, 4096
"""Image sides ``render`` accepts (4096²: a 48 MB frame; beyond that a typo, not a wish)."""
FPS_RANGE = (1e-3, 240.0)
"""Frame rates (frames/s) a video or motion may be resampled to."""
TURNTABLE_RANGE = (0.0, 1e6)
"""Seconds per camera turn (0: a fixed camera)."""
