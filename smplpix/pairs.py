"""Training pairs of the renderer: an RGB-D point projection and the image it should become.

Stored compactly in one safetensors file (colours as uint8, depth as float16, masks as uint8):
a 256² pair takes 0.65 MB. Whatever made the pairs (SCALE predictions, scans, anything with
points and colours) is the caller's business: this module only sees images.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from smplpix.raster import RasterOutput
from smplpix.runs import atomic_write
from smplpix.unet import network_input

FIELDS = ("input_rgb", "input_depth", "input_mask", "target_rgb", "target_mask")


def to_uint8(rgb: torch.Tensor) -> torch.Tensor:
    """[0, 1] floats → uint8 (rounded)."""
    return (rgb.clamp(0, 1) * 255 + 0.5).to(torch.uint8)


@dataclass
class ImagePairs:
    """N pairs at one size H×W.

    Attributes:
        input_rgb: N×H×W×3 uint8. input_depth: N×H×W float16 camera z (0 empty).
        input_mask: N×H×W bool. target_rgb: N×H×W×3 uint8. target_mask: N×H×W bool (the body).
    """

    input_rgb: torch.Tensor
    input_depth: torch.Tensor
    input_mask: torch.Tensor
    target_rgb: torch.Tensor
    target_mask: torch.Tensor

    def __len__(self) -> int:
        return int(self.input_rgb.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        return int(self.input_rgb.shape[1]), int(self.input_rgb.shape[2])

    @classmethod
    def from_rasters(cls, inputs: list[RasterOutput], targets: list[RasterOutput]) -> "ImagePairs":
        return cls(
            torch.stack([to_uint8(r.rgb) for r in inputs]),
            torch.stack([r.depth.half() for r in inputs]),
            torch.stack([r.mask for r in inputs]),
            torch.stack([to_uint8(r.rgb) for r in targets]),
            torch.stack([r.mask for r in targets]),
        )

    @classmethod
    def concat(cls, parts: list["ImagePairs"]) -> "ImagePairs":
        return cls(*(torch.cat([getattr(p, f) for p in parts]) for f in FIELDS))

    def save(self, path: str | Path) -> None:
        from safetensors.torch import save_file

        tensors = {f: getattr(self, f).contiguous() for f in FIELDS}
        tensors["input_mask"] = tensors["input_mask"].to(torch.uint8)
        tensors["target_mask"] = tensors["target_mask"].to(torch.uint8)
        atomic_write(Path(path), lambda tmp: save_file(tensors, str(tmp)))

    @classmethod
    def load(cls, path: str | Path) -> "ImagePairs":
        from safetensors.torch import load_file

        t = load_file(str(path))
        return cls(t["input_rgb"], t["input_depth"], t["input_mask"].bool(), t["target_rgb"], t["target_mask"].bool())

    def batch(
        self,
        index: torch.Tensor,
        use_mask: bool = True,
        prefill: bool = False,
        generator: torch.Generator | None = None,
        crop: int = 0,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Network inputs B×C×H×W, targets B×3×H×W in [0, 1] and target masks B×H×W.

        With a ``generator`` the batch is augmented the same way on both sides: a random
        horizontal flip and a random brightness gain in [0.8, 1.2] per image. ``crop`` > 0: a
        crop×crop window of each pair (at random with a generator, else the centre), so large
        pairs train at the cost of small ones.
        """
        fields = [
            self.input_rgb[index],
            self.input_depth[index],
            self.input_mask[index],
            self.target_rgb[index],
            self.target_mask[index],
        ]
        if crop and crop < min(self.size):
            fields = crop_windows(fields, crop, generator)
        rgb, depth, mask, target, target_mask = fields
        rgb, depth, target = rgb.float() / 255, depth.float(), target.float() / 255
        if generator is not None:
            flip = torch.rand(len(index), generator=generator) < 0.5
            rgb[flip], depth[flip], mask[flip] = rgb[flip].flip(2), depth[flip].flip(2), mask[flip].flip(2)
            target[flip], target_mask[flip] = target[flip].flip(2), target_mask[flip].flip(2)
            gain = 0.8 + 0.4 * torch.rand(len(index), 1, 1, 1, generator=generator)
            rgb, target = (rgb * gain).clamp(0, 1), (target * gain).clamp(0, 1)
        return network_input(rgb, depth, mask, use_mask, prefill), target.permute(0, 3, 1, 2), target_mask


def crop_windows(fields: list[torch.Tensor], crop: int, generator: torch.Generator | None) -> list[torch.Tensor]:
    """The same crop×crop window of every field, per pair: tensors N×H×W(×C) → N×crop×crop(×C)."""
    n, h, w = fields[0].shape[:3]
    if generator is None:
        tops, lefts = [(h - crop) // 2] * n, [(w - crop) // 2] * n
    else:
        tops = torch.randint(0, h - crop + 1, (n,), generator=generator).tolist()
        lefts = torch.randint(0, w - crop + 1, (n,), generator=generator).tolist()
    return [
        torch.stack([f[i, t : t + crop, x : x + crop] for i, (t, x) in enumerate(zip(tops, lefts))]) for f in fields
    ]
