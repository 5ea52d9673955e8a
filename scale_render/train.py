"""``scale-render train``: SCALE training with resumable safetensors checkpoints and torchrun/DDP.

One epoch visits every training frame once in a seeded order; a step takes a global batch of
``batch_size`` frames, split over the processes of a torchrun job and, within a process, into
``micro_batches`` (gradients are accumulated). BatchNorm therefore sees batches of
``batch_size / (world_size · micro_batches)`` frames, and a 1-process run with N micro-batches
computes the same update as an N-process job: the test of the distributed path relies on it.

Resume (``--resume``) continues from the last checkpoint, mid-epoch included: the epoch's order
is derived from (seed, epoch), so the remaining steps are exactly those a clean run would take.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from scale_render.errors import InputError
from scale_render.model.config import ScaleModelConfig
from scale_render.model.losses import LossWeights, scale_losses
from scale_render.model.scale import BodyInputs, ScaleModel, body_inputs
from smplpix.runs import (
    check_run_folder, load_config_dict, load_weights, run_epochs, start_process, start_run,
)


@dataclass
class TrainConfig:
    """A SCALE training run (saved as ``config.json`` in the run folder).

    Attributes:
        data: packed dataset folder. out: run folder.
        model: the architecture (:class:`ScaleModelConfig`).
        epochs: passes over the training frames. batch_size: frames per optimizer step (global).
        micro_batches: per-process gradient-accumulation chunks of a step.
        lr: Adam learning rate (paper 3e-4).
        chamfer_weight, residual_weight: λ_d, λ_r (paper 2e4, 2e3).
        normal_weight, color_weight: λ_n, λ_c once enabled (paper 0.1).
        normal_color_from: epoch from which λ_n, λ_c apply (paper: about 200–250 of 800).
        gt_points: ground-truth points kept per frame (a fixed random subset; paper 40,000).
        seed: data order and initialisation. device: cpu or cuda.
        checkpoint_minutes: also checkpoint mid-epoch this often.
        threads: torch CPU threads (0 = all cores).
    """

    data: str = ""
    out: str = ""
    model: ScaleModelConfig = field(default_factory=ScaleModelConfig)
    epochs: int = 800
    batch_size: int = 16
    micro_batches: int = 1
    lr: float = 3e-4
    chamfer_weight: float = 2e4
    residual_weight: float = 2e3
    normal_weight: float = 0.1
    color_weight: float = 0.1
    normal_color_from: int = 250
    gt_points: int = 40000
    seed: int = 0
    device: str = "cpu"
    checkpoint_minutes: float = 5.0
    threads: int = 0

    def weights(self, epoch: int) -> LossWeights:
        late = epoch >= self.normal_color_from
        return LossWeights(self.chamfer_weight, self.residual_weight,
                           self.normal_weight if late else 0.0, self.color_weight if late else 0.0)


PRESETS: dict[str, dict] = {
    "paper": {},
    # What this 2-core CPU trains in hours: a narrower decoder and UNet, fewer ground-truth points.
    "cpu": {"epochs": 4, "batch_size": 8, "normal_color_from": 1, "gt_points": 8192,
            "model": {"mlp_width": 128, "unet_width": 16}},
    # Seconds: for tests and smoke runs.
    "tiny": {"epochs": 2, "batch_size": 4, "normal_color_from": 1, "gt_points": 2048, "checkpoint_minutes": 0.0,
             "model": {"uv_res": 16, "patch_points": 4, "mlp_width": 32, "unet_width": 8}},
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
    """Build a TrainConfig from plain values, naming any unknown key."""
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    model_known = {f.name for f in dataclasses.fields(ScaleModelConfig)}
    unknown = [k for k in values if k not in known] + [f"model.{k}" for k in values.get("model", {}) if k not in model_known]
    if unknown:
        raise InputError("train config", f"unknown setting(s): {', '.join(unknown)}")
    model = ScaleModelConfig(**values.get("model", {}))
    return TrainConfig(**{**{k: v for k, v in values.items() if k != "model"}, "model": model})


# ---------------------------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------------------------

@dataclass
class FrameTensors:
    """A split held in memory, root-normalised. All leading dims are frames.

    Attributes:
        posmap: F×3×R×R. body_points: F×K×3. frames: F×K×3×3. gt_points, gt_normals, gt_colors: F×N×3.
    """

    posmap: torch.Tensor
    body_points: torch.Tensor
    frames: torch.Tensor
    gt_points: torch.Tensor
    gt_normals: torch.Tensor
    gt_colors: torch.Tensor
    names: list[str]

    def __len__(self) -> int:
        return len(self.names)

    def batch(self, index: torch.Tensor, device: str = "cpu") -> tuple[BodyInputs, torch.Tensor, torch.Tensor, torch.Tensor]:
        inputs = BodyInputs(self.posmap[index].to(device), self.body_points[index].to(device), self.frames[index].to(device))
        return inputs, self.gt_points[index].to(device), self.gt_normals[index].to(device), self.gt_colors[index].to(device)


def load_split(data: str | Path, split: str, body, layout, frame_mode: str = "paper", gt_points: int = 40000,
               seed: int = 0, progress: bool = False) -> FrameTensors:
    """Read a split of a packed dataset and make SCALE's inputs from each frame's posed body.

    The body inputs are recomputed from ``body_verts`` with the model's UV layout (so a model
    may use another atlas or resolution than the one stored), and ground truth is root-normalised.
    """
    from tqdm import tqdm

    from scale_render.data.packed import list_samples, read_sample
    from scale_render.uv.posmap import normalise_by_root

    paths = list_samples(data, split)
    if not paths:
        raise InputError(Path(data) / split, "no frames")
    rng = np.random.default_rng(seed)
    fields: dict[str, list] = {k: [] for k in ("posmap", "body_points", "frames", "gt_points", "gt_normals", "gt_colors")}
    names = []
    for path in tqdm(paths, desc=f"load {split}", unit="frame", disable=not progress):
        sample = read_sample(path)
        if sample.body_verts.shape[0] != body.num_vertices:
            raise InputError(path, f"body_verts: {sample.body_verts.shape[0]} vertices, the {body.name} body has {body.num_vertices}")
        poses = torch.from_numpy(sample.pose)[None]
        root_rotation = body.root_rotation(poses)
        root_position = torch.from_numpy(sample.trans)[None]
        inputs = body_inputs(torch.from_numpy(sample.body_verts)[None], body.faces, layout, root_rotation,
                             root_position, frame_mode)
        keep = rng.choice(sample.points.shape[0], size=min(gt_points, sample.points.shape[0]), replace=False)
        keep.sort()
        points = normalise_by_root(torch.from_numpy(sample.points[keep])[None], root_rotation, root_position)[0]
        normals = (torch.from_numpy(sample.normals[keep]) @ root_rotation[0])  # Rᵀ n, row vectors
        fields["posmap"].append(inputs.posmap[0])
        fields["body_points"].append(inputs.body_points[0])
        fields["frames"].append(inputs.frames[0])
        fields["gt_points"].append(points)
        fields["gt_normals"].append(normals)
        fields["gt_colors"].append(torch.from_numpy(sample.colors[keep]))
        names.append(sample.name)
    sizes = {t.shape[0] for t in fields["gt_points"]}
    if len(sizes) > 1:  # frames with fewer points than gt_points: trim all to the smallest
        n = min(sizes)
        for key in ("gt_points", "gt_normals", "gt_colors"):
            fields[key] = [t[:n] for t in fields[key]]
    return FrameTensors(**{k: torch.stack(v) for k, v in fields.items()}, names=names)


# ---------------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------------

def build_model(config: TrainConfig, body) -> tuple[ScaleModel, "object"]:
    from scale_render.uv.info import body_uv_layout

    layout = body_uv_layout(body, config.model.uv_res, config.model.atlas)
    torch.manual_seed(config.seed)
    return ScaleModel(config.model, layout), layout


def train(config: TrainConfig, resume: bool = False, progress: bool = True, stop_after_steps: int | None = None) -> dict:
    """Train (or continue) the run ``config.out``. Returns a summary of the last step.

    Args:
        stop_after_steps: stop after this many steps in this call (tests use it to interrupt).
    """
    from scale_render.body import load_body

    dist_info = start_process(config.device, config.threads)
    out = Path(config.out)
    check_run_folder(out, resume)
    if resume and not config.data:
        config = config_from_dict(load_config_dict(out))
    if config.batch_size % (dist_info.world_size * config.micro_batches):
        raise InputError("--batch-size", f"{config.batch_size} is not divisible by processes × micro-batches "
                                         f"({dist_info.world_size} × {config.micro_batches})")
    body = load_body("anny")
    model, layout = build_model(config, body)
    model.to(config.device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    data = load_split(config.data, "train", body, layout, config.model.frame_mode, config.gt_points, config.seed,
                      progress=progress and dist_info.is_main)
    state = start_run(out, config, model, optimizer, resume, dist_info, config.device)
    trainable = torch.nn.parallel.DistributedDataParallel(model) if dist_info.enabled else model

    def step_losses(indices, epoch, micro_index, global_step):
        inputs, gt_p, gt_n, gt_c = data.batch(indices, config.device)
        out_ = trainable(inputs).flat()
        terms = scale_losses(out_.points, out_.normals, out_.colors, out_.residuals, gt_p, gt_n, gt_c,
                             config.weights(epoch))
        return terms.pop("total"), terms

    def postfix(totals):
        return {"cd": f"{totals['chamfer'] * 1e4:.2f}e-4", "n": f"{totals['normal']:.3f}", "c": f"{totals['color']:.3f}"}

    return run_epochs(model=model, optimizer=optimizer, out=out, config=config, num_items=len(data),
                      epochs=config.epochs, batch_size=config.batch_size, micro_batches=config.micro_batches,
                      seed=config.seed, checkpoint_minutes=config.checkpoint_minutes, dist_info=dist_info,
                      state=state, step_losses=step_losses, postfix=postfix, desc="train SCALE", progress=progress,
                      stop_after_steps=stop_after_steps)


def load_trained(run: str | Path, body=None, device: str = "cpu") -> tuple[ScaleModel, TrainConfig, object]:
    """The model of a run (its final weights, else the last checkpoint), in eval mode."""
    from scale_render.body import load_body

    run = Path(run)
    try:
        config = config_from_dict(load_config_dict(run))
    except FileNotFoundError:
        raise InputError(run, "not a SCALE run folder (no config.json)") from None
    body = body or load_body("anny")
    model, layout = build_model(config, body)
    load_weights(run, model, device)
    return model.to(device).eval(), config, layout
