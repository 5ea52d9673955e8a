"""Run machinery shared by every trainer and writer of the project, split by concern.

- :mod:`~smplpix.runs.files`: atomic writes (the project's only writer), images, configs;
- :mod:`~smplpix.runs.checkpoints`: safetensors checkpoints, warm starts, resume checks;
- :mod:`~smplpix.runs.log`: the CSV log;
- :mod:`~smplpix.runs.distributed`: torchrun's process group (torn down only by whoever made it);
- :mod:`~smplpix.runs.loop`: the epoch loop with budgets, schedules and checkpoints;
- :mod:`~smplpix.runs.progress`: progress bars, live in a terminal and plain lines in a log.

Why here: the layers run one way (``smplpix`` knows nothing of SCALE; ``scale_render`` uses
``smplpix``), and this machinery serves both the renderer's trainer and SCALE's, so it sits in the
lowest layer, as a sub-package of its own that imports nothing of the renderer. A run folder holds
``config.json``, ``checkpoint.safetensors`` (+ ``checkpoint.json``; the one before it as
``checkpoint.previous.*``) and ``log.csv``; final
weights ``model.safetensors`` (+ ``model.json``) sit beside them.

Its names load lazily (PEP 562): the command line reads :class:`LoopConfig` to build its
flags without importing torch, which the checkpoint and loop modules need.
"""

from __future__ import annotations

import importlib

_HOMES = {
    "smplpix.errors": ("RunError",),
    "smplpix.runs.checkpoints": (
        "CHECKPOINT_VERSION",
        "check_run_folder",
        "check_weights_readable",
        "init_weights",
        "load_checkpoint",
        "load_weights",
        "optimizer_tensors",
        "restore_optimizer",
        "save_checkpoint",
    ),
    "smplpix.runs.config": ("LOOP_FLAGS", "LR_SCHEDULES", "LoopConfig"),
    "smplpix.runs.distributed": (
        "Distributed",
        "init_distributed",
        "keep_freed_memory",
        "shutdown_distributed",
        "start_process",
    ),
    "smplpix.runs.files": (
        "RESUMABLE_CHANGES",
        "atomic_write",
        "atomic_write_text",
        "load_config_dict",
        "resumed_settings",
        "save_config",
        "save_image",
    ),
    "smplpix.runs.log": ("CSVLog",),
    "smplpix.runs.progress": ("progress_bar",),
    "smplpix.runs.loop": ("LoopState", "epoch_order", "lr_factor", "run_epochs", "start_run", "steps_per_epoch"),
}
_MODULE_OF = {name: module for module, names in _HOMES.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    if name not in _MODULE_OF:
        raise AttributeError(f"module 'smplpix.runs' has no attribute {name!r}")
    value = getattr(importlib.import_module(_MODULE_OF[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
