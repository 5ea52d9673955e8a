"""The renderer's configuration, apart from the network and the trainer so that it loads
without torch (the command line shows it in ``--help``): the architecture
(:class:`RendererConfig`), the loss weights (:class:`ImageLossWeights`) and a training run
(:class:`RendererTrainConfig`, saved as ``config.json``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from smplpix.errors import RunError
from smplpix.runs.config import LoopConfig


@dataclass
class RendererConfig:
    """Architecture of the renderer network.

    Attributes:
        width: channels of the first level (SMPLpix: 32). levels: number of resolutions (SMPLpix: 5).
        max_width: channel cap per level (SMPLpix: 512). use_mask: feed the coverage mask.
        prefill: also feed the pull-push filled RGB (SMPLpix: no).
        unshuffle: the UNet runs at 1/unshuffle of the image size on space-to-depth folded
            pixels (``pixel_unshuffle``), and ``pixel_shuffle`` unfolds its output: the same
            receptive field and every input pixel seen, for 1/unshuffle² of the FLOPs (SMPLpix: 1).
        in_channels: RGB + depth (+ mask) (+ filled RGB).
    """

    width: int = 16
    levels: int = 4
    max_width: int = 128
    use_mask: bool = True
    prefill: bool = True
    unshuffle: int = 2

    def __post_init__(self) -> None:
        from smplpix.runs.config import check_ranges

        limits = {"width": (1, 4096), "levels": (1, 8), "max_width": (1, 4096), "unshuffle": (1, 8)}
        try:
            check_ranges(self, limits, "renderer config", "network.")
        except RunError as err:
            raise ConfigError(str(err)) from None

    @property
    def in_channels(self) -> int:
        return 4 + int(self.use_mask) + 3 * int(self.prefill)

    @classmethod
    def smplpix(cls) -> "RendererConfig":
        """The official SMPLpix size and inputs (for comparisons)."""
        return cls(width=32, levels=5, max_width=512, prefill=False, unshuffle=1)

    @property
    def size_multiple(self) -> int:
        """Image sides must be multiples of this."""
        return self.unshuffle * 2 ** (self.levels - 1)


@dataclass
class ImageLossWeights:
    """Weights of the terms (0 switches one off)."""

    l1: float = 1.0
    ms_ssim: float = 0.5
    gradient: float = 0.5
    laplacian: float = 0.0

    def __post_init__(self) -> None:
        for name, value in dataclasses.asdict(self).items():
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"renderer config: loss.{name}: expected a weight of at least 0, got {value}")


class ConfigError(RunError):
    """A renderer config names an unknown setting or an impossible value."""


@dataclass
class RendererTrainConfig(LoopConfig):
    """A renderer training run (saved as ``config.json`` in the run folder): the loop settings of
    :class:`~smplpix.runs.LoopConfig` (``init_from``: a renderer run) plus:

    Attributes:
        pairs: the training pairs file (:class:`~smplpix.pairs.ImagePairs`). out: run folder.
        network: the architecture. loss: weights of the image loss terms.
        augment: random flips and brightness gains (drawn from the seed).
        crop: train on random crop×crop windows of the pairs (0: whole pairs): 512² pairs at
            the cost of 256² ones.
        ignore_target_holes: the loss takes the network's own colour (no gradient) at the
            target's holes (:func:`smplpix.fill.target_holes`), so it is not taught to paint the
            background where the ground-truth sample happened to leave a gap.
    """

    pairs: str = ""
    out: str = ""
    network: RendererConfig = field(default_factory=RendererConfig)
    loss: ImageLossWeights = field(default_factory=ImageLossWeights)
    augment: bool = True
    crop: int = 0
    ignore_target_holes: bool = True

    def __post_init__(self) -> None:
        from smplpix.runs.config import check_loop_values

        try:
            check_loop_values(self, "renderer config")
        except RunError as err:
            raise ConfigError(str(err)) from None
        if self.crop < 0 or self.crop % 16:
            raise ConfigError(
                f"crop: expected 0 or a positive multiple of 16 (the network halves it 4 times), got {self.crop}"
            )


def renderer_config_from_dict(values: dict) -> RendererTrainConfig:
    """Build the config from plain values (nested dicts for ``network`` and ``loss``), naming
    unknown keys and wrongly typed values."""
    from smplpix.runs.config import from_dict

    try:
        return from_dict(RendererTrainConfig, values, "renderer config")
    except RunError as err:
        raise ConfigError(str(err)) from None
