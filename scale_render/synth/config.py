"""What ``scale-render synth`` generates (:class:`SynthConfig`), apart from the generator so
that the command line shows its defaults without importing torch."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class SynthConfig:
    """What ``scale-render synth`` generates.

    Attributes:
        outfit: shortlong, blazerlong or skirt.
        out: dataset folder.
        motions: motion files (any format ``load_motion`` reads).
        procedural: number of procedural motions to add.
        points: ground-truth points per frame (paper: 40,000).
        uv_res: resolution R of the positional map.
        frames_per_seq: frames per sequence (clips are cut into pieces of this length).
        fps: frame rate of the sequences.
        seed: everything random derives from it.
        test_fraction: share of sequences held out.
        scanner: keep only the surface a ring of cameras sees, as a scan would (no legs under a
            skirt, no trousers under a jacket's hem); off samples every surface, hidden or not.
    """

    outfit: str
    out: str
    motions: list[str] = field(default_factory=list)
    procedural: int = 0
    points: int = 40000
    uv_res: int = 32
    frames_per_seq: int = 64
    fps: float = 30.0
    seed: int = 0
    test_fraction: float = 0.3
    scanner: bool = True
