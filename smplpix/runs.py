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
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

CHECKPOINT_VERSION = 1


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
    tmp = path.with_name(f".{path.name}.tmp")
    save_file(tensors, str(tmp), metadata={"format": "scale-render"})
    atomic_write_text(path.with_suffix(".json"), json.dumps(info, indent=2, sort_keys=True, default=str))
    os.replace(tmp, path)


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


def shutdown_distributed(dist_info: Distributed) -> None:
    if dist_info.enabled:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
