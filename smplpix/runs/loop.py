"""The epoch loop both trainers share: seeded order, budgets, schedules, checkpoints, logs."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import torch

from smplpix.runs.checkpoints import load_run_checkpoint, save_checkpoint, save_run_checkpoint
from smplpix.runs.config import LoopConfig
from smplpix.runs.distributed import Distributed
from smplpix.runs.files import save_config
from smplpix.runs.log import CSVLog


def epoch_order(num_items: int, seed: int, epoch: int) -> torch.Tensor:
    """The items of an epoch in their seeded order (the same on every process, and after a resume)."""
    return torch.randperm(num_items, generator=torch.Generator().manual_seed(seed * 100003 + epoch))


def steps_per_epoch(num_items: int, batch_size: int) -> int:
    """Full global batches per epoch (the remainder is dropped so every step has the same size)."""
    return max(1, num_items // batch_size)


@dataclasses.dataclass
class LoopState:
    """Where a run stands: the next (epoch, step in epoch) and the steps taken so far."""

    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0
    trained_seconds: float = 0.0
    """Step time so far: a resumed time budget (and its learning-rate schedule) goes on from it."""
    average: Any = None
    """The moving average of the weights (:func:`weight_average`), where the run keeps one."""


def weight_average(model: torch.nn.Module, decay: float):
    """torch's ``AveragedModel`` of ``model``, an exponential moving average of its parameters
    and buffers (BatchNorm statistics too, so the averaged network is one that runs) with
    ``decay`` per update; None for a decay of 0. It starts as the weights the run starts from
    (a warm start's are the best it has), so the first step already moves it by 1 − decay only."""
    if not decay:
        return None
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    average = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(decay), use_buffers=True)
    average.update_parameters(model)  # the first update copies: this one, not the first step's
    return average


ONE_CYCLE_DIV, ONE_CYCLE_FINAL_DIV = 25.0, 1e4
"""One-cycle's start at lr/25 and end at lr/(25·10⁴) (torch's ``OneCycleLR`` defaults)."""
ONE_CYCLE_BETA1 = (0.85, 0.95)
"""Adam's β₁ in one-cycle: high while the rate is low, low at its peak (Smith 2018)."""


def _cosine_between(start: float, end: float, t: float) -> float:
    """From ``start`` at t = 0 to ``end`` at t = 1 along half a cosine."""
    import math

    return end + (start - end) * 0.5 * (1 + math.cos(math.pi * min(max(t, 0.0), 1.0)))


def _one_cycle(done: float, warmup: float, start: float, peak: float, end: float) -> float:
    """One-cycle's two cosines: ``start`` → ``peak`` over ``warmup``, then ``peak`` → ``end``."""
    if done < warmup:
        return _cosine_between(start, peak, done / warmup)
    return _cosine_between(peak, end, (done - warmup) / (1 - warmup))


def lr_factor(schedule: str, warmup: float):
    """``fraction done -> learning-rate factor``.

    ``constant`` and ``cosine``: a linear warm-up over ``warmup``, then constant or a cosine to
    zero. The warm-up matters most for warm starts: Adam's first steps move every weight by about
    the learning rate at once, which threw a trained model's Chamfer error from 4.8 to 55 ×1e-4 m²
    in one step (blazerlong, cpu preset). ``onecycle``: Smith's one-cycle, a cosine from lr/25
    up to lr over ``warmup`` (its ``pct_start``), then a cosine down to lr/(25·10⁴), with
    :func:`beta1_factor` cycling Adam's β₁ against it."""

    def factor(done: float) -> float:
        if schedule == "onecycle":
            return _one_cycle(done, warmup, 1 / ONE_CYCLE_DIV, 1.0, 1 / (ONE_CYCLE_DIV * ONE_CYCLE_FINAL_DIV))
        if done < warmup:
            return max(done / warmup, 1e-3)
        if schedule == "constant":
            return 1.0
        return _cosine_between(1.0, 0.0, (done - warmup) / (1 - warmup))

    return factor


def beta1_factor(schedule: str, warmup: float):
    """``fraction done -> Adam's β₁`` for ``onecycle`` (0.95 → 0.85 over the rise, back to 0.95
    over the fall); None for the other schedules, which keep the optimizer's β₁."""
    if schedule != "onecycle":
        return None
    low, high = ONE_CYCLE_BETA1
    return lambda done: _one_cycle(done, warmup, high, low, high)


def start_run(
    out: Path,
    config: Any,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    resume: bool,
    dist_info: Distributed,
    device: str = "cpu",
) -> LoopState:
    """Where a run starts: from its checkpoint (weights, optimizer and weight average restored)
    when resuming, else from zero with ``config.json`` written beside it (by the main process).
    A run with ``ema_decay`` starts its average from the weights it starts from."""
    average = weight_average(model, getattr(config, "ema_decay", 0.0))
    if resume:
        info = load_run_checkpoint(Path(out), model, optimizer, device, average)
        if average is not None and not info["has_average"]:  # a checkpoint from before the average
            average.module.load_state_dict(model.state_dict())  # it starts from the resumed weights
        seconds = info.get("trained_seconds")
        if seconds is None:  # checkpoints before it was recorded: the log's step times up to the checkpoint
            by_step = {int(r["step"]): float(r["step_seconds"]) for r in CSVLog(Path(out) / "log.csv").rows()}
            seconds = sum(t for step, t in by_step.items() if step <= info["global_step"])
        return LoopState(info["epoch"], info["step_in_epoch"], info["global_step"], float(seconds), average)
    if dist_info.is_main:
        save_config(Path(out), config)
    return LoopState(average=average)


def run_epochs(
    *,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    out: Path,
    config: LoopConfig,
    num_items: int,
    dist_info: Distributed,
    state: LoopState,
    step_losses,
    postfix,
    desc: str,
    progress: bool = True,
    stop_after_steps: int | None = None,
    after_step=None,
) -> dict:
    """The training loop both trainers share: seeded epochs, global batches split over processes
    and micro-batches, a CSV log, a progress bar, atomic checkpoints (at each epoch end, every
    ``checkpoint_minutes`` and when stopping early) and the final ``model.safetensors``.

    Args:
        config: the run's :class:`~smplpix.runs.LoopConfig` (a trainer's config): epochs, batch
            size, micro-batches, seed, checkpoint interval, time budget and learning-rate
            schedule come from it, and it is saved in every checkpoint.
        step_losses: ``(indices, epoch, micro_index, global_step) -> (total, {name: term})`` for
            one micro-batch of item indices; the loop backpropagates ``total / micro_batches``.
        postfix: ``{name: mean term} -> dict`` shown on the progress bar.
        state: where to start (from the checkpoint when resuming).
        The time budget (``max_minutes``, 0: none) counts step time, resumes included; when it
        is spent the run ends as if its epochs were done (final weights written). The
        learning-rate factor (:func:`lr_factor` of the schedule and warm-up) is of the fraction
        of the budget spent when there is one, else of the steps of all epochs.
        after_step: ``(summary row, trained seconds, last, average) -> None`` on the main
            process after each step (``last``: the run ends after it; ``average``: the weight
            average's network, or None), e.g. a held-out evaluation; it must leave the model in
            training mode.
        With ``config.ema_decay`` the moving average of the weights (``state.average``) is
        updated after every step, kept in the checkpoints, and written as the final weights.
    Returns:
        the last step's summary row.
    """
    from smplpix.runs.progress import progress_bar

    epochs, batch_size, micro_batches, seed = config.epochs, config.batch_size, config.micro_batches, config.seed
    checkpoint_minutes, max_minutes = config.checkpoint_minutes, config.max_minutes
    schedule = lr_factor(config.lr_schedule, config.warmup)
    momentum = beta1_factor(config.lr_schedule, config.warmup)

    out = Path(out)
    log = CSVLog(out / "log.csv")
    per_epoch = steps_per_epoch(num_items, batch_size)
    local = batch_size // dist_info.world_size
    micro = local // micro_batches
    last_save = time.monotonic()
    summary: dict = {}
    steps_done = 0
    by_time = max_minutes > 0  # a budgeted run: the bar counts its seconds (it may end before, with its epochs)
    bar_options = dict(desc=desc, disable=not (progress and dist_info.is_main))
    bar = (
        progress_bar(
            total=round(60 * max_minutes),
            initial=min(round(state.trained_seconds), round(60 * max_minutes)),
            unit="s",
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total_fmt} s of the budget"
            " [{elapsed}<{remaining}{postfix}]",
            **bar_options,
        )
        if by_time
        else progress_bar(
            total=epochs * per_epoch, initial=state.epoch * per_epoch + state.step_in_epoch, unit="step", **bar_options
        )
    )
    global_step = state.global_step
    trained_seconds = state.trained_seconds  # the budget counts step time only (not start-up, checkpoints, pauses)
    base_lrs = [group.setdefault("initial_lr", group["lr"]) for group in optimizer.param_groups]
    total_steps = max(1, epochs * per_epoch)

    def set_lr() -> None:
        done = trained_seconds / (60 * max_minutes) if max_minutes > 0 else global_step / total_steps
        done = min(1.0, done)
        factor = schedule(done)
        beta1 = momentum(done) if momentum is not None else None
        for group, base in zip(optimizer.param_groups, base_lrs):
            group["lr"] = base * factor
            if beta1 is not None and "betas" in group:
                group["betas"] = (beta1, group["betas"][1])

    average = state.average
    averaged = None if average is None else average.module  # the network the average runs

    def save(final: bool, epoch: int, step_in_epoch: int) -> None:
        """The final weights (no optimizer; the average, where there is one), else a checkpoint
        (the one before it kept)."""
        meta = {
            "epoch": epoch,
            "step_in_epoch": step_in_epoch,
            "global_step": global_step,
            "trained_seconds": round(trained_seconds, 3),
            "config": dataclasses.asdict(config),
        }
        if final:
            if averaged is not None:
                meta["weights"] = f"moving average of the weights, decay {config.ema_decay} per step"
            save_checkpoint(out / "model.safetensors", averaged if averaged is not None else model, None, meta)
        else:
            save_run_checkpoint(out, model, optimizer, meta, average)

    def positions():
        """(epoch, step in epoch) of every step still to take."""
        for epoch in range(state.epoch, epochs):
            for step in range(state.step_in_epoch if epoch == state.epoch else 0, per_epoch):
                yield epoch, step

    final_at: tuple[int, int] | None = (epochs, 0)  # where model.safetensors says the run ended; None: not ended
    order_epoch = None
    try:
        for epoch, step in positions():
            if epoch != order_epoch:
                order, order_epoch = epoch_order(num_items, seed, epoch), epoch
                model.train()
            started = time.perf_counter()
            batch = order[step * batch_size : (step + 1) * batch_size]
            mine = batch[dist_info.rank * local : (dist_info.rank + 1) * local]
            optimizer.zero_grad(set_to_none=True)
            set_lr()
            totals: dict[str, float] = {}
            for m in range(micro_batches):
                total, terms = step_losses(mine[m * micro : (m + 1) * micro], epoch, m, global_step)
                (total / micro_batches).backward()
                for k, v in {"total": total, **terms}.items():
                    totals[k] = totals.get(k, 0.0) + float(v.detach()) / micro_batches
            optimizer.step()
            if average is not None:
                average.update_parameters(model)
            global_step += 1
            steps_done += 1
            summary = {
                "epoch": epoch,
                "step": global_step,
                **{k: round(v, 8) for k, v in totals.items()},
                "step_seconds": round(time.perf_counter() - started, 4),
            }
            if dist_info.is_main:
                log.write(summary)
                bar.update(min(summary["step_seconds"], bar.total - bar.n) if by_time else 1)
                bar.set_postfix(**postfix(totals), ep=epoch, step=global_step)
            finished_epoch = step + 1 == per_epoch
            due = checkpoint_minutes > 0 and time.monotonic() - last_save > 60 * checkpoint_minutes
            stopping = stop_after_steps is not None and steps_done >= stop_after_steps
            trained_seconds += summary["step_seconds"]
            out_of_time = max_minutes > 0 and trained_seconds > 60 * max_minutes
            last = out_of_time or (epoch + 1 == epochs and finished_epoch)
            if dist_info.is_main and after_step is not None:
                after_step(summary, trained_seconds, last, averaged)
            if dist_info.is_main and (finished_epoch or due or stopping or out_of_time):
                save(False, *((epoch + 1, 0) if finished_epoch else (epoch, step + 1)))
                last_save = time.monotonic()
            if stopping:
                final_at = None
                break
            if out_of_time:
                final_at = (epoch, step + 1)
                break
        if final_at is not None and dist_info.is_main:
            save(True, *final_at)
    finally:
        bar.close()
    return summary
