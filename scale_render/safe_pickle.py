"""Read pickles that should only hold arrays, without running code from the file.

Legacy SMPL model files and some SMPL-parameter files are Python-2 pickles whose arrays are
chumpy objects and whose regressors are scipy sparse matrices. A plain ``pickle.load`` would
import chumpy (unmaintained, broken on current numpy) and, worse, execute whatever callable
the file names. :func:`safe_load_pickle` resolves only the globals needed to rebuild numpy
arrays and plain containers, and even those resolve to the project's own functions: numpy
arrays and dtypes are rebuilt from their pickled description (shape, plain dtype, bytes
checked against the shape), never through numpy's ``__setstate__``; chumpy and scipy.sparse
classes resolve to inert stand-ins that only record their pickled state and are turned into
dense ``np.ndarray`` after loading. Anything else is refused with an :class:`InputError`.
"""

from __future__ import annotations

import io
import math
import pickle
import pickletools
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from scale_render.errors import InputError, read_user_bytes

# Dense copies of sparse matrices are made for the caller's convenience; past this many
# elements a "sparse matrix" is more likely a memory bomb than an SMPL regressor (24×6890).
MAX_DENSE_ELEMENTS = 50_000_000


class _StateHolder:
    """Base of the stand-ins: ``pickle`` creates it with ``__new__`` and hands it its state."""

    qualname = ""
    state: Any = None  # NEWOBJ skips __init__, and a pickle may omit the BUILD step

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        # Protocol 0/1 pickles may call the class; keep the arguments, never act on them.
        self.args = args

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _ChumpyStandIn(_StateHolder):
    """Takes the place of any ``chumpy`` class; a ``Ch`` keeps its value in ``state['x']``."""


class _SparseStandIn(_StateHolder):
    """Takes the place of a scipy.sparse csc/csr/coo matrix; ``layout`` is which one."""

    layout = ""


def _make_stand_in(base: type, module: str, name: str, **attrs: Any) -> type:
    return type(name, (base,), {"qualname": f"{module}.{name}", **attrs})


# ---------------------------------------------------------------------------------------------
# numpy, rebuilt from the pickled description instead of numpy's own __setstate__: that one
# trusts the data (an object-dtype array given raw bytes turns them into PyObject pointers and
# crashes the interpreter; pickled dtype flags are taken as given), so only plain dtypes are
# accepted here and the bytes are checked against the shape before np.frombuffer sees them.

MAX_ARRAY_ELEMENTS = 2**31
_DTYPE_KINDS = set("biufcSUO")


class _BadArray(pickle.UnpicklingError):
    """A numpy array or dtype description this loader will not rebuild."""


class _DtypeStandIn(_StateHolder):
    """``numpy.dtype(typestr, align, copy)`` + its BUILD state, turned into a plain np.dtype on demand."""

    qualname = "numpy.dtype"
    _cached: tuple[Any, np.dtype] | None = None

    @property
    def value(self) -> np.dtype:
        # Pickles share one dtype among many arrays and scalars; build it once per state.
        if self._cached is None or self._cached[0] is not self.state:
            self._cached = (self.state, self._build())
        return self._cached[1]

    def _build(self) -> np.dtype:
        typestr = self.args[0] if self.args else None
        if (
            not isinstance(typestr, str)
            or len(typestr) < 2
            or typestr[0] not in _DTYPE_KINDS
            or not typestr[1:].isascii()
            or not typestr[1:].isdigit()
        ):
            raise _BadArray(f"unsupported dtype {typestr!r} (plain numeric, bool, string or object only)")
        kind, size = typestr[0], int(typestr[1:])
        state = self.state if isinstance(self.state, tuple) else ()
        # State (version ≥ 3): (version, byte order, subarray, names, fields, itemsize, alignment, flags[, metadata]).
        if len(state) >= 6 and isinstance(state[0], int):
            order, subarray, names, fields, itemsize = state[1:6]
            if subarray is not None or names is not None or fields is not None:
                raise _BadArray("structured and sub-array dtypes are not supported")
            if kind in "SU" and isinstance(itemsize, int) and itemsize >= 0:
                size = itemsize  # flexible types carry their real size here, in bytes
        else:
            order = "="
        if order not in ("<", ">", "=", "|"):
            raise _BadArray(f"bad byte order {order!r}")
        if kind == "O":
            return np.dtype(object)
        if kind == "U":
            size //= 4
        try:
            return np.dtype(f"{'' if order == '|' else order}{kind}{size}")
        except TypeError as exc:
            raise _BadArray(f"unsupported dtype {typestr!r}: {exc}") from None


def _as_dtype(obj: Any) -> np.dtype:
    if not isinstance(obj, _DtypeStandIn):
        raise _BadArray(f"expected a dtype, got {type(obj).__name__}")
    return obj.value


def _raw_bytes(data: Any) -> bytes:
    # Python-2 byte strings arrive as latin-1 decoded str; latin-1 maps them back 1:1.
    if isinstance(data, str):
        return data.encode("latin1")
    if isinstance(data, (bytes, bytearray, memoryview, pickle.PickleBuffer)):
        return bytes(data)
    raise _BadArray(f"array data must be bytes, got {type(data).__name__}")


def _array_from(shape: Any, dtype: np.dtype, data: Any, fortran: bool) -> np.ndarray:
    """A fresh array of ``shape`` from pickled ``data`` (raw bytes, or a list for object arrays)."""
    if isinstance(shape, int):
        shape = (shape,)
    if not isinstance(shape, tuple) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise _BadArray(f"bad array shape {shape!r}")
    count = math.prod(shape)
    if count > MAX_ARRAY_ELEMENTS:
        raise _BadArray(f"array of {count} elements is too large")
    order = "F" if fortran else "C"
    if dtype.kind == "O":
        if not isinstance(data, list) or len(data) != count:
            raise _BadArray("object array data must be a list with one item per element")
        out = np.empty(count, dtype=object)
        out[:] = data if count else []
        return out.reshape(shape, order=order)
    raw = _raw_bytes(data)
    if len(raw) != count * dtype.itemsize:
        raise _BadArray(f"array data is {len(raw)} bytes, shape {shape} of {dtype} needs {count * dtype.itemsize}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape, order=order).copy()


class _ArrayStandIn(_StateHolder):
    """``numpy.ndarray``: ``_reconstruct`` makes an empty one, BUILD gives it (version, shape, dtype, fortran, data)."""

    qualname = "numpy.ndarray"
    value: np.ndarray | None = None

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise _BadArray("bad ndarray state")
        shape, dtype, fortran, data = state[-4:]
        self.value = _array_from(shape, _as_dtype(dtype), data, bool(fortran))


def _reconstruct(cls: Any, shape: Any = None, typecode: Any = None) -> _ArrayStandIn:
    if cls is not _ArrayStandIn:
        raise _BadArray("_reconstruct is only allowed for numpy.ndarray")
    return _ArrayStandIn()


def _scalar(dtype: Any, data: Any = None) -> Any:
    """``numpy.core.multiarray.scalar``: one element of ``dtype`` from its raw bytes (objects pass through)."""
    dt = _as_dtype(dtype)
    if dt.kind == "O":
        return data
    raw = _raw_bytes(data)
    if len(raw) != dt.itemsize:
        raise _BadArray(f"scalar data is {len(raw)} bytes, {dt} needs {dt.itemsize}")
    return np.frombuffer(raw, dtype=dt)[0]


def _frombuffer(buf: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
    """``numpy.core.numeric._frombuffer`` (protocol 5 arrays)."""
    dt = dtype.value if isinstance(dtype, _DtypeStandIn) else None
    if dt is None or dt.kind == "O":
        raise _BadArray("protocol-5 array data needs a plain dtype")
    return _array_from(shape, dt, buf, order == "F")


_NUMPY_GLOBALS = {
    ("numpy", "ndarray"): _ArrayStandIn,
    ("numpy", "dtype"): _DtypeStandIn,
    **{(m, "_reconstruct"): _reconstruct for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(m, "scalar"): _scalar for m in ("numpy.core.multiarray", "numpy._core.multiarray")},
    **{(m, "_frombuffer"): _frombuffer for m in ("numpy.core.numeric", "numpy._core.numeric")},
}

# Inert builtins that pickles use for containers, bytes and old-style object creation.
# (Not bytearray: ``bytearray(10**10)`` would be a one-opcode memory bomb.)
_BUILTIN_GLOBALS = {
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "object"),
    ("builtins", "complex"),
    ("builtins", "slice"),
    ("__builtin__", "set"),
    ("__builtin__", "frozenset"),
    ("__builtin__", "object"),
    ("__builtin__", "complex"),
    ("__builtin__", "slice"),
    ("_codecs", "encode"),
    ("copyreg", "_reconstructor"),
    ("copy_reg", "_reconstructor"),
    ("collections", "OrderedDict"),
}

_SPARSE_MODULES = {
    "csc_matrix": ("scipy.sparse.csc", "scipy.sparse._csc"),
    "csr_matrix": ("scipy.sparse.csr", "scipy.sparse._csr"),
    "coo_matrix": ("scipy.sparse.coo", "scipy.sparse._coo"),
}


def _bytes(*args: Any) -> bytes:
    """``bytes()`` for the forms pickles use (``bytes()``, ``bytes(list)``, ``bytes(str, enc)``), never ``bytes(n)``.

    Python 3 writes empty bytes as ``bytes()`` at protocols 0-2; ``bytes(10**10)`` would be a
    one-opcode memory bomb.
    """
    if args and not isinstance(args[0], (str, bytes, list, tuple)):
        raise pickle.UnpicklingError(f"refusing bytes({type(args[0]).__name__})")
    return bytes(*args)


class _RestrictedUnpickler(pickle.Unpickler):
    """An unpickler whose ``find_class`` knows arrays, containers and inert stand-ins only."""

    def __init__(self, file: Any, path: str) -> None:
        super().__init__(file, encoding="latin1")
        self._path = path
        self._stand_ins: dict[tuple[str, str], type] = {}

    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key in _NUMPY_GLOBALS:
            return _NUMPY_GLOBALS[key]
        if key in _BUILTIN_GLOBALS:
            # Python-2 names (copy_reg, __builtin__) are mapped by the default implementation.
            return super().find_class(module, name)
        if key in (("builtins", "bytes"), ("__builtin__", "bytes")):
            return _bytes
        if module == "chumpy" or module.startswith("chumpy."):
            return self._stand_in(_ChumpyStandIn, module, name)
        if name in _SPARSE_MODULES and module in _SPARSE_MODULES[name]:
            return self._stand_in(_SparseStandIn, module, name, layout=name[:3])
        raise InputError(self._path, f"refusing to unpickle {module}.{name}: only arrays are allowed")

    def _stand_in(self, base: type, module: str, name: str, **attrs: Any) -> type:
        if (module, name) not in self._stand_ins:
            self._stand_ins[(module, name)] = _make_stand_in(base, module, name, **attrs)
        return self._stand_ins[(module, name)]


def safe_load_pickle(path: str | Path) -> Any:
    """Unpickle ``path`` allowing only numpy arrays, plain containers, chumpy and sparse matrices.

    Args:
        path: a pickle written by Python 2 or 3 (Python-2 byte strings are decoded as latin-1).
    Returns:
        The top-level object (usually a dict), with every chumpy object replaced by its value
        array and every scipy sparse matrix by a dense ``np.ndarray``, recursively through
        dicts, lists, tuples and sets.
    Raises:
        InputError: the file is missing, truncated or corrupt, names any other global
            (``os.system``, ``builtins.eval``, ...), or holds a chumpy expression without a stored value.
    """
    path = str(path)
    data = read_user_bytes(path, "a pickle file")
    try:
        _check_opcodes(data, path)
        obj = _RestrictedUnpickler(io.BytesIO(data), path).load()
    except InputError:
        raise
    except RecursionError:
        raise InputError(path, "not a valid pickle: nested too deeply") from None
    except MemoryError:
        raise InputError(path, "not a valid pickle: it asks for more memory than is available") from None
    except _BadArray as exc:
        raise InputError(path, f"not a valid pickle: {exc}") from None
    except Exception as exc:
        # Only whitelisted constructors can run, so whatever they raise (UnpicklingError,
        # ValueError from numpy, LookupError from _codecs.encode with a mangled codec name, ...)
        # means the data is malformed.
        raise InputError(path, f"not a valid pickle ({type(exc).__name__}: {exc})") from None
    try:
        return _to_plain(obj, path, {})
    except RecursionError:
        raise InputError(path, "pickle nests containers too deeply") from None


def _check_opcodes(data: bytes, path: str) -> None:
    """Walk the opcodes without building anything: a declared length (BINBYTES8, BYTEARRAY8)
    beyond the end of the file is caught here, before the C unpickler allocates it."""
    try:
        for _ in pickletools.genops(io.BytesIO(data)):
            pass
    except Exception as exc:  # genops raises ValueError for bad opcodes/lengths, others for mangled args
        raise InputError(path, f"not a valid pickle ({exc})") from None


def _to_plain(obj: Any, path: str, memo: dict[int, Any]) -> Any:
    """``obj`` with stand-ins replaced by arrays; ``memo`` keeps shared and cyclic references intact."""
    if isinstance(obj, (str, bytes, int, float, complex, bool, type(None), np.generic, np.dtype)):
        return obj
    if id(obj) in memo:
        return memo[id(obj)]
    if isinstance(obj, _ArrayStandIn):
        if obj.value is None:
            raise InputError(path, "a pickled numpy array has no data")
        out_array = memo[id(obj)] = obj.value
        if out_array.dtype.kind == "O":
            for i, item in enumerate(out_array.flat):
                out_array.flat[i] = _to_plain(item, path, memo)
        return out_array
    if isinstance(obj, _DtypeStandIn):
        try:
            out_dtype = memo[id(obj)] = obj.value
        except _BadArray as exc:
            raise InputError(path, f"not a valid pickle: {exc}") from None
        return out_dtype
    if isinstance(obj, np.ndarray):
        return obj
    if isinstance(obj, _ChumpyStandIn):
        out = memo[id(obj)] = _chumpy_value(obj, path, memo)
        return out
    if isinstance(obj, _SparseStandIn):
        out = memo[id(obj)] = _sparse_to_dense(obj, path, memo)
        return out
    if isinstance(obj, dict):
        out_dict: dict = OrderedDict() if isinstance(obj, OrderedDict) else {}
        memo[id(obj)] = out_dict
        for k, v in obj.items():
            out_dict[_to_plain(k, path, memo)] = _to_plain(v, path, memo)
        return out_dict
    if isinstance(obj, list):
        out_list: list = []
        memo[id(obj)] = out_list
        out_list.extend(_to_plain(v, path, memo) for v in obj)
        return out_list
    if isinstance(obj, tuple):
        # A tuple cannot contain itself without a mutable in between, so no memo placeholder.
        out_tuple = tuple(_to_plain(v, path, memo) for v in obj)
        memo[id(obj)] = out_tuple
        return out_tuple
    if isinstance(obj, (set, frozenset)):
        out_set = type(obj)(_to_plain(v, path, memo) for v in obj)
        memo[id(obj)] = out_set
        return out_set
    # slice, complex, bare ``object()``: inert, return as unpickled.
    return obj


def _state_dict(holder: _StateHolder) -> dict:
    state = holder.state
    # (dict, slots) pairs are how pickle stores objects with __slots__.
    if isinstance(state, tuple) and len(state) == 2 and isinstance(state[0], dict):
        state = state[0]
    return state if isinstance(state, dict) else {}


def _chumpy_value(holder: _ChumpyStandIn, path: str, memo: dict[int, Any]) -> np.ndarray:
    """The value array of a pickled chumpy object: its ``x`` term (chumpy ``Ch`` objects store no other value)."""
    state = _state_dict(holder)
    if "x" not in state:
        raise InputError(
            path,
            f"chumpy object {holder.qualname} has no stored value 'x' "
            "(only plain chumpy arrays can be read without chumpy)",
        )
    value = _to_plain(state["x"], path, memo)
    try:
        return np.asarray(value)
    except (ValueError, TypeError) as exc:
        raise InputError(path, f"chumpy object {holder.qualname}: value is not an array ({exc})") from None


def _sparse_to_dense(holder: _SparseStandIn, path: str, memo: dict[int, Any]) -> np.ndarray:
    """Dense copy of a pickled scipy csc/csr/coo matrix, validated so bad indices raise InputError."""
    state = {k: _to_plain(v, path, memo) for k, v in _state_dict(holder).items()}
    what = f"sparse matrix {holder.qualname}"
    shape = state.get("_shape", state.get("shape"))
    try:
        n_rows, n_cols = (int(s) for s in shape)
        data = np.asarray(state["data"])
        if data.dtype.kind not in "biufc":
            raise ValueError("non-numeric data")
        if holder.layout == "coo":
            # scipy ≥ 1.13 stores (row, col) as 'coords'; older versions as 'row' and 'col'.
            row, col = state["coords"] if "coords" in state else (state["row"], state["col"])
            rows = np.asarray(row, dtype=np.int64)
            cols = np.asarray(col, dtype=np.int64)
        else:
            indices = np.asarray(state["indices"], dtype=np.int64)
            indptr = np.asarray(state["indptr"], dtype=np.int64)
            n_major = n_cols if holder.layout == "csc" else n_rows
            if (
                indptr.shape != (n_major + 1,)
                or indptr[0] != 0
                or np.any(np.diff(indptr) < 0)
                or indptr[-1] != indices.size
            ):
                raise ValueError("inconsistent indptr")
            major = np.repeat(np.arange(n_major), np.diff(indptr))
            rows, cols = (indices, major) if holder.layout == "csc" else (major, indices)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise InputError(path, f"{what}: malformed state ({exc})") from None
    if n_rows < 0 or n_cols < 0 or n_rows * n_cols > MAX_DENSE_ELEMENTS:
        raise InputError(path, f"{what}: shape {n_rows}×{n_cols} is out of range")
    if not (data.ndim == rows.ndim == cols.ndim == 1 and data.size == rows.size == cols.size):
        raise InputError(path, f"{what}: data and index arrays differ in length")
    if rows.size and (rows.min() < 0 or rows.max() >= n_rows or cols.min() < 0 or cols.max() >= n_cols):
        raise InputError(path, f"{what}: an index lies outside the {n_rows}×{n_cols} shape")
    dense = np.zeros((n_rows, n_cols), dtype=data.dtype)
    # scipy sums duplicate entries; add.at does the same.
    np.add.at(dense, (rows, cols), data)
    return dense
