"""Checkpoints as safetensors plus JSON metadata (never pickles), warm starts and resumes."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from smplpix.errors import RunError
from smplpix.runs.files import atomic_write, atomic_write_text

CHECKPOINT_VERSION = 1
CHECKPOINT = "checkpoint.safetensors"
PREVIOUS_CHECKPOINT = "checkpoint.previous.safetensors"
"""The run keeps its last two checkpoints: a newest one that turns out corrupt (a disk full, a
crash in the middle of writing) falls back to the one before."""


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


def save_checkpoint(
    path: Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    meta: dict | None = None,
    average: torch.nn.Module | None = None,
) -> None:
    """Model (+ optimizer, + the weight average's state as ``average.*``) tensors to ``path``
    (.safetensors) and metadata to ``path`` with .json."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {f"model.{k}": v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    info = {"checkpoint_version": CHECKPOINT_VERSION, **(meta or {})}
    if optimizer is not None:
        optim_tensors, optim_meta = optimizer_tensors(optimizer)
        tensors.update(optim_tensors)
        info["optimizer"] = optim_meta
    if average is not None:
        tensors.update({f"average.{k}": v.detach().cpu().contiguous() for k, v in average.state_dict().items()})
    atomic_write_text(path.with_suffix(".json"), json.dumps(info, indent=2, sort_keys=True, default=str))
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata={"format": "scale-render"}))


def load_checkpoint(
    path: Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None = None,
    map_location: str = "cpu",
    average: torch.nn.Module | None = None,
) -> dict:
    """Load what :func:`save_checkpoint` wrote; returns the metadata. A file that is missing,
    truncated, not safetensors, or whose tensors do not fit ``model`` raises :class:`RunError`.
    ``average``: the weight average to restore, where the checkpoint holds one (else it is left
    as it is, and the metadata's ``has_average`` is False)."""
    from safetensors import SafetensorError

    path = Path(path)
    try:
        tensors = load_file(str(path), device=map_location)
        info = json.loads(path.with_suffix(".json").read_text())
    except (SafetensorError, OSError, ValueError) as err:  # ValueError: JSONDecodeError and bad headers
        raise RunError(f"{path}: cannot read this checkpoint ({str(err).splitlines()[0][:200]})") from None
    try:
        model.load_state_dict({k[len("model.") :]: v for k, v in tensors.items() if k.startswith("model.")})
    except RuntimeError as err:
        first = next((line.strip() for line in str(err).splitlines()[1:] if line.strip()), str(err))[:200]
        raise RunError(f"{path}: these weights do not fit the model its config describes ({first})") from None
    if optimizer is not None and "optimizer" in info:
        try:
            restore_optimizer(optimizer, tensors, info["optimizer"])
        except (KeyError, ValueError, RuntimeError) as err:
            raise RunError(f"{path}: its optimizer state does not fit this model ({err})") from None
    averaged = {k[len("average.") :]: v for k, v in tensors.items() if k.startswith("average.")}
    info["has_average"] = bool(averaged)
    if average is not None and averaged:
        try:
            average.load_state_dict(averaged)
        except RuntimeError as err:
            raise RunError(f"{path}: its weight average does not fit this model ({str(err)[:200]})") from None
    return info


def init_weights(
    model: torch.nn.Module,
    run: Path,
    adapt: Callable[[str, torch.Tensor, torch.Size], torch.Tensor | None] | None = None,
) -> str:
    """Copy a run's weights into ``model`` wherever name and shape agree; says what it took.

    ``adapt(name, tensor, shape)``, where given, may turn a tensor whose shape differs from the
    model's into one of ``shape`` (for example a texture resampled to another resolution), or
    return None to leave that tensor fresh."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    weights = run / "model.safetensors"
    weights = weights if weights.exists() else run / CHECKPOINT
    try:
        tensors = {k[len("model.") :]: v for k, v in load_file(str(weights)).items() if k.startswith("model.")}
    except (FileNotFoundError, SafetensorError, OSError) as err:
        raise RunError(f"{weights}: cannot read weights ({err})") from None
    own = model.state_dict()
    taken, adapted = {}, []
    for k, v in tensors.items():
        if k not in own:
            continue
        v = v.to(own[k].dtype)
        if v.shape == own[k].shape:
            taken[k] = v
        elif adapt is not None and (changed := adapt(k, v, own[k].shape)) is not None and changed.shape == own[k].shape:
            taken[k] = changed
            adapted.append(f"{k} {tuple(v.shape)} → {tuple(changed.shape)}")
    model.load_state_dict(taken, strict=False)
    fresh = sorted({k.split(".")[0] + "." + k.split(".")[1] if "." in k else k for k in own if k not in taken})
    return (
        f"{len(taken)} of {len(own)} tensors"
        + (f"; resampled: {', '.join(adapted)}" if adapted else "")
        + (f"; fresh: {', '.join(fresh)}" if fresh else "")
    )


def save_run_checkpoint(
    out: Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None,
    meta: dict,
    average: torch.nn.Module | None = None,
) -> None:
    """:func:`save_checkpoint` to the run's checkpoint, the one it replaces kept as the previous one."""
    out = Path(out)
    newest, previous = out / CHECKPOINT, out / PREVIOUS_CHECKPOINT
    if newest.exists():
        os.replace(newest, previous)
        if newest.with_suffix(".json").exists():
            os.replace(newest.with_suffix(".json"), previous.with_suffix(".json"))
    save_checkpoint(newest, model, optimizer, meta, average)


def load_run_checkpoint(
    out: Path,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer | None,
    device: str = "cpu",
    average: torch.nn.Module | None = None,
) -> dict:
    """Load the run's newest checkpoint; if it is unreadable, say so and load the previous one
    (the steps since are taken again, identically); if both are, one :class:`RunError`."""
    out = Path(out)
    try:
        return load_checkpoint(out / CHECKPOINT, model, optimizer, device, average)
    except RunError as newest_error:
        if not (out / PREVIOUS_CHECKPOINT).exists():
            raise
        info = load_checkpoint(out / PREVIOUS_CHECKPOINT, model, optimizer, device, average)
        print(
            f"scale-render: notice: {newest_error}; resuming from the previous checkpoint "
            f"(step {info.get('global_step')})",
            file=sys.stderr,
            flush=True,
        )
        return info


def check_run_folder(out: Path, resume: bool) -> None:
    """Refuse to resume a run without a checkpoint, or to start one over an existing run."""
    checkpoint = Path(out) / CHECKPOINT
    if resume and not checkpoint.exists() and not (Path(out) / PREVIOUS_CHECKPOINT).exists():
        raise RunError(f"{checkpoint}: no checkpoint to resume from")
    if not resume and checkpoint.exists():
        raise RunError(f"{out}: already holds a run: pass --resume to continue it, or choose another --out")


def weights_path(run: Path) -> Path:
    """A run's final weights (``model.safetensors``), else its last checkpoint."""
    weights = Path(run) / "model.safetensors"
    return weights if weights.exists() else Path(run) / CHECKPOINT


def check_weights_readable(run: Path) -> None:
    """Read the header of a run's weights (cheap, nothing allocated): a missing, truncated or
    foreign file is one :class:`RunError` before anything heavy (a body build) is done for it."""
    from safetensors import SafetensorError, safe_open

    path = weights_path(run)
    try:
        with safe_open(str(path), framework="pt") as f:
            f.keys()
    except (SafetensorError, OSError, ValueError) as err:
        raise RunError(f"{path}: cannot read this checkpoint ({str(err).splitlines()[0][:200]})") from None


def load_weights(run: Path, model: torch.nn.Module, device: str = "cpu") -> dict:
    """Load a run's final weights (``model.safetensors``), else its last checkpoint; returns the metadata."""
    return load_checkpoint(weights_path(run), model, None, device)
