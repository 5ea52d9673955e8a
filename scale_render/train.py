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

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from scale_render.errors import InputError, check_output
from scale_render.model.config import ScaleModelConfig
from scale_render.model.losses import LossWeights, scale_losses
from scale_render.model.scale import BodyInputs, ScaleModel, body_inputs
from smplpix.runs import (
    RESUMABLE_CHANGES, check_run_folder, init_weights, load_config_dict, load_weights, lr_factor,
    resumed_settings, run_epochs, shutdown_distributed, start_process, start_run,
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
        color_lr: Adam learning rate of a separate colour model; 0: its own default
            (``COLOR_LRS``). A texel is reached by few points per step, so a texture needs far
            larger steps than a network.
        jitter_grid: draw each step's M positions p at random, one in each cell of the √M×√M
            grid (False: the fixed cell centres, as the official code). Evaluation and adaptive
            upsampling decode at any p, so training sees them all.
        lr_schedule: after a linear warm-up over ``warmup``, ``constant`` or ``cosine`` (to
            zero), over the time budget when ``max_minutes`` is set, else over all epochs.
        warmup: fraction of the run spent warming up.
        max_minutes: training-time budget of this call (0: none); the run then ends with its
            final weights and a last row in its logs.
        init_from: warm start: a run folder or a shipped outfit name whose weights initialise
            every tensor of the same name and shape (the rest keep their fresh initialisation).
        eval_data: packed dataset whose test split is evaluated during training (the learning
            curve, ``eval_log.csv``); "" for none.
        eval_minutes: evaluate every this many minutes of training time (and at the end).
        eval_frames: held-out frames per evaluation (evenly spaced over the split).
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
    color_lr: float = 0.0
    jitter_grid: bool = True
    lr_schedule: str = "constant"
    warmup: float = 0.05
    max_minutes: float = 0.0
    init_from: str = ""
    eval_data: str = ""
    eval_minutes: float = 5.0
    eval_frames: int = 40

    def __post_init__(self) -> None:
        from smplpix.runs.config import check_loop_values

        check_loop_values(self, "train config")

    def weights(self, epoch: int) -> LossWeights:
        late = epoch >= self.normal_color_from
        return LossWeights(self.chamfer_weight, self.residual_weight,
                           self.normal_weight if late else 0.0, self.color_weight if late else 0.0)


COLOR_LRS = {"texture": 0.1, "fourier": 3e-3}  # measured on a striped tiny set (tests/model/test_color.py)


def jittered_grid(points_per_patch: int, generator: torch.Generator) -> torch.Tensor:
    """M positions p, one uniformly at random in each cell of the √M×√M grid: M×2 in [0, 1]²."""
    side = int(round(points_per_patch ** 0.5))
    cells = torch.stack(torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij"), dim=-1).reshape(-1, 2)
    return (cells + torch.rand(cells.shape, generator=generator)) / side


PRESETS: dict[str, dict] = {
    "paper": {},
    # What this 2-core CPU trains in hours: a narrower decoder and UNet, fewer ground-truth points.
    # The colour as a UV texture: held-out colour L1 0.054 against the paper's head's 0.141 at
    # equal time (docs/learning_curves.md).
    "cpu": {"epochs": 4, "batch_size": 8, "normal_color_from": 1, "gt_points": 8192,
            "model": {"mlp_width": 128, "unet_width": 16, "color": "texture"}},
    # Seconds: for tests and smoke runs.
    "tiny": {"epochs": 2, "batch_size": 4, "normal_color_from": 1, "gt_points": 2048, "checkpoint_minutes": 0.0,
             "model": {"uv_res": 16, "patch_points": 4, "mlp_width": 32, "unet_width": 8, "color_texels": 2}},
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

    return from_dict(TrainConfig, values, "train config")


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
               seed: int = 0, progress: bool = False, max_frames: int | None = None) -> FrameTensors:
    """Read a split of a packed dataset and make SCALE's inputs from each frame's posed body.

    The body inputs are recomputed from ``body_verts`` with the model's UV layout (so a model
    may use another atlas or resolution than the one stored), and ground truth is root-normalised.
    ``max_frames``: read only that many frames, evenly spaced over the split.
    """
    from tqdm import tqdm

    from scale_render.data.packed import list_samples, read_sample
    from scale_render.uv.posmap import normalise_by_root

    paths = list_samples(data, split)
    if not paths:
        raise InputError(Path(data) / split, "no frames")
    if max_frames and max_frames < len(paths):
        paths = [paths[i] for i in np.linspace(0, len(paths) - 1, max_frames).round().astype(int)]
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
    check_output(out, "--out", folder=True)
    check_run_folder(out, resume)
    if resume:  # the run's own settings, with what a resume may change taken from ``config``
        config = config_from_dict(resumed_settings(out, {k: getattr(config, k) for k in RESUMABLE_CHANGES}))
    if config.batch_size % (dist_info.world_size * config.micro_batches):
        raise InputError("--batch-size", f"{config.batch_size} is not divisible by processes × micro-batches "
                                         f"({dist_info.world_size} × {config.micro_batches})")
    body = load_body("anny")
    model, layout = build_model(config, body)
    if config.init_from and not resume:
        report = init_weights(model, resolve_model_path(config.init_from))
        if dist_info.is_main and progress:
            print(f"train: init from {config.init_from}: {report}")
    model.to(config.device)
    optimizer = make_optimizer(model, config)
    data = load_split(config.data, "train", body, layout, config.model.frame_mode, config.gt_points, config.seed,
                      progress=progress and dist_info.is_main)
    state = start_run(out, config, model, optimizer, resume, dist_info, config.device)
    trainable = torch.nn.parallel.DistributedDataParallel(model) if dist_info.enabled else model
    after_step = held_out_curve(model, config, body, layout, out) if config.eval_data and dist_info.is_main else None

    def step_losses(indices, epoch, micro_index, global_step):
        inputs, gt_p, gt_n, gt_c = data.batch(indices, config.device)
        grid = None
        if config.jitter_grid:
            # seeded by the step and the micro-batch's place in the global batch: a resumed run,
            # and N processes or N micro-batches, draw the same positions
            part = dist_info.rank * config.micro_batches + micro_index
            generator = torch.Generator().manual_seed(config.seed * 1000003 + global_step * 31 + part)
            grid = jittered_grid(config.model.patch_points, generator).to(config.device)
        out_ = trainable(inputs, grid).flat()
        terms = scale_losses(out_.points, out_.normals, out_.colors, out_.residuals, gt_p, gt_n, gt_c,
                             config.weights(epoch))
        return terms.pop("total"), terms

    def postfix(totals):
        return {"cd": f"{totals['chamfer'] * 1e4:.2f}e-4", "n": f"{totals['normal']:.3f}", "c": f"{totals['color']:.3f}"}

    try:
        return run_epochs(model=model, optimizer=optimizer, out=out, config=config, num_items=len(data),
                          epochs=config.epochs, batch_size=config.batch_size, micro_batches=config.micro_batches,
                          seed=config.seed, checkpoint_minutes=config.checkpoint_minutes, dist_info=dist_info,
                          state=state, step_losses=step_losses, postfix=postfix, desc="train SCALE", progress=progress,
                          stop_after_steps=stop_after_steps, max_minutes=config.max_minutes,
                          lr_factor=lr_factor(config.lr_schedule, config.warmup), after_step=after_step)
    finally:
        shutdown_distributed(dist_info)  # this trainer joined the group (start_process)


def make_optimizer(model: ScaleModel, config: TrainConfig) -> torch.optim.Optimizer:
    """Adam; a separate colour model (texture, Fourier MLP) in its own group at ``color_lr``."""
    color = list(model.color.parameters()) if model.color is not None else []
    ids = {id(t) for t in color}
    groups = [{"params": [t for t in model.parameters() if id(t) not in ids], "lr": config.lr}]
    if color:
        groups.append({"params": color, "lr": config.color_lr or COLOR_LRS[config.model.color]})
    return torch.optim.Adam(groups, lr=config.lr)


def resolve_model_path(name: str) -> Path:
    """A run folder, or the folder of the shipped model of that outfit name."""
    from scale_render.assets import shipped_scale_model

    path = Path(name)
    if path.is_dir():
        return path
    shipped = shipped_scale_model(name)
    if shipped is None:
        raise InputError("--init-from", f"'{name}' is neither a run folder nor a shipped outfit")
    return shipped


def held_out_curve(model: ScaleModel, config: TrainConfig, body, layout, out: Path):
    """The ``after_step`` hook that evaluates ``eval_frames`` held-out frames every
    ``eval_minutes`` of training time (and after the last step) into ``eval_log.csv``."""
    from scale_render.evaluate import evaluate_model
    from smplpix.runs import CSVLog

    frames = load_split(config.eval_data, "test", body, layout, config.model.frame_mode, gt_points=10**9, seed=0,
                        max_frames=config.eval_frames)
    log = CSVLog(out / "eval_log.csv")
    last_at = [-1.0]

    def after_step(summary: dict, trained_seconds: float, last: bool) -> None:
        if not last and last_at[0] >= 0 and trained_seconds - last_at[0] < 60 * config.eval_minutes:
            return
        last_at[0] = trained_seconds
        model.eval()
        result = evaluate_model(model, frames, seeds=1, device=config.device, progress=False)
        model.train()
        log.write({"step": summary["step"], "epoch": summary["epoch"], "train_seconds": round(trained_seconds, 1),
                   **{k: round(result[k], 5) for k in ("chamfer_l2_1e4", "normal_diff_1e1", "color_l1") if k in result}})

    return after_step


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
