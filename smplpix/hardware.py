"""What this machine's processor can do, for choices that depend on it: whether bfloat16 runs
natively (AMX-BF16 or AVX512-BF16 on x86, BF16 on Arm, or a CUDA device that supports it) or is
emulated, which on an AVX2-only CPU makes it about 28× slower than float32.

No torch at import: the flags come from ``/proc/cpuinfo`` (Linux; elsewhere they are unknown and
bf16 counts as not native on the CPU).

``SCALE_RENDER_CPU=avx2`` makes a fast machine take the slow machine's path, to check and time
it there: these flags drop AVX-512 and the bf16 features (so bf16 counts as not native and the
decoder kernel is built with ``-mno-avx512f``), and :data:`AVX2_ENVIRONMENT` holds the variables
that cap torch, MKL and oneDNN at AVX2 as well (they must be set before torch loads:
``scripts/bench_doc.py --cpu avx2`` sets them for its benchmark processes).
"""

from __future__ import annotations

import functools
import os
import platform
import sys
from pathlib import Path

BF16_FLAGS = ("amx_bf16", "avx512_bf16", "bf16")
"""CPU flags (x86 ``flags``, Arm ``Features``) that mean native bfloat16 products."""
REPORTED_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "fma", "bf16", "asimd")
AVX2_ENVIRONMENT = {
    "SCALE_RENDER_CPU": "avx2",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}
"""The environment of a process that runs as on an AVX2-only CPU (see the module docstring)."""


def forced_avx2() -> bool:
    """Whether ``SCALE_RENDER_CPU=avx2`` asks for the AVX2-only path on this machine."""
    return os.environ.get("SCALE_RENDER_CPU", "").lower() == "avx2"


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The processor's feature flags (empty where they cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            flags = frozenset(value.split())
            if forced_avx2():
                flags = frozenset(f for f in flags if not f.startswith(("avx512", "amx")) and f != "bf16")
            return flags
    return frozenset()


@functools.lru_cache(maxsize=1)
def cpu_model() -> str:
    """The processor's name (``model name`` of /proc/cpuinfo, else the platform's)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Model"):
                return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def native_bf16(device: str = "cpu") -> bool:
    """Whether bfloat16 products run natively on ``device`` (``cpu`` or ``cuda[:N]``)."""
    if device.startswith("cuda"):
        import torch

        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return bool(cpu_flags() & set(BF16_FLAGS))


def use_bf16(requested: bool, device: str = "cpu", flag: str = "--bf16") -> bool:
    """``requested`` where bfloat16 is native on ``device``; else False, said in one notice line
    (emulated bf16 is far slower than float32, the opposite of what the flag is for)."""
    if requested and not native_bf16(device):
        print(
            f"scale-render: notice: {flag}: bfloat16 is not native on this CPU ({cpu_model()}); running float32",
            file=sys.stderr,
            flush=True,
        )
        return False
    return requested


def machine_info() -> dict:
    """What a benchmark figure was measured on: the CPU, the flags that matter, native bf16, and
    whether it ran the forced AVX2-only path."""
    return {
        "cpu": cpu_model(),
        "flags": sorted(cpu_flags() & set(REPORTED_FLAGS)),
        "native_bf16": native_bf16(),
        "forced_avx2": forced_avx2(),
    }
