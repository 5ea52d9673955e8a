"""One strict ``from_dict`` for every config dataclass of the project (nested ones included).

Configs are plain dataclasses (saved as ``config.json`` beside each run, shown by ``--help``);
this turns JSON-like values back into them, naming any unknown key and any value of the wrong
type (``epochs: expected an integer, got 'ten'``) in a :class:`~smplpix.errors.RunError`, so a
corrupt or hand-edited ``config.json`` is one clear line rather than a traceback. argparse stays
the command line's parser: it starts in milliseconds and the configs' fields are few.

:class:`LoopConfig` holds the training-loop settings both trainers share; their run configs
extend it (so ``config.json`` stays one flat object), and the command line builds the shared
flags from its fields (``help`` in each field's metadata).
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any, TypeVar

from smplpix.errors import RunError

T = TypeVar("T")
LR_SCHEDULES = ("constant", "cosine", "onecycle")
"""Learning-rate schedules (:func:`smplpix.runs.loop.lr_factor`)."""


def _setting(default: Any, help: str) -> Any:
    return dataclasses.field(default=default, metadata={"help": help})


@dataclasses.dataclass
class LoopConfig:
    """The training-loop settings of a run (each trainer's config extends it, with its own defaults).

    Attributes:
        epochs: passes over the training set. batch_size: items per optimizer step (global:
            split over the processes of a torchrun job). micro_batches: gradient-accumulation
            chunks per process. lr: Adam learning rate. lr_schedule, warmup: ``constant`` or
            ``cosine`` after a linear warm-up over that fraction of the run, or ``onecycle``
            rising over it (:func:`lr_factor`).
        seed: data order, initialisation and augmentation. device: cpu or cuda. threads: torch
            CPU threads (0: all cores). checkpoint_minutes: also checkpoint mid-epoch this often.
        max_minutes: training-time budget of one call (0: none); the run then ends with its
            final weights and a last row in its log.
        init_from: warm start from this run's weights (tensors of the same name and shape).
        ema_decay: also keep an exponential moving average of the weights (and BatchNorm
            statistics) with this decay per step, and write it as the final weights (0: none;
            0.995 averages over ~200 steps). Averaging the last steps' noisy weights is what
            annealing the rate also does, without having to bring the rate down first.
    """

    epochs: int = _setting(10, "passes over the training set")
    batch_size: int = _setting(4, "global batch (split over torchrun processes)")
    micro_batches: int = _setting(1, "gradient-accumulation chunks per process")
    lr: float = _setting(1e-3, "Adam learning rate")
    lr_schedule: str = _setting(
        "constant", "learning-rate schedule: constant or cosine after a linear warm-up, or onecycle rising over it"
    )
    warmup: float = _setting(0.05, "fraction of the run spent warming the learning rate up")
    seed: int = _setting(0, "data order, initialisation and augmentation")
    device: str = _setting("cpu", "where to train (cpu or cuda)")
    threads: int = _setting(0, "torch CPU threads (0: all cores)")
    checkpoint_minutes: float = _setting(5.0, "also checkpoint mid-epoch this often (minutes)")
    max_minutes: float = _setting(0.0, "training-time budget of this call; the run then ends with its final weights")
    init_from: str = _setting("", "warm start from a run's weights")
    ema_decay: float = _setting(
        0.0, "keep a moving average of the weights with this decay per step and write it as the final weights (0: none)"
    )

    def __post_init__(self) -> None:
        check_loop_values(self, f"{type(self).__name__}")


LOOP_FLAGS = tuple(f.name for f in dataclasses.fields(LoopConfig) if f.name != "init_from")
"""The :class:`LoopConfig` settings every trainer's command line takes as ``--flag`` (init_from
is named per trainer: what it may warm-start from differs)."""
_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _check(value: Any, kind: Any, name: str, where: str) -> Any:
    origin = typing.get_origin(kind)
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        options = typing.get_args(kind)
        if value is None and type(None) in options:
            return None
        kind = next(k for k in options if k is not type(None))
        origin = typing.get_origin(kind)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise RunError(f"{where}: {name}: expected a list, got {value!r}")
        inner = typing.get_args(kind)[0] if typing.get_args(kind) else Any
        return (
            type(value)(_check(v, inner, f"{name}[{i}]", where) for i, v in enumerate(value))
            if inner is not Any
            else value
        )
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise RunError(f"{where}: {name}: expected a finite number, got {value!r}")
        return float(value)
    if kind in (int, bool, str) and (not isinstance(value, kind) or (kind is int and isinstance(value, bool))):
        raise RunError(f"{where}: {name}: expected {_NAMES[kind]}, got {value!r}")
    return value


def from_dict(cls: type[T], values: Any, where: str = "config", prefix: str = "") -> T:
    """A ``cls`` dataclass from plain values: nested dataclasses from nested dicts, unknown keys
    and wrongly typed values refused in one :class:`RunError` naming ``where`` and the field."""
    if not isinstance(values, dict):
        raise RunError(f"{where}: {prefix.rstrip('.') or 'config'}: expected an object of settings, got {values!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = [f"{prefix}{k}" for k in values if k not in fields]
    if unknown:
        raise RunError(f"{where}: unknown setting(s): {', '.join(unknown)}")
    hints = typing.get_type_hints(cls)
    parsed = {}
    for key, value in values.items():
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            parsed[key] = from_dict(kind, value, where, f"{prefix}{key}.")
        else:
            parsed[key] = _check(value, kind, f"{prefix}{key}", where)
    return cls(**parsed)


LOOP_LIMITS: dict[str, tuple[float, float | None]] = {
    "epochs": (1, None),
    "batch_size": (1, None),
    "micro_batches": (1, None),
    "threads": (0, 4096),
    "max_minutes": (0, None),
    "checkpoint_minutes": (0, None),
}
"""The range of each training-loop setting both trainers share (None: no upper bound), for a
config file and, through scale-render's command line, for its flags."""


def check_ranges(config: Any, limits: dict[str, tuple[float, float | None]], where: str, prefix: str = "") -> None:
    """Each named setting of ``config`` (those it has) within its ``(low, high)`` of ``limits``
    (None: no upper bound), else a :class:`RunError` naming ``where``, ``prefix`` + the field
    and the range."""
    for name, (low, high) in limits.items():
        value = getattr(config, name, None)
        if value is not None and (value < low or (high is not None and value > high)):
            bound = f"at least {low}" if high is None else f"{low} to {high}"
            raise RunError(f"{where}: {prefix}{name}: expected {bound}, got {value}")


def check_loop_values(config: Any, where: str) -> None:
    """The training-loop settings both trainers share, in range (a zero batch size, a negative
    budget, a non-positive learning rate, an unknown schedule or a warm-up outside [0, 1) is
    refused naming the field)."""
    check_ranges(config, LOOP_LIMITS, where)
    lr = getattr(config, "lr", None)
    if lr is not None and not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise RunError(f"{where}: lr: expected a positive learning rate, got {lr}")
    schedule = getattr(config, "lr_schedule", None)
    if schedule is not None:
        if schedule not in LR_SCHEDULES:
            raise RunError(f"{where}: lr_schedule: expected one of {', '.join(LR_SCHEDULES)}, got '{schedule}'")
    warmup = getattr(config, "warmup", None)
    if warmup is not None and not 0 <= warmup < 1:
        raise RunError(f"{where}: warmup: expected a fraction in [0, 1), got {warmup}")
    decay = getattr(config, "ema_decay", None)
    if decay is not None and not 0 <= decay < 1:
        raise RunError(f"{where}: ema_decay: expected 0 (no average) or a decay in (0, 1), got {decay}")
