"""Processes of a run: torchrun's group (gloo on CPU, nccl on GPU), threads and memory."""

from __future__ import annotations

import dataclasses
import os

import torch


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


@dataclasses.dataclass
class Distributed:
    """Where this process stands in a ``torchrun`` job (rank 0 of 1 without one)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False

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
    owns_group = not dist.is_initialized()
    if owns_group:
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    if device.startswith("cuda"):
        torch.cuda.set_device(local_rank)
    return Distributed(rank, world_size, local_rank, owns_group)


def start_process(device: str = "cpu", threads: int = 0) -> Distributed:
    """What every training process does first: join torchrun's group (if any), keep freed
    memory mapped, and set the torch thread count (0: leave torch's default, all cores)."""
    dist_info = init_distributed(device)
    keep_freed_memory()
    if threads:
        torch.set_num_threads(threads)
    return dist_info


def shutdown_distributed(dist_info: Distributed) -> None:
    """Leave the process group, if this process's :func:`init_distributed` created it (a caller
    that set up its own group keeps it)."""
    if dist_info.enabled and dist_info.owns_group:
        import torch.distributed as dist

        dist.barrier()
        dist.destroy_process_group()
