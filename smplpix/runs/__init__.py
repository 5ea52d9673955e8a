"""Run machinery shared by every trainer and writer of the project, split by concern.

- :mod:`~smplpix.runs.files`: atomic writes (the project's only writer), images, configs;
- :mod:`~smplpix.runs.checkpoints`: safetensors checkpoints, warm starts, resume checks;
- :mod:`~smplpix.runs.log`: the CSV log;
- :mod:`~smplpix.runs.distributed`: torchrun's process group (torn down only by whoever made it);
- :mod:`~smplpix.runs.loop`: the epoch loop with budgets, schedules and checkpoints.

Why here: the layers run one way (``smplpix`` knows nothing of SCALE; ``scale_render`` uses
``smplpix``), and this machinery serves both the renderer's trainer and SCALE's, so it sits in the
lowest layer, as a sub-package of its own that imports nothing of the renderer. A run folder holds
``config.json``, ``checkpoint.safetensors`` (+ ``checkpoint.json``; the one before it as
``checkpoint.previous.*``) and ``log.csv``; final
weights ``model.safetensors`` (+ ``model.json``) sit beside them.
"""

from smplpix.errors import RunError
from smplpix.runs.checkpoints import (
    CHECKPOINT_VERSION,
    check_run_folder,
    init_weights,
    load_checkpoint,
    load_weights,
    optimizer_tensors,
    restore_optimizer,
    save_checkpoint,
)
from smplpix.runs.config import LOOP_FLAGS, LoopConfig
from smplpix.runs.distributed import (
    Distributed,
    init_distributed,
    keep_freed_memory,
    shutdown_distributed,
    start_process,
)
from smplpix.runs.files import (
    RESUMABLE_CHANGES,
    atomic_write,
    atomic_write_text,
    load_config_dict,
    resumed_settings,
    save_config,
    save_image,
)
from smplpix.runs.log import CSVLog
from smplpix.runs.loop import LR_SCHEDULES, LoopState, epoch_order, lr_factor, run_epochs, start_run, steps_per_epoch

__all__ = [
    "CHECKPOINT_VERSION",
    "CSVLog",
    "RESUMABLE_CHANGES",
    "resumed_settings",
    "Distributed",
    "LOOP_FLAGS",
    "LR_SCHEDULES",
    "LoopConfig",
    "LoopState",
    "RunError",
    "atomic_write",
    "atomic_write_text",
    "check_run_folder",
    "epoch_order",
    "init_distributed",
    "init_weights",
    "keep_freed_memory",
    "load_checkpoint",
    "load_config_dict",
    "load_weights",
    "lr_factor",
    "optimizer_tensors",
    "restore_optimizer",
    "run_epochs",
    "save_checkpoint",
    "save_config",
    "save_image",
    "shutdown_distributed",
    "start_process",
    "start_run",
    "steps_per_epoch",
]
