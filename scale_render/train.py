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
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scale_render.config import COLOR_LRS, TrainConfig, config_from_dict
from scale_render.errors import InputError, check_output
from scale_render.infer import area_pairs
from scale_render.model.color import resample_texture
from scale_render.model.losses import scale_losses
from scale_render.model.scale import BodyInputs, ScaleModel, body_inputs
from scale_render.outfit_choice import outfit_weights
from smplpix.runs import (
    RESUMABLE_CHANGES,
    check_run_folder,
    init_weights,
    resumed_settings,
    run_epochs,
    shutdown_distributed,
    start_process,
    start_run,
)


def jittered_grid(points_per_patch: int, generator: torch.Generator) -> torch.Tensor:
    """M positions p, one uniformly at random in each cell of the √M×√M grid: M×2 in [0, 1]²."""
    side = int(round(points_per_patch**0.5))
    cells = torch.stack(torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij"), dim=-1).reshape(-1, 2)
    return (cells + torch.rand(cells.shape, generator=generator)) / side


# ---------------------------------------------------------------------------------------------
# Data
# ---------------------------------------------------------------------------------------------


@dataclass
class FrameTensors:
    """A split held in memory, root-normalised. All leading dims are frames.

    Attributes:
        posmap: F×3×R×R. body_points: F×K×3. frames: F×K×3×3. gt_points, gt_normals, gt_colors: F×N×3.
        outfit_weights: F×O, the outfit (one-hot) or blend each frame is decoded in by a
            multi-outfit model; None: a single-outfit model's frames.
    """

    posmap: torch.Tensor
    body_points: torch.Tensor
    frames: torch.Tensor
    gt_points: torch.Tensor
    gt_normals: torch.Tensor
    gt_colors: torch.Tensor
    names: list[str]
    outfit_weights: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.names)

    def batch(
        self, index: torch.Tensor, device: str = "cpu"
    ) -> tuple[BodyInputs, torch.Tensor, torch.Tensor, torch.Tensor]:
        inputs = BodyInputs(
            self.posmap[index].to(device),
            self.body_points[index].to(device),
            self.frames[index].to(device),
            None if self.outfit_weights is None else self.outfit_weights[index].to(device),
        )
        return (
            inputs,
            self.gt_points[index].to(device),
            self.gt_normals[index].to(device),
            self.gt_colors[index].to(device),
        )


def load_split(
    data: str | Path,
    split: str,
    body,
    layout,
    frame_mode: str = "paper",
    gt_points: int = 40000,
    seed: int = 0,
    progress: bool = False,
    max_frames: int | None = None,
    outfit_weights: list[float] | None = None,
) -> FrameTensors:
    """Read a split of a packed dataset and make SCALE's inputs from each frame's posed body.

    The body inputs are recomputed from ``body_verts`` with the model's UV layout (so a model
    may use another atlas or resolution than the one stored), and ground truth is root-normalised.
    ``max_frames``: read only that many frames, evenly spaced over the split.
    ``outfit_weights``: the O weights every frame is decoded with by a multi-outfit model.
    """
    from scale_render.data.packed import list_samples, read_sample
    from scale_render.uv.posmap import normalise_by_root
    from smplpix.runs import progress_bar

    paths = list_samples(data, split)
    if not paths:
        raise InputError(Path(data) / split, "no frames")
    if max_frames and max_frames < len(paths):
        paths = [paths[i] for i in np.linspace(0, len(paths) - 1, max_frames).round().astype(int)]
    rng = np.random.default_rng(seed)
    fields: dict[str, list] = {
        k: [] for k in ("posmap", "body_points", "frames", "gt_points", "gt_normals", "gt_colors")
    }
    names = []
    for path in progress_bar(paths, desc=f"load {split}", unit="frame", disable=not progress):
        sample = read_sample(path)
        if sample.body_verts.shape[0] != body.num_vertices:
            raise InputError(
                path, f"body_verts: {sample.body_verts.shape[0]} vertices, the {body.name} body has {body.num_vertices}"
            )
        poses = torch.from_numpy(sample.pose)[None]
        root_rotation = body.root_rotation(poses)
        root_position = torch.from_numpy(sample.trans)[None]
        inputs = body_inputs(
            torch.from_numpy(sample.body_verts)[None], body.faces, layout, root_rotation, root_position, frame_mode
        )
        keep = rng.choice(sample.points.shape[0], size=min(gt_points, sample.points.shape[0]), replace=False)
        keep.sort()
        points = normalise_by_root(torch.from_numpy(sample.points[keep])[None], root_rotation, root_position)[0]
        normals = torch.from_numpy(sample.normals[keep]) @ root_rotation[0]  # Rᵀ n, row vectors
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
    weights = None if outfit_weights is None else torch.tensor(outfit_weights).float()[None].expand(len(names), -1)
    return FrameTensors(**{k: torch.stack(v) for k, v in fields.items()}, names=names, outfit_weights=weights)


def concat_frames(parts: list[FrameTensors]) -> FrameTensors:
    """The frames of several splits as one (several outfits' datasets): each keeps its outfit
    weights; ground truth is trimmed to the smallest point count among them."""
    if len(parts) == 1:
        return parts[0]
    n = min(part.gt_points.shape[1] for part in parts)
    tensors = {
        key: torch.cat([getattr(part, key)[:, :n] if key.startswith("gt_") else getattr(part, key) for part in parts])
        for key in ("posmap", "body_points", "frames", "gt_points", "gt_normals", "gt_colors")
    }
    weights = [part.outfit_weights for part in parts]
    outfit_weights = None if any(w is None for w in weights) else torch.cat(weights)
    return FrameTensors(**tensors, names=[name for part in parts for name in part.names], outfit_weights=outfit_weights)


def dataset_outfits(datas: list[str], metas: list[dict]) -> list[str]:
    """The outfit of each dataset of a run given several (its meta.json ``outfit``): each named;
    several datasets may hold one outfit (more captures of it), no dataset may come twice."""
    from scale_render.model.config import check_outfit_name

    names, folders = [], []
    for data, meta in zip(datas, metas):
        folder = Path(data).resolve()
        if folder in folders:
            raise InputError("--data", f"{data} is given twice: give each dataset once")
        folders.append(folder)
        name = meta.get("outfit") or ""
        if not name:
            raise InputError(
                Path(data) / "meta.json",
                "no 'outfit' name: each dataset of a run on several datasets names its outfit there",
            )
        check_outfit_name(name, Path(data) / "meta.json")
        names.append(name)
    return names


def run_outfits(datas: list[str], metas: list[dict]) -> list[str]:
    """The outfits of a run on ``datas``, each once, in the order they first come."""
    return list(dict.fromkeys(dataset_outfits(datas, metas)))


def with_outfits(config: TrainConfig, metas: list[dict]) -> tuple[TrainConfig, list[list[float] | None]]:
    """The run's config with its outfits, and the outfit weights of each dataset's frames.

    Datasets of several outfits make a multi-outfit model, one outfit each (one-hot weights),
    named by their meta.json (``model.outfits``, when the config already lists them, must be
    those names: a resume, or a single dataset given codes); datasets that hold the same outfit
    add up to its frames. A fit run (``fit_outfit``) gives its one dataset the outfit it fits.
    One outfit and no outfits in the config: a single-outfit model, as ever, on the frames of
    every dataset given.
    """
    outfits = config.model.outfits
    if config.fit_outfit:
        if len(config.data) != 1 or not config.init_from:
            raise InputError("fit-outfit", "fits one outfit from one --data, starting from a multi-outfit --run")
        return config, [outfit_weights(config.fit_outfit, outfits)]
    if len(config.data) == 1 and not outfits:
        return config, [None]
    names = dataset_outfits(config.data, metas)
    unique = list(dict.fromkeys(names))
    if len(unique) == 1 and not outfits:
        return config, [None] * len(names)
    if outfits and outfits != unique:
        raise InputError(
            "--data",
            f"the datasets hold the outfits {', '.join(unique)}; the config's model.outfits are {', '.join(outfits)}",
        )
    config = dataclasses.replace(config, model=dataclasses.replace(config.model, outfits=unique))
    return config, [outfit_weights(name, unique) for name in names]


# ---------------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------------


def warm_start(model: ScaleModel, source: Path, body) -> str:
    """Copy a trained run's weights into ``model`` (``init_weights``; a texture of another
    resolution resampled) and say what was taken. Where the run's posmap UNet is narrower than
    the model's, it is embedded channel for channel (:func:`~scale_render.model.unet.widen_state`),
    so a wider model starts out computing exactly what the run computes."""
    from scale_render.model.unet import PosmapUNet, widen_state
    from scale_render.scale_run import load_scale_run
    from smplpix.runs import load_config_dict

    report = init_weights(model, source, adapt=resample_texture)
    ours = model.encoder
    theirs = config_from_dict(load_config_dict(source)).model
    if isinstance(ours, PosmapUNet) and theirs.encoder == "unet" and theirs.unet_width < ours.width:
        narrow = load_scale_run(source, body).model.encoder
        if narrow.shape_key == ours.shape_key:
            ours.load_state_dict(widen_state(narrow, ours))
            report += f"; the posmap UNet widened from {narrow.width} to {ours.width} channels (the same function)"
    return report


def batch_losses(
    network, data: FrameTensors, indices: torch.Tensor, config: TrainConfig, epoch: int, step: int, part: int = 0
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """SCALE's losses on the training frames ``indices`` of ``data``: (total, {term: value}).

    With ``jitter_grid`` (or ``area_density``) the positions p are drawn per (seed, ``step``, ``part``), ``part``
    being the micro-batch's place in the global batch: a resumed run, and N processes or N
    micro-batches, draw the same positions. ``epoch`` decides which terms are on."""
    inputs, gt_p, gt_n, gt_c = data.batch(indices, config.device)
    seed = config.seed * 1000003 + step * 31 + part
    if config.area_density:
        model = network.module if hasattr(network, "module") else network  # DistributedDataParallel
        total = model.num_patches * config.model.patch_points
        # a 2×2 grid's areas are a quarter of a patch's, in the same proportions, at a quarter of the cost
        out = network(inputs, pairs=area_pairs(model, inputs, total, seed, area_grid=4))
    else:
        grid = None
        if config.jitter_grid:
            grid = jittered_grid(config.model.patch_points, torch.Generator().manual_seed(seed)).to(config.device)
        out = network(inputs, grid).flat()
    terms = scale_losses(out.points, out.normals, out.colors, out.residuals, gt_p, gt_n, gt_c, config.weights(epoch))
    return terms.pop("total"), terms


def train(
    config: TrainConfig, resume: bool = False, progress: bool = True, stop_after_steps: int | None = None
) -> dict:
    """Train (or continue) the run ``config.out``. Returns a summary of the last step.

    Args:
        stop_after_steps: stop after this many steps in this call (tests use it to interrupt).
    """
    from scale_render.body.spec import BODY_FILE, check_same_body, dataset_body, run_body
    from scale_render.data.packed import read_meta
    from scale_render.scale_run import build_model, data_outfit_weights, resolve_scale_run
    from smplpix.runs import atomic_write_text

    dist_info = start_process(config.device, config.threads)
    out = Path(config.out)
    check_output(out, "--out", folder=True)
    check_run_folder(out, resume)
    if resume:  # the run's own settings, with what a resume may change taken from ``config``
        config = config_from_dict(resumed_settings(out, {k: getattr(config, k) for k in RESUMABLE_CHANGES}))
    if config.batch_size % (dist_info.world_size * config.micro_batches):
        raise InputError(
            "--batch-size",
            f"{config.batch_size} is not divisible by processes × micro-batches "
            f"({dist_info.world_size} × {config.micro_batches})",
        )
    if not config.data:
        raise InputError("--data", "give the packed dataset(s) to train on")
    metas = [read_meta(data) for data in config.data]
    body_spec = dataset_body(metas[0], config.data[0])  # the body the data was made with
    body = body_spec.load(config.data[0])
    for data, meta in zip(config.data[1:], metas[1:]):  # the outfits of one model share its body
        check_same_body(dataset_body(meta, data), body, data)
    if resume:
        check_same_body(run_body(out), body, config.data[0])
    if config.eval_data:
        check_same_body(dataset_body(read_meta(config.eval_data), config.eval_data), body, config.eval_data)
    config, weights_of_data = with_outfits(config, metas)
    # the held-out frames in their outfit's code (a fit run's: the outfit it fits), checked now
    eval_weights = (
        data_outfit_weights(
            config.model.outfits, read_meta(config.eval_data), config.eval_data, config.fit_outfit or None
        )
        if config.eval_data
        else None
    )
    if config.fit_outfit and not resume:  # the new outfit is worn by the body the network knows
        check_same_body(run_body(resolve_scale_run(config.init_from, "--run")), body, config.data[0])
    model, layout = build_model(config, body)
    if config.init_from and not resume:
        report = warm_start(model, resolve_scale_run(config.init_from, "--init-from"), body)
        if config.fit_outfit:
            model.start_outfit_as_mean(config.model.outfits.index(config.fit_outfit))
        if dist_info.is_main and progress:
            print(f"train: init from {config.init_from}: {report}")
    if config.fit_outfit:
        model.freeze_all_but_outfit(config.model.outfits.index(config.fit_outfit))
    model.to(config.device)
    optimizer = make_optimizer(model, config)
    data = concat_frames(
        [
            load_split(
                folder,
                "train",
                body,
                layout,
                config.model.frame_mode,
                config.gt_points,
                config.seed,
                progress=progress and dist_info.is_main,
                outfit_weights=weights,
            )
            for folder, weights in zip(config.data, weights_of_data)
        ]
    )
    state = start_run(out, config, model, optimizer, resume, dist_info, config.device)
    if dist_info.is_main and not resume:  # loading the run rebuilds this body (scale_run.load_scale_run)
        atomic_write_text(out / BODY_FILE, json.dumps(body_spec.to_dict(), indent=2))
    trainable = torch.nn.parallel.DistributedDataParallel(model) if dist_info.enabled else model
    after_step = (
        held_out_curve(model, config, body, layout, out, eval_weights)
        if config.eval_data and dist_info.is_main
        else None
    )

    def step_losses(indices, epoch, micro_index, global_step):
        part = dist_info.rank * config.micro_batches + micro_index
        return batch_losses(trainable, data, indices, config, epoch, global_step, part)

    def postfix(totals):
        return {
            "cd": f"{totals['chamfer'] * 1e4:.2f}e-4",
            "n": f"{totals['normal']:.3f}",
            "c": f"{totals['color']:.3f}",
        }

    try:
        return run_epochs(
            model=model,
            optimizer=optimizer,
            out=out,
            config=config,
            num_items=len(data),
            dist_info=dist_info,
            state=state,
            step_losses=step_losses,
            postfix=postfix,
            desc="train SCALE",
            progress=progress,
            stop_after_steps=stop_after_steps,
            after_step=after_step,
        )
    finally:
        shutdown_distributed(dist_info)  # this trainer joined the group (start_process)


FIT_DEFAULTS = {"epochs": 100, "lr": 1e-2, "max_minutes": 0.0, "normal_color_from": 0, "eval_data": ""}
"""What a fit run changes of the multi-outfit run it starts from (the loop flags of
``fit-outfit`` override them): its own epochs and budget; every loss term from the start (the
network is trained); a larger learning rate, as a code is a handful of numbers that no other
frame shares (an auto-decoder's test-time fit, as in DeepSDF); no held-out data of another outfit."""


def fit_outfit_config(
    run: str | Path, data: str | Path, name: str, out: str | Path, overrides: dict | None = None
) -> TrainConfig:
    """The config of ``scale-render fit-outfit``: the network of the multi-outfit run ``run``
    with a new outfit ``name`` fitted to the dataset ``data`` (:data:`FIT_DEFAULTS`, then the
    ``overrides``; :func:`train` runs it, freezing all but the new outfit's code and texture)."""
    from scale_render.model.config import check_outfit_name
    from scale_render.scale_run import resolve_scale_run
    from smplpix.runs import load_config_dict

    source = resolve_scale_run(run, "--run")
    try:
        source_config = config_from_dict(load_config_dict(source))
    except FileNotFoundError:
        raise InputError("--run", f"{source} is not a SCALE run folder (no config.json)") from None
    outfits = source_config.model.outfits
    if not outfits:
        raise InputError(
            "--run",
            f"{source} is a single-outfit model: it has no outfit codes to add one to "
            "(train a multi-outfit run with train --data A B ..., or train --outfit-codes)",
        )
    check_outfit_name(name, "--name")
    if name in outfits:
        raise InputError("--name", f"'{name}' is already an outfit of {source} ({', '.join(outfits)})")
    values = dataclasses.asdict(source_config)
    values.update(FIT_DEFAULTS)
    values.update(data=[str(data)], out=str(out), init_from=str(source), fit_outfit=name)
    values["model"]["outfits"] = [*outfits, name]
    values.update(overrides or {})
    return config_from_dict(values)


def make_optimizer(model: ScaleModel, config: TrainConfig) -> torch.optim.Optimizer:
    """Adam over the trainable parameters (all, but a fit's one outfit); a separate colour model
    (texture, Fourier MLP) in its own group at ``color_lr``."""
    color = [t for t in model.color.parameters() if t.requires_grad] if model.color is not None else []
    ids = {id(t) for t in color}
    groups = [{"params": [t for t in model.parameters() if id(t) not in ids and t.requires_grad], "lr": config.lr}]
    if color:
        groups.append({"params": color, "lr": config.color_lr or COLOR_LRS[config.model.color]})
    return torch.optim.Adam(groups, lr=config.lr)


def held_out_curve(
    model: ScaleModel, config: TrainConfig, body, layout, out: Path, outfit_weights: list[float] | None = None
):
    """The ``after_step`` hook that evaluates ``eval_frames`` held-out frames every
    ``eval_minutes`` of training time (and after the last step) into ``eval_log.csv``;
    ``outfit_weights``: the outfit they are decoded in by a multi-outfit model. With a weight
    average the row is of the average (the weights the run ends with) and ``raw_*`` columns
    hold the trained weights' numbers, so one run measures what the average buys."""
    from scale_render.evaluate import evaluate_model
    from smplpix.runs import CSVLog

    frames = load_split(
        config.eval_data,
        "test",
        body,
        layout,
        config.model.frame_mode,
        gt_points=10**9,
        seed=0,
        max_frames=config.eval_frames,
        outfit_weights=outfit_weights,
    )
    log = CSVLog(out / "eval_log.csv")
    last_at = [-1.0]
    names = ("chamfer_l2_1e4", "normal_diff_1e1", "color_l1")

    def metrics(network) -> dict:
        network.eval()
        result = evaluate_model(
            network, frames, seeds=1, device=config.device, progress=False, adaptive=config.area_density
        )
        return {k: round(result[k], 5) for k in names if k in result}

    def after_step(summary: dict, trained_seconds: float, last: bool, average=None) -> None:
        if not last and last_at[0] >= 0 and trained_seconds - last_at[0] < 60 * config.eval_minutes:
            return
        last_at[0] = trained_seconds
        row = {"step": summary["step"], "epoch": summary["epoch"], "train_seconds": round(trained_seconds, 1)}
        row.update(metrics(model if average is None else average))
        if average is not None:
            row.update({f"raw_{k}": v for k, v in metrics(model).items()})
        model.train()
        log.write(row)

    return after_step
