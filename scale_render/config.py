"""The configuration of a SCALE training run: :class:`TrainConfig` (saved as ``config.json`` in
every run), the named presets and the strict builders.

It lives apart from the trainer so that whoever only loads a trained run (render, eval, the
viewer) reads its config without importing the training loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from scale_render.errors import InputError
from scale_render.model.config import LossWeights, ScaleModelConfig
from smplpix.runs.config import LoopConfig


@dataclass
class TrainConfig(LoopConfig):
    """A SCALE training run (saved as ``config.json`` in the run folder): the loop settings of
    :class:`~smplpix.runs.LoopConfig` (paper: 800 epochs at batch 16, lr 3e-4; ``init_from``: a
    run folder or a shipped outfit's name) plus:

    Attributes:
        data: packed dataset folder(s). Several: a multi-outfit model, one outfit per dataset
            (named by its meta.json ``outfit``; ``model.outfits``). A config.json of a run before
            multi-outfit training holds one folder as a string: it reads as a list of one.
        out: run folder.
        model: the architecture (:class:`ScaleModelConfig`).
        chamfer_weight, residual_weight: λ_d, λ_r (paper 2e4, 2e3).
        normal_weight, color_weight: λ_n, λ_c once enabled (paper 0.1).
        normal_color_from: epoch from which λ_n, λ_c apply (paper: about 200–250 of 800).
        gt_points: ground-truth points kept per frame (a fixed random subset; paper 40,000).
        color_lr: Adam learning rate of a separate colour model; 0: its own default
            (``COLOR_LRS``). A texel is reached by few points per step, so a texture needs far
            larger steps than a network.
        jitter_grid: draw each step's M positions p at random, one in each cell of the √M×√M
            grid (False: the fixed cell centres, as the official code). Evaluation and adaptive
            upsampling decode at any p, so training sees them all.
        area_density: spread each step's K×M points over the patches in proportion to their
            decoded areas (``infer --adaptive``, ``eval --adaptive``), uniformly at random inside
            each patch; False: M points on every patch, as the paper. Anny's UV map gives the
            head a third of the patches and the shins a twentieth, so M per patch samples the
            legs sparsely.
        eval_data: packed dataset whose test split is evaluated during training (the learning
            curve, ``eval_log.csv``); "" for none.
        eval_minutes: evaluate every this many minutes of training time (and at the end).
        eval_frames: held-out frames per evaluation (evenly spaced over the split).
        fit_outfit: ``scale-render fit-outfit``: the outfit (among ``model.outfits``) this run
            fits to ``data``, every other tensor of ``init_from``'s network frozen; "": a normal run.

    The learning-rate schedule runs over the time budget when ``max_minutes`` is set, else over
    all epochs.
    """

    data: list[str] = field(default_factory=list)
    out: str = ""
    model: ScaleModelConfig = field(default_factory=ScaleModelConfig)
    epochs: int = 800
    batch_size: int = 16
    lr: float = 3e-4
    chamfer_weight: float = 2e4
    residual_weight: float = 2e3
    normal_weight: float = 0.1
    color_weight: float = 0.1
    normal_color_from: int = 250
    gt_points: int = 40000
    color_lr: float = 0.0
    jitter_grid: bool = True
    area_density: bool = False
    eval_data: str = ""
    eval_minutes: float = 5.0
    eval_frames: int = 40
    fit_outfit: str = ""

    def __post_init__(self) -> None:
        from smplpix.runs.config import check_loop_values

        check_loop_values(self, "train config")
        self.data = data_folders(self.data)
        if self.fit_outfit and self.fit_outfit not in self.model.outfits:
            outfits = ", ".join(self.model.outfits) or "none"
            raise InputError("train config", f"fit_outfit: '{self.fit_outfit}' is not among model.outfits ({outfits})")

    def weights(self, epoch: int) -> LossWeights:
        late = epoch >= self.normal_color_from
        return LossWeights(
            self.chamfer_weight,
            self.residual_weight,
            self.normal_weight if late else 0.0,
            self.color_weight if late else 0.0,
        )


COLOR_LRS = {"texture": 0.1, "fourier": 3e-3}  # measured on a striped tiny set (tests/model/test_color.py)


PRESETS: dict[str, dict] = {
    "paper": {},
    # What this 2-core CPU trains in hours: a narrower decoder and UNet, fewer ground-truth points.
    # The colour as a UV texture: held-out colour L1 0.054 against the paper's head's 0.141 at
    # equal time; 16 texels per patch side and 20,000 ground-truth points (a frame of the
    # synthetic sets) instead of 4 and 8,192: shortlong's stripes 0.085 → 0.068 in a 30-minute
    # stretch, geometry unchanged (docs/learning_curves.md).
    "cpu": {
        "epochs": 4,
        "batch_size": 8,
        "normal_color_from": 1,
        "gt_points": 20000,
        "model": {"mlp_width": 128, "unet_width": 16, "color": "texture", "color_texels": 16},
    },
    # Seconds: for tests and smoke runs.
    "tiny": {
        "epochs": 2,
        "batch_size": 4,
        "normal_color_from": 1,
        "gt_points": 2048,
        "checkpoint_minutes": 0.0,
        "model": {"uv_res": 16, "patch_points": 4, "mlp_width": 32, "unet_width": 8, "color_texels": 2},
    },
}


def make_config(preset: str = "paper", overrides: dict | None = None) -> TrainConfig:
    """A config from a preset plus overrides (nested dicts for ``model``)."""
    if preset not in PRESETS:
        raise InputError("--preset", f"expected one of {', '.join(PRESETS)}, got '{preset}'")
    merged: dict = {}
    for source in (PRESETS[preset], overrides or {}):
        for key, value in source.items():
            if key == "model":
                merged.setdefault("model", {}).update(value)
            else:
                merged[key] = value
    return config_from_dict(merged)


def config_from_dict(values: dict) -> TrainConfig:
    """Build a TrainConfig from plain values, naming any unknown key or wrongly typed value."""
    from smplpix.runs.config import from_dict

    return from_dict(TrainConfig, upgrade_config_dict(values), "train config")


def upgrade_config_dict(values: dict) -> dict:
    """A saved config.json's values in today's form: ``data`` as one folder (a run before
    multi-outfit training) becomes a list of one."""
    if isinstance(values, dict) and isinstance(values.get("data"), str):
        return {**values, "data": data_folders(values["data"])}
    return values


def data_folders(data: str | list[str]) -> list[str]:
    """``data`` as a list of dataset folders: one string (older configs) is a list of one, "" none."""
    if isinstance(data, str):
        return [data] if data else []
    return list(data)
