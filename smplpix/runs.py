"""Run folders shared by both trainers: configs saved beside the run, safetensors checkpoints
with JSON metadata (never pickles), CSV logs, and the torchrun/DDP plumbing.

A run folder holds ``config.json``, ``checkpoint.safetensors`` (+ ``checkpoint.json``),
``log.csv``; ``best``/final copies may sit beside them. Writes are atomic (temporary file, then
rename), so a ``kill -9`` at any moment leaves the previous checkpoint intact.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

CHECKPOINT_VERSION = 1


def keep_freed_memory(threshold_bytes: int = 1 << 30) -> bool:
    """Make glibc keep freed blocks up to ``threshold_bytes`` in the heap instead of unmapping them.

    torch's CPU allocator does not cache: every activation above glibc's default mmap threshold
    is a fresh mmap whose pages fault in and are zeroed, which cost a SCALE training step 1.7 s
    of kernel time out of 2.6 s here. Returns False where glibc's mallopt is not available.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
    ok = mallopt(m_mmap_threshold, threshold_bytes) == 1
    ok &= mallopt(m_trim_threshold, 4 * threshold_bytes) == 1
    ok &= mallopt(m_top_pad, 64 << 20) == 1
    return bool(ok)


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it into place, so
    ``path`` never holds a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    write(tmp)
    os.replace(tmp, path)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def save_config(run: Path, config: Any) -> None:
    """``config.json`` of a dataclass config (nested dataclasses become nested objects)."""
    atomic_write_text(Path(run) / "config.json", json.dumps(dataclasses.asdict(config), indent=2, sort_keys=True))


def load_config_dict(run: Path) -> dict:
    """The ``config.json`` of a run as a dict (``FileNotFoundError`` when missing)."""
    return json.loads((Path(run) / "config.json").read_text())


def optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    """Split an optimizer's state into flat tensors and JSON-able metadata."""
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optimizer.{index}.{key}"] = value.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(index), {})[key] = value
    return tensors, {"param_groups": state["param_groups"], "scalars": scalars}


def restore_optimizer(optimizer: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        if name.startswith("optimizer."):
            _, index, key = name.split(".", 2)
            state.setdefault(int(index), {})[key] = value
    for index, values in meta.get("scalars", {}).items():
        state.setdefault(int(index), {}).update(values)
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})


def save_checkpoint(path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None = None,
                    meta: dict | None = None) -> None:
    """Model (+ optimizer) tensors to ``path`` (.safetensors) and metadata to ``path`` with .json."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    info = {"checkpoint_version": CHECKPOINT_VERSION, **(meta or {})}
    if optimizer is not None:
        optim_tensors, optim_meta = optimizer_tensors(optimizer)
        tensors.update(optim_tensors)
        info["optimizer"] = optim_meta
    atomic_write_text(path.with_suffix(".json"), json.dumps(info, indent=2, sort_keys=True, default=str))
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata={"format": "scale-render"}))


def load_checkpoint(path: Path, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None = None,
                    map_location: str = "cpu") -> dict:
    """Load what :func:`save_checkpoint` wrote; returns the metadata."""
    path = Path(path)
    tensors = load_file(str(path), device=map_location)
    info = json.loads(path.with_suffix(".json").read_text())
    model.load_state_dict({k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")})
    if optimizer is not None and "optimizer" in info:
        restore_optimizer(optimizer, tensors, info["optimizer"])
    return info


def epoch_order(num_items: int, seed: int, epoch: int) -> torch.Tensor:
    """The items of an epoch in their seeded order (the same on every process, and after a resume)."""
    return torch.randperm(num_items, generator=torch.Generator().manual_seed(seed * 100003 + epoch))


def steps_per_epoch(num_items: int, batch_size: int) -> int:
    """Full global batches per epoch (the remainder is dropped so every step has the same size)."""
    return max(1, num_items // batch_size)


class CSVLog:
    """Append-only CSV of training rows; columns fixed by the first row written."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def write(self, row: dict[str, Any]) -> None:
        new = not self.path.exists()
        with open(self.path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)
            f.flush()
            os.fsync(f.fileno())

    def rows(self) -> list[dict[str, str]]:
        if not self.path.exists():
            return []
        with open(self.path, newline="") as f:
            return list(csv.DictReader(f))


@dataclasses.dataclass
class Distributed:
    """Where this process stands in a ``torchrun`` job (rank 0 of 1 without one)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str = "cpu") -> Distributed:
    """Join the process group torchrun describes in the environment (gloo on CPU, nccl on GPU)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return Distributed()
    import torch.distributed as dist

    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda"):
        torch.cuda.set_device(local_rank)
    return Distributed(rank, world_size, local_rank)


def start_process(device: str = "cpu", threads: int = 0) -> Distributed:
    """What every training process does first: join torchrun's group (if any), keep freed
    memory mapped, and set the torch thread count (0: leave torch's default, all cores)."""
    dist_info = init_distributed(device)
    keep_freed_memory()
    if threads:
        torch.set_num_threads(threads)
    return dist_info


def shutdown_distributed(dist_info: Distributed) -> None:
    if dist_info.enabled:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()


@dataclasses.dataclass
class LoopState:
    """Where a run stands: the next (epoch, step in epoch) and the steps taken so far."""

    epoch: int = 0
    step_in_epoch: int = 0
    global_step: int = 0


class RunError(ValueError):
    """A run folder or config that cannot be used as asked (the message says why)."""


LR_SCHEDULES = ("constant", "cosine")


def lr_factor(schedule: str, warmup: float):
    """``fraction done -> learning-rate factor``: a linear warm-up over ``warmup``, then constant
    or a cosine to zero. The warm-up matters most for warm starts: Adam's first steps move every
    weight by about the learning rate at once, which threw a trained model's Chamfer error from
    4.8 to 55 ×1e-4 m² in one step (blazerlong, cpu preset)."""
    import math

    def factor(done: float) -> float:
        if done < warmup:
            return max(done / warmup, 1e-3)
        if schedule == "constant":
            return 1.0
        return 0.5 * (1 + math.cos(math.pi * (done - warmup) / (1 - warmup)))

    return factor


def init_weights(model: torch.nn.Module, run: Path) -> str:
    """Copy a run's weights into ``model`` wherever name and shape agree; says what it took."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    weights = run / "model.safetensors"
    weights = weights if weights.exists() else run / "checkpoint.safetensors"
    try:
        tensors = {k[len("model."):]: v for k, v in load_file(str(weights)).items() if k.startswith("model.")}
    except (FileNotFoundError, SafetensorError, OSError) as err:
        raise RunError(f"{weights}: cannot read weights ({err})") from None
    own = model.state_dict()
    taken = {k: v.to(own[k].dtype) for k, v in tensors.items() if k in own and own[k].shape == v.shape}
    model.load_state_dict(taken, strict=False)
    fresh = sorted({k.split(".")[0] + "." + k.split(".")[1] if "." in k else k for k in own if k not in taken})
    return f"{len(taken)} of {len(own)} tensors" + (f"; fresh: {', '.join(fresh)}" if fresh else "")


def check_run_folder(out: Path, resume: bool) -> None:
    """Refuse to resume a run without a checkpoint, or to start one over an existing run."""
    checkpoint = Path(out) / "checkpoint.safetensors"
    if resume and not checkpoint.exists():
        raise RunError(f"{checkpoint}: no checkpoint to resume from")
    if not resume and checkpoint.exists():
        raise RunError(f"{out}: already holds a run: pass --resume to continue it, or choose another --out")


def load_weights(run: Path, model: torch.nn.Module, device: str = "cpu") -> dict:
    """Load a run's final weights (``model.safetensors``), else its last checkpoint; returns the metadata."""
    weights = Path(run) / "model.safetensors"
    return load_checkpoint(weights if weights.exists() else Path(run) / "checkpoint.safetensors", model, None, device)


def start_run(out: Path, config: Any, model: torch.nn.Module, optimizer: torch.optim.Optimizer, resume: bool,
              dist_info: Distributed, device: str = "cpu") -> LoopState:
    """Where a run starts: from its checkpoint (weights and optimizer restored) when resuming,
    else from zero with ``config.json`` written beside it (by the main process)."""
    if resume:
        info = load_checkpoint(Path(out) / "checkpoint.safetensors", model, optimizer, device)
        return LoopState(info["epoch"], info["step_in_epoch"], info["global_step"])
    if dist_info.is_main:
        save_config(Path(out), config)
    return LoopState()


def run_epochs(*, model: torch.nn.Module, optimizer: torch.optim.Optimizer, out: Path, config: Any, num_items: int,
               epochs: int, batch_size: int, micro_batches: int, seed: int, checkpoint_minutes: float,
               dist_info: Distributed, state: LoopState, step_losses, postfix, desc: str, progress: bool = True,
               stop_after_steps: int | None = None, max_minutes: float = 0.0, lr_factor=None,
               after_step=None) -> dict:
    """The training loop both trainers share: seeded epochs, global batches split over processes
    and micro-batches, a CSV log, a progress bar, atomic checkpoints (at each epoch end, every
    ``checkpoint_minutes`` and when stopping early) and the final ``model.safetensors``.

    Args:
        step_losses: ``(indices, epoch, micro_index, global_step) -> (total, {name: term})`` for
            one micro-batch of item indices; the loop backpropagates ``total / micro_batches``.
        postfix: ``{name: mean term} -> dict`` shown on the progress bar.
        state: where to start (from the checkpoint when resuming).
        max_minutes: a training-time budget (0: none), summed over this call's steps. When it is
            spent the run ends as if its epochs were done (final weights written), for
            equal-time comparisons.
        lr_factor: ``fraction of the run done -> factor`` of every parameter group's base
            learning rate (None: constant). The fraction is of the time budget when there is
            one, else of the steps of all epochs.
        after_step: ``(summary row, trained seconds, last) -> None`` on the main process after
            each step (``last``: the run ends after it), e.g. a held-out evaluation; it must
            leave the model in training mode.
    Returns:
        the last step's summary row.
    """
    from tqdm import tqdm

    out = Path(out)
    checkpoint = out / "checkpoint.safetensors"
    log = CSVLog(out / "log.csv")
    per_epoch = steps_per_epoch(num_items, batch_size)
    local = batch_size // dist_info.world_size
    micro = local // micro_batches
    last_save = time.monotonic()
    summary: dict = {}
    steps_done = 0
    by_time = max_minutes > 0  # a budgeted run: the bar counts its seconds (it may end before, with its epochs)
    bar_options = dict(desc=desc, disable=not (progress and dist_info.is_main), dynamic_ncols=True)
    bar = tqdm(total=round(60 * max_minutes), unit="s", bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt} s of the budget "
               "[{elapsed}<{remaining}{postfix}]", **bar_options) if by_time else \
        tqdm(total=epochs * per_epoch, initial=state.epoch * per_epoch + state.step_in_epoch, unit="step", **bar_options)
    global_step = state.global_step
    trained_seconds = 0.0  # the time budget counts step time only (not start-up, checkpoints or pauses)
    base_lrs = [group.setdefault("initial_lr", group["lr"]) for group in optimizer.param_groups]
    total_steps = max(1, epochs * per_epoch)

    def set_lr() -> None:
        if lr_factor is None:
            return
        done = trained_seconds / (60 * max_minutes) if max_minutes > 0 else global_step / total_steps
        factor = lr_factor(min(1.0, done))
        for group, base in zip(optimizer.param_groups, base_lrs):
            group["lr"] = base * factor

    def save(path: Path, with_optimizer: bool, epoch: int, step_in_epoch: int) -> None:
        save_checkpoint(path, model, optimizer if with_optimizer else None,
                        {"epoch": epoch, "step_in_epoch": step_in_epoch, "global_step": global_step,
                         "config": dataclasses.asdict(config)})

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
            batch = order[step * batch_size:(step + 1) * batch_size]
            mine = batch[dist_info.rank * local:(dist_info.rank + 1) * local]
            optimizer.zero_grad(set_to_none=True)
            set_lr()
            totals: dict[str, float] = {}
            for m in range(micro_batches):
                total, terms = step_losses(mine[m * micro:(m + 1) * micro], epoch, m, global_step)
                (total / micro_batches).backward()
                for k, v in {"total": total, **terms}.items():
                    totals[k] = totals.get(k, 0.0) + float(v.detach()) / micro_batches
            optimizer.step()
            global_step += 1
            steps_done += 1
            summary = {"epoch": epoch, "step": global_step, **{k: round(v, 8) for k, v in totals.items()},
                       "step_seconds": round(time.perf_counter() - started, 4)}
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
                after_step(summary, trained_seconds, last)
            if dist_info.is_main and (finished_epoch or due or stopping or out_of_time):
                save(checkpoint, True, *((epoch + 1, 0) if finished_epoch else (epoch, step + 1)))
                last_save = time.monotonic()
            if stopping:
                final_at = None
                break
            if out_of_time:
                final_at = (epoch, step + 1)
                break
        if final_at is not None and dist_info.is_main:
            save(out / "model.safetensors", False, *final_at)
    finally:
        bar.close()
    shutdown_distributed(dist_info)
    return summary
