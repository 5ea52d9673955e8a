"""Training the renderer network on image pairs, with the conventions of the SCALE trainer.

A dataclass config saved beside the run, safetensors checkpoints written atomically, exact
mid-epoch resume (the epoch order derives from (seed, epoch)), a CSV log, a progress bar with
the loss terms and ``torchrun`` data parallelism (the global batch is split over processes).
"""

from __future__ import annotations

from pathlib import Path

import torch

from smplpix.config import ConfigError, RendererTrainConfig, renderer_config_from_dict
from smplpix.fill import target_holes
from smplpix.losses import ImageLoss
from smplpix.pairs import ImagePairs
from smplpix.runs import (
    RESUMABLE_CHANGES,
    RunError,
    check_run_folder,
    init_weights,
    load_config_dict,
    load_weights,
    resumed_settings,
    run_epochs,
    shutdown_distributed,
    start_process,
    start_run,
)
from smplpix.unet import RendererUNet


def train_renderer(
    config: RendererTrainConfig, resume: bool = False, progress: bool = True, stop_after_steps: int | None = None
) -> dict:
    """Train (or continue) the run ``config.out`` on ``config.pairs``. Returns the last step's summary."""
    dist_info = start_process(config.device, config.threads)
    out = Path(config.out)
    check_run_folder(out, resume)
    if resume:  # the run's own settings, with what a resume may change taken from ``config``
        config = renderer_config_from_dict(
            resumed_settings(out, {k: getattr(config, k) for k in RESUMABLE_CHANGES if hasattr(config, k)})
        )
    if config.batch_size % (dist_info.world_size * config.micro_batches):
        raise ConfigError(
            f"batch_size {config.batch_size} is not divisible by processes × micro-batches "
            f"({dist_info.world_size} × {config.micro_batches})"
        )
    pairs = ImagePairs.load(config.pairs)
    torch.manual_seed(config.seed)
    model = RendererUNet(config.network)
    if config.init_from and not resume:
        report = init_weights(model, Path(config.init_from))
        if progress and dist_info.is_main:
            print(f"train-renderer: init from {config.init_from}: {report}")
    model = model.to(config.device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    loss_fn = ImageLoss(config.loss).to(config.device)
    state = start_run(out, config, model, optimizer, resume, dist_info, config.device)
    trainable = torch.nn.parallel.DistributedDataParallel(model) if dist_info.enabled else model

    def step_losses(indices, epoch, micro_index, global_step):
        # augmentation drawn from (seed, step, rank, micro-batch): identical after a resume
        generator = (
            torch.Generator().manual_seed(((config.seed * 7919 + global_step) * 31 + dist_info.rank) * 17 + micro_index)
            if config.augment
            else None
        )
        x, target, target_mask = pairs.batch(
            indices, config.network.use_mask, config.network.prefill, generator, config.crop
        )
        prediction = trainable(x.to(config.device))
        target = target.to(config.device)
        if config.ignore_target_holes:
            holes = target_holes(target_mask.to(config.device))[:, None]
            target = torch.where(holes, prediction.detach(), target)
        return loss_fn(prediction, target)

    def postfix(totals):
        return {"loss": f"{totals['total']:.4f}", "l1": f"{totals['l1']:.4f}"}

    try:
        return run_epochs(
            model=model,
            optimizer=optimizer,
            out=out,
            config=config,
            num_items=len(pairs),
            dist_info=dist_info,
            state=state,
            step_losses=step_losses,
            postfix=postfix,
            desc="train renderer",
            progress=progress,
            stop_after_steps=stop_after_steps,
        )
    finally:
        shutdown_distributed(dist_info)  # this trainer joined the group (start_process)


def load_renderer(run: str | Path, device: str = "cpu") -> tuple[RendererUNet, RendererTrainConfig]:
    """The network of a renderer run (final weights, else the last checkpoint), in eval mode."""
    run = Path(run)
    try:
        config = renderer_config_from_dict(load_config_dict(run))
    except FileNotFoundError:
        raise RunError(f"{run}: not a renderer run (no config.json)") from None
    model = RendererUNet(config.network)
    load_weights(run, model, device)
    return model.to(device).eval(), config
