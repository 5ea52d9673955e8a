"""The three built-in outfits (stand-ins for CAPE's): fitted garments plus simulated cloth.

* ``shortlong``: striped T-shirt over denim trousers, fitted (:class:`ShortLong`).
* ``blazerlong``: a checked jacket with long sleeves over trousers; below the hip line the jacket
  hangs as simulated cloth (a short stiff tube pinned where the fitted part ends), so its hem
  does not follow the thighs.
* ``skirt``: a fitted polka-dot top and a simulated mid-length skirt that swings and lags with
  the motion and collides with the legs.
"""

from __future__ import annotations

import torch

from scale_render.body.base import BodyModel, PosedBody
from scale_render.errors import InputError
from scale_render.synth.cloth import ClothSim, jacket_hem, skirt
from scale_render.synth.garments import TROUSERS, TSHIRT, Checks, FittedTop, JacketTopLong, Stripes, TightOutfit
from scale_render.synth.outfit import Outfit, SurfacePiece

OUTFITS = ("shortlong", "blazerlong", "skirt")


class ShortLong(TightOutfit):
    """A striped T-shirt over denim trousers (like CAPE's "shortlong")."""

    name = "shortlong"
    designs = (TROUSERS, TSHIRT)


class SimulatedLayer:
    """A hanging tube of cloth driven through each sequence by :class:`ClothSim`."""

    def __init__(self, body: BodyModel, tube, pattern, fps: float = 30.0):
        self.body, self.tube, self.pattern, self.fps = body, tube, pattern, fps
        self.sim: ClothSim | None = None

    def start(self, poses: torch.Tensor, trans: torch.Tensor, fps: float) -> None:
        self.sim = ClothSim(self.body, self.tube, fps=fps)
        self.sim.reset(poses[0], trans[0])
        self.first = True

    def piece(self, posed: PosedBody) -> SurfacePiece:
        if self.sim is None:
            raise RuntimeError("start_sequence must be called before dress")
        if not self.first:  # reset() leaves the cloth settled on the first frame
            self.sim.step(posed, 0)
        self.first = False
        vertices, faces, material_uv = self.sim.mesh()
        return SurfacePiece(self.tube.name, vertices.clone(), faces, material_uv, self.pattern)


class BlazerLong(Outfit):
    """Jacket top + trousers (fitted) + the jacket's simulated lower part."""

    name = "blazerlong"

    def __init__(self, body: BodyModel):
        super().__init__(body)
        self.fitted = JacketTopLong(body)
        tube = jacket_hem(
            body, waist_height=self.fitted.hem_attach_height, waist_clearance=self.fitted.hem_attach_offset
        )
        self.hem = SimulatedLayer(body, tube, Checks())

    def start_sequence(self, poses, trans, fps) -> None:
        self.hem.start(poses, trans, fps)

    def dress(self, posed: PosedBody, frame: int) -> list[SurfacePiece]:
        return self.fitted.dress(posed, frame) + [self.hem.piece(posed)]


class Skirt(Outfit):
    """Fitted top + a simulated skirt over bare legs."""

    name = "skirt"

    def __init__(self, body: BodyModel):
        super().__init__(body)
        self.top = FittedTop(body)
        self.skirt = SimulatedLayer(
            body, skirt(body), Stripes(ground=(0.16, 0.30, 0.22), stripe=(0.93, 0.85, 0.55), period=0.05, width=0.012)
        )

    def start_sequence(self, poses, trans, fps) -> None:
        self.skirt.start(poses, trans, fps)

    def dress(self, posed: PosedBody, frame: int) -> list[SurfacePiece]:
        return self.top.dress(posed, frame) + [self.skirt.piece(posed)]


def make_outfit(name: str, body: BodyModel) -> Outfit:
    """The built-in outfit by name."""
    if name == "shortlong":
        return ShortLong(body)
    if name == "blazerlong":
        return BlazerLong(body)
    if name == "skirt":
        return Skirt(body)
    raise InputError("--outfit", f"unknown outfit '{name}': expected one of {', '.join(OUTFITS)}")
