"""The SCALE decoder's hot paths on a small C kernel (``decoder_kernel.c``), torch as the fallback.

torch's CPU Softplus spends about 1 ns per element per core on exp and log1p here: a third of
the decoder's inference time at paper size. The kernel computes Softplus(β=1) to float32
rounding (max(x, 0) plus a piecewise polynomial table of log1p(exp(−|x|)), fitted below) and
does a decoder layer's other per-element work in the same pass (bias, per-patch part, p part, a
head's last product). On top of it:

* inference: the whole float32 decoder in one call on torch's own MKL ``sgemm``
  (:func:`decoder_forward`), or row passes between torch's products (:func:`softplus_rows`,
  :func:`softplus_project`; float32 or bfloat16 activations);
* training: BatchNorm + Softplus as one autograd function (:func:`norm_softplus`) and Softplus
  with its gradient taken from its output (:func:`softplus`).

The kernel is compiled once per machine with the system C compiler (``cc``, or ``$CC``) for
this CPU, linked against the OpenMP runtime torch has loaded so it shares torch's threads, and
cached under ``$SCALE_RENDER_CACHE/kernels/``. Without a compiler, or with
``SCALE_RENDER_KERNEL=torch``, every function here falls back to torch's own operations with
the same results to float rounding.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from scale_render.cache import cache_dir

SOURCE = Path(__file__).with_name("decoder_kernel.c")
# -fno-trapping-math: without AVX-512's masks GCC vectorises the selects only when FP traps may be ignored
_FLAGS = ["-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-fPIC", "-shared"]
if platform.machine().lower() in ("x86_64", "amd64"):
    _FLAGS.insert(2, "-mprefer-vector-width=512")  # GCC's default 256 halves AVX-512's width (an x86 flag)


PORTABLE_FLAGS = ("-mno-avx512f",)
"""The kernel as an AVX2-only CPU builds it (GCC's -march=native there has no AVX-512)."""


def _torch_openmp_dir() -> Path | None:
    """The folder holding the libgomp torch runs on, when torch's parallel backend is OpenMP."""
    lib = Path(torch.__file__).parent / "lib"
    if "OpenMP" in torch.__config__.parallel_info() and (lib / "libgomp.so.1").exists():
        return lib
    return None


def _cpu_signature() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _compile_command(
    compiler: str, openmp_dir: Path | None, target: Path, extra_flags: tuple[str, ...] = ()
) -> list[str]:
    command = [compiler, *_FLAGS, *extra_flags, str(SOURCE), "-o", str(target)]
    if openmp_dir is not None:
        # linking torch's own libgomp (same soname, already loaded) makes the kernel use torch's thread pool
        command += ["-fopenmp", f"-L{openmp_dir}", f"-Wl,-rpath,{openmp_dir}"]
    return command


@lru_cache(maxsize=1)
def load_kernel() -> ctypes.CDLL | None:
    """The compiled kernel (built on first use and cached), or None when it cannot be built or is disabled.
    Under ``SCALE_RENDER_CPU=avx2`` (:func:`smplpix.hardware.forced_avx2`) it is the portable AVX2 build."""
    from smplpix.hardware import forced_avx2

    if os.environ.get("SCALE_RENDER_KERNEL", "").lower() == "torch" or sys.platform != "linux":
        return None
    return build_kernel(cache_dir() / "kernels", PORTABLE_FLAGS if forced_avx2() else ())


def build_kernel(folder: Path, extra_flags: tuple[str, ...] = ()) -> ctypes.CDLL | None:
    """Compile (unless already there) and load the kernel in ``folder``, named by a hash of the
    source, the command, this CPU's flags and torch's version; None (with a notice) on failure.
    ``extra_flags`` go to the compiler (the tests build the portable, non-AVX-512 variant)."""
    compiler = shutil.which(os.environ.get("CC", "cc"))
    if compiler is None:
        _notice("no C compiler (cc) found")
        return None
    openmp_dir = _torch_openmp_dir()
    command = _compile_command(compiler, openmp_dir, Path("x"), extra_flags)
    key = hashlib.sha256(
        "\n".join([SOURCE.read_text(), " ".join(command), _cpu_signature(), torch.__version__]).encode()
    ).hexdigest()[:16]
    target = Path(folder) / f"decoder_kernel-{key}.so"
    if not target.exists():
        from smplpix.runs import atomic_write

        def compile_to(tmp: Path) -> None:
            result = subprocess.run(
                _compile_command(compiler, openmp_dir, tmp, extra_flags), capture_output=True, text=True
            )
            if result.returncode != 0:
                last = result.stderr.strip().splitlines()[-1] if result.stderr.strip() else result.returncode
                raise _BuildFailed(f"{compiler} failed: {last}")

        try:  # atomic: parallel processes may build at once, each into its own temporary file
            atomic_write(target, compile_to)
        except _BuildFailed as err:
            _notice(str(err))
            return None
        except OSError as err:
            _notice(f"cannot build it in {target.parent}: {err.strerror or err}")
            return None
    try:
        lib = ctypes.CDLL(str(target))
    except OSError as err:
        _notice(str(err))
        return None
    pointer, size = ctypes.c_void_p, ctypes.c_int64
    lib.softplus_set_table.argtypes = [pointer]
    lib.softplus_set_table.restype = None
    table = softplus_table()
    lib.softplus_set_table(table.ctypes.data)
    lib.softplus_rows.argtypes = [pointer] * 7 + [size, size]
    lib.softplus_project.argtypes = [pointer] * 5 + [size, size, size]
    lib.softplus_backward.argtypes = [pointer] * 3 + [size]
    lib.softplus_rows_bf16.argtypes = [pointer] * 7 + [size, size]
    lib.softplus_project_bf16.argtypes = [pointer] * 5 + [size, size, size]
    lib.column_moments.argtypes = [pointer, size, size, pointer, pointer]
    lib.norm_softplus.argtypes = [pointer] * 4 + [size, size]
    lib.norm_softplus_backward_sums.argtypes = [pointer] * 5 + [size, size, pointer, pointer]
    lib.norm_softplus_backward_input.argtypes = [pointer] * 9 + [size, size]
    lib.decoder_set_blas.argtypes = [pointer, pointer]
    lib.decoder_forward.argtypes = [pointer, size, size, pointer, pointer, pointer, pointer, pointer, size]
    lib.decoder_forward.restype = ctypes.c_int
    lib.decoder_set_blas.restype = None
    blas = _torch_blas()
    lib.has_blas = blas is not None
    if blas is not None:
        lib.decoder_set_blas(*blas)
    for name in (
        "softplus_rows",
        "softplus_project",
        "softplus_backward",
        "column_moments",
        "norm_softplus",
        "norm_softplus_backward_sums",
        "norm_softplus_backward_input",
        "softplus_rows_bf16",
        "softplus_project_bf16",
    ):
        getattr(lib, name).restype = None
    return lib


def _torch_blas() -> tuple[int, int] | None:
    """Addresses of ``sgemm_`` and ``MKL_Set_Num_Threads_Local`` (the C one; the lower-case
    symbol is Fortran's, by pointer) in torch's own libtorch_cpu
    (x86 Linux wheels carry MKL), or None."""
    try:
        torch_cpu = ctypes.CDLL(str(Path(torch.__file__).parent / "lib" / "libtorch_cpu.so"))
        sgemm, set_threads = torch_cpu.sgemm_, torch_cpu.MKL_Set_Num_Threads_Local
    except (OSError, AttributeError):
        return None
    return ctypes.cast(sgemm, ctypes.c_void_p).value, ctypes.cast(set_threads, ctypes.c_void_p).value


def decoder_forward(
    weights: list[torch.Tensor],
    heads: int,
    width: int,
    table1: torch.Tensor | None,
    table4: torch.Tensor | None,
    table_rows: torch.Tensor,
    p: torch.Tensor,
) -> torch.Tensor | None:
    """The whole folded float32 decoder in one call (``decoder_forward`` in decoder_kernel.c), or None
    when the kernel or torch's MKL is not there. ``weights`` in the C function's order, all
    contiguous float32; tables (B·K)×W; table_rows N long; p N×2 → heads×N×3."""
    lib = _kernel_for(p, table_rows, table1, table4, *weights)
    if lib is None or not lib.has_blas:
        return None
    pointers = (ctypes.c_void_p * len(weights))(*[w.data_ptr() for w in weights])
    out = torch.empty(heads, p.shape[0], 3)
    if (
        lib.decoder_forward(
            pointers,
            heads,
            width,
            _ptr(table1),
            _ptr(table4),
            table_rows.data_ptr(),
            p.data_ptr(),
            out.data_ptr(),
            p.shape[0],
        )
        != 0
    ):
        return None
    return out


# the kernel's piecewise g(a) = log1p(exp(-a)): PIECES pieces of PIECE_WIDTH, degree DEGREE (decoder_kernel.c)
PIECES, PIECE_WIDTH, DEGREE = 32, 0.75, 5


@lru_cache(maxsize=1)
def softplus_table() -> np.ndarray:
    """(DEGREE + 1)×PIECES float32: row k holds power DEGREE − k of each piece's polynomial in
    u = a − i·PIECE_WIDTH, a least-squares fit of g at 200 Chebyshev points of the piece (maximum
    error 2.3e-8 before float32 rounding)."""
    nodes = (np.cos(np.linspace(0.0, np.pi, 200)) + 1.0) * (PIECE_WIDTH / 2)  # u in [0, width]
    rows = [np.polyfit(nodes, np.log1p(np.exp(-(i * PIECE_WIDTH + nodes))), DEGREE) for i in range(PIECES)]
    return np.ascontiguousarray(np.array(rows).T, dtype=np.float32)


class _BuildFailed(Exception):
    """The compiler refused the kernel (the message is its last line)."""


def _notice(reason: str) -> None:
    print(f"scale-render: fast decoder kernel unavailable ({reason}); using torch's (slower)", file=sys.stderr)


def kernel_name() -> str:
    """``"c+mkl"`` (the kernel, and the float32 decoder on MKL's sgemm), ``"c"`` (the kernel
    between torch's products) or ``"torch"`` (no kernel)."""
    lib = load_kernel()
    return "torch" if lib is None else "c+mkl" if lib.has_blas else "c"


def _kernel_for(*tensors: torch.Tensor | None) -> ctypes.CDLL | None:
    """The kernel when the first tensor is float32 (or bfloat16, for the functions with a bf16
    variant) and every other one float32 or int64, all contiguous on the CPU."""
    present = [t for t in tensors if t is not None]
    if (
        present[0].dtype in (torch.float32, torch.bfloat16)
        and all(t.dtype in (torch.float32, torch.int64) for t in present[1:])
        and all(t.device.type == "cpu" and t.is_contiguous() for t in present)
    ):
        return load_kernel()
    return None


def _ptr(t: torch.Tensor | None) -> int | None:
    return None if t is None else t.data_ptr()


def softplus_rows(
    x: torch.Tensor | None,
    bias: torch.Tensor | None = None,
    table: torch.Tensor | None = None,
    table_rows: torch.Tensor | None = None,
    p: torch.Tensor | None = None,
    w_p: torch.Tensor | None = None,
    out: torch.Tensor | None = None,
) -> torch.Tensor:
    """One decoder layer's activation, no autograd: softplus(x + table[table_rows] + p @ w_p + bias).

    Args:
        x: N×C pre-activation (a product's output; float32, or bfloat16 with out) or None. bias: C or None.
        table: T×C per-patch rows with table_rows N long (the row of each point), or None.
        p: N×2 with w_p 2×C, or None. out: N×C to write (may be x; float32 or bfloat16, the other
            inputs float32); new float32 when None.
    Returns:
        out, N×C.
    """
    rows = next(t.shape[0] for t in (x, table_rows, p) if t is not None)
    cols = next(t.shape[-1] for t in (x, table, w_p, bias) if t is not None)
    if out is None:
        like = next(t for t in (x, table, w_p) if t is not None)
        out = torch.empty(rows, cols, dtype=like.dtype, device=like.device)
    lib = _kernel_for(out, bias, table, table_rows, p, w_p)
    if x is not None and (x.dtype != out.dtype or not x.is_contiguous() or x.device != out.device):
        lib = None
    if lib is None:
        z = x.to(out.dtype) if x is not None else out.new_zeros(rows, cols)
        if table is not None:
            z = z + table[table_rows]
        if p is not None:
            z = z + p @ w_p
        if bias is not None:
            z = z + bias
        return out.copy_(F.softplus(z))
    run = lib.softplus_rows_bf16 if out.dtype == torch.bfloat16 else lib.softplus_rows
    run(_ptr(x), _ptr(table), _ptr(table_rows), _ptr(p), _ptr(w_p), _ptr(bias), out.data_ptr(), rows, cols)
    return out


def softplus_project(
    x: torch.Tensor, bias: torch.Tensor | None, weight: torch.Tensor, weight_bias: torch.Tensor | None
) -> torch.Tensor:
    """softplus(x + bias) followed by a small Linear, no autograd: x N×C (float32 or bfloat16),
    bias C, weight O×C (a Linear's weight), weight_bias O → N×O float32. The N×C activations are
    never stored."""
    lib = _kernel_for(x, bias, weight, weight_bias)
    if lib is None or x.shape[1] > 4096:
        return F.linear(F.softplus(x.float() + bias if bias is not None else x.float()), weight.float(), weight_bias)
    out = torch.empty(x.shape[0], weight.shape[0])
    run = lib.softplus_project_bf16 if x.dtype == torch.bfloat16 else lib.softplus_project
    run(
        x.data_ptr(),
        _ptr(bias),
        weight.data_ptr(),
        _ptr(weight_bias),
        out.data_ptr(),
        x.shape[0],
        x.shape[1],
        weight.shape[0],
    )
    return out


class _Softplus(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = torch.empty_like(x)
        load_kernel().softplus_rows(x.data_ptr(), None, None, None, None, None, y.data_ptr(), 1, x.numel())
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        grad_out = grad_out.contiguous()
        grad_in = torch.empty_like(grad_out)
        load_kernel().softplus_backward(grad_out.data_ptr(), y.data_ptr(), grad_in.data_ptr(), y.numel())
        return grad_in


def softplus(x: torch.Tensor) -> torch.Tensor:
    """Softplus(β=1) with autograd: any shape, float. Same values as ``F.softplus`` to float rounding."""
    if x.dtype != torch.float32 or _kernel_for(x) is None:  # the kernel reads float32 only
        return F.softplus(x)
    return _Softplus.apply(x)


class _NormSoftplus(torch.autograd.Function):
    """Training-mode BatchNorm1d + Softplus on N×C (see ``decoder_kernel.c``)."""

    @staticmethod
    def forward(ctx, x, gamma, beta, linear_bias, running_mean, running_var, momentum: float, eps: float):
        lib = load_kernel()
        rows, cols = x.shape
        sums = torch.empty(2, cols, dtype=torch.float64)
        lib.column_moments(x.data_ptr(), rows, cols, sums[0].data_ptr(), sums[1].data_ptr())
        mean64 = sums[0] / rows
        var64 = (sums[1] / rows - mean64.square()).clamp_min(0.0)
        mean, invstd = mean64.float(), (var64 + eps).rsqrt().float()
        scale = (gamma.detach() * invstd).contiguous()
        shift = (beta.detach() - mean * scale).contiguous()
        y = torch.empty_like(x)
        lib.norm_softplus(x.data_ptr(), scale.data_ptr(), shift.data_ptr(), y.data_ptr(), rows, cols)
        with torch.no_grad():  # as nn.BatchNorm1d would track the biased Linear's output
            mean_with_bias = mean64 + (linear_bias.detach().double() if linear_bias is not None else 0.0)
            running_mean.mul_(1 - momentum).add_(momentum * mean_with_bias.to(running_mean.dtype))
            unbiased = var64 * (rows / max(rows - 1, 1))
            running_var.mul_(1 - momentum).add_(momentum * unbiased.to(running_var.dtype))
        ctx.save_for_backward(x, y, mean, invstd, gamma)
        ctx.has_linear_bias = linear_bias is not None
        return y

    @staticmethod
    def backward(ctx, grad_y):
        x, y, mean, invstd, gamma = ctx.saved_tensors
        lib = load_kernel()
        rows, cols = x.shape
        grad_y = grad_y.contiguous()
        sums = torch.empty(2, cols, dtype=torch.float64)
        lib.norm_softplus_backward_sums(
            grad_y.data_ptr(),
            y.data_ptr(),
            x.data_ptr(),
            mean.data_ptr(),
            invstd.data_ptr(),
            rows,
            cols,
            sums[0].data_ptr(),
            sums[1].data_ptr(),
        )
        means = (sums / rows).float().contiguous()
        gamma32 = gamma.detach().float().contiguous()
        grad_x = torch.empty_like(x)
        lib.norm_softplus_backward_input(
            grad_y.data_ptr(),
            y.data_ptr(),
            x.data_ptr(),
            mean.data_ptr(),
            invstd.data_ptr(),
            gamma32.data_ptr(),
            means[0].data_ptr(),
            means[1].data_ptr(),
            grad_x.data_ptr(),
            rows,
            cols,
        )
        grad_gamma, grad_beta = sums[1].to(gamma.dtype), sums[0].to(gamma.dtype)
        # the Linear's bias only moves the running mean: its gradient is exactly zero
        grad_linear_bias = torch.zeros_like(grad_beta) if ctx.has_linear_bias else None
        return grad_x, grad_gamma, grad_beta, grad_linear_bias, None, None, None, None


def fused_norm_softplus_ready(norm: torch.nn.BatchNorm1d, x: torch.Tensor) -> bool:
    """Whether :func:`norm_softplus` can serve this BatchNorm on x (N×C, training, float32 CPU, kernel built)."""
    return (
        norm.training
        and norm.track_running_stats
        and norm.momentum is not None
        and norm.affine
        and type(norm) is torch.nn.BatchNorm1d
        and x.dim() == 2
        and x.shape[0] > 1
        and x.shape[1] <= 4096
        and x.dtype == torch.float32
        and x.device.type == "cpu"
        and load_kernel() is not None
    )


def norm_softplus(x: torch.Tensor, norm: torch.nn.BatchNorm1d, linear_bias: torch.Tensor | None) -> torch.Tensor:
    """softplus(norm(x + linear_bias)) in training mode, x N×C the Linear's output without its bias.

    The same values, gradients (the Linear's bias gets a zero one, as it would) and running
    statistics as the three separate modules, in four passes over x instead of eight.
    """
    norm.num_batches_tracked.add_(1)
    return _NormSoftplus.apply(
        x.contiguous(),
        norm.weight,
        norm.bias,
        linear_bias,
        norm.running_mean,
        norm.running_var,
        norm.momentum,
        norm.eps,
    )
