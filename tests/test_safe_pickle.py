"""The restricted unpickler: arrays, containers, chumpy and sparse stand-ins in; any code execution out."""

from __future__ import annotations

import builtins
import os
import pickle
import struct
import subprocess
import sys
import types

import numpy as np
import pytest

from scale_render.errors import InputError
from scale_render.safe_pickle import safe_load_pickle


def _dump(tmp_path, obj, protocol=2, name="x.pkl"):
    path = tmp_path / name
    path.write_bytes(pickle.dumps(obj, protocol=protocol))
    return path


@pytest.mark.parametrize("protocol", range(0, pickle.HIGHEST_PROTOCOL + 1))
def test_arrays_and_containers_round_trip(tmp_path, protocol):
    obj = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3),
        "b": [np.int64(3), (1.5, "s")],
        "c": {"nested": np.array([True, False])},
        "d": {1, 2},
        "e": np.float64(30.0),
    }
    out = safe_load_pickle(_dump(tmp_path, obj, protocol))
    np.testing.assert_array_equal(out["a"], obj["a"])
    assert out["a"].dtype == np.float32
    assert out["b"] == [3, (1.5, "s")] and out["d"] == {1, 2} and out["e"] == 30.0
    np.testing.assert_array_equal(out["c"]["nested"], [True, False])


_DTYPES = ["?", "i1", "i2", "i4", "i8", "u1", "u2", "u4", "u8", "f2", "f4", "f8", ">f8", ">i4", "c8", "c16", "S5", "U3"]


@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_every_plain_dtype_round_trips(tmp_path, protocol):
    rng = np.random.default_rng(0)
    arrays = {dt: rng.integers(0, 100, size=(2, 3)).astype(dt) for dt in _DTYPES}
    arrays["fortran"] = np.asfortranarray(np.arange(12.0).reshape(3, 4))
    arrays["strided"] = np.arange(20.0)[::3]
    arrays["zero_d"] = np.array(7.5)
    arrays["empty"] = np.zeros((0, 4), np.float32)
    arrays["objects"] = np.array(["a", None, 3], dtype=object)
    scalars = {dt: np.array([1], dtype=dt)[0] for dt in _DTYPES}
    out = safe_load_pickle(_dump(tmp_path, {"arrays": arrays, "scalars": scalars}, protocol))
    for key, a in arrays.items():
        b = out["arrays"][key]
        assert type(b) is np.ndarray and b.dtype == a.dtype and b.shape == a.shape, key
        np.testing.assert_array_equal(b, a)
        assert b.flags.writeable
    for key, a in scalars.items():
        assert out["scalars"][key] == a and out["scalars"][key].dtype == a.dtype, key


def _object_array_from_raw_bytes() -> bytes:
    """An int array pickle whose dtype says 'object': numpy's own __setstate__ takes the bytes as pointers."""
    raw = pickle.dumps(np.arange(4, dtype=np.int64) + 12345678, protocol=2)
    assert raw.count(b"X\x02\x00\x00\x00i8") == 1
    return raw.replace(b"X\x02\x00\x00\x00i8", b"X\x02\x00\x00\x00O8")


def test_object_dtype_over_raw_bytes_is_refused(tmp_path):
    # Loading this with pickle.load segfaults the interpreter (tried here on numpy 2.4).
    path = tmp_path / "pointers.pkl"
    path.write_bytes(_object_array_from_raw_bytes())
    with pytest.raises(InputError, match="object array data must be a list"):
        safe_load_pickle(path)


@pytest.mark.parametrize("typestr", [b"V8", b"M8", b"O8\x00", b"f8junk"])
def test_unsupported_dtypes_are_refused(tmp_path, typestr):
    raw = pickle.dumps(np.arange(4.0), protocol=2).replace(
        b"X\x02\x00\x00\x00f8", b"X" + struct.pack("<I", len(typestr)) + typestr
    )
    path = tmp_path / "dtype.pkl"
    path.write_bytes(raw)
    with pytest.raises(InputError):
        safe_load_pickle(path)


def test_array_data_must_match_its_shape(tmp_path):
    raw = pickle.dumps(np.arange(4.0), protocol=2)
    path = tmp_path / "short.pkl"
    path.write_bytes(raw.replace(b"K\x04\x85", b"K\x05\x85", 1))  # shape (5,), 32 bytes of data
    with pytest.raises(InputError, match="needs 40"):
        safe_load_pickle(path)


def _py2_float_array(values: list[float]) -> bytes:
    """The bytes Python 2 + numpy 1.x write for ``np.array(values)`` at protocol 2 (py2 str = SHORT_BINSTRING)."""
    data = struct.pack(f"<{len(values)}d", *values)
    return (
        b"cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nK\x00\x85U\x01b\x87R"
        b"(K\x01K" + bytes([len(values)]) + b"\x85cnumpy\ndtype\nU\x02f8K\x00K\x01\x87R"
        b"(K\x03U\x01<NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tb\x89U" + bytes([len(data)]) + data + b"tb"
    )


def test_python2_pickle_with_latin1_bytes(tmp_path):
    # Values whose IEEE bytes include 0x80-0xff: only latin-1 decoding keeps them intact.
    values = [1.5, -2.25, 1e300, -0.0]
    body = b"\x80\x02}(U\x09shapedirs" + _py2_float_array(values) + b"U\x07bs_typeU\x07lrotminu."
    path = tmp_path / "py2.pkl"
    path.write_bytes(body)
    out = safe_load_pickle(path)
    assert out["bs_type"] == "lrotmin"
    np.testing.assert_array_equal(out["shapedirs"], values)


@pytest.mark.parametrize("module", [b"numpy.core.multiarray", b"numpy._core.multiarray"])
def test_both_numpy_module_names(tmp_path, module):
    raw = pickle.dumps(np.arange(4.0), protocol=2)
    for old in (b"numpy.core.multiarray", b"numpy._core.multiarray"):
        raw = raw.replace(old, module)
    path = tmp_path / "np.pkl"
    path.write_bytes(raw)
    np.testing.assert_array_equal(safe_load_pickle(path), np.arange(4.0))


@pytest.fixture
def fake_chumpy(monkeypatch):
    """A ``chumpy.ch.Ch`` / ``chumpy.reordering.Select`` importable only while pickling."""
    pkg, ch, reordering = (
        types.ModuleType("chumpy"),
        types.ModuleType("chumpy.ch"),
        types.ModuleType("chumpy.reordering"),
    )

    class Ch:
        def __init__(self, x):
            self.x = np.asarray(x, np.float64)
            self._dirty_vars = set()
            self.dterms = ["x"]

    class Select:
        def __init__(self, a):
            self.a = a
            self.idxs = np.array([0])

    for cls, mod in ((Ch, ch), (Select, reordering)):
        cls.__module__, cls.__qualname__ = mod.__name__, cls.__name__
        setattr(mod, cls.__name__, cls)
    for mod in (pkg, ch, reordering):
        monkeypatch.setitem(sys.modules, mod.__name__, mod)
    yield types.SimpleNamespace(Ch=Ch, Select=Select)


def _unimport_chumpy():
    for name in ("chumpy", "chumpy.ch", "chumpy.reordering"):
        sys.modules.pop(name, None)


@pytest.mark.parametrize("protocol", [0, 1, 2, 5])
def test_chumpy_objects_become_arrays(tmp_path, fake_chumpy, protocol):
    shapedirs = fake_chumpy.Ch(np.arange(12.0).reshape(2, 3, 2))
    model = {
        "shapedirs": shapedirs,
        "J": [fake_chumpy.Ch([1.0, 2.0]), (fake_chumpy.Ch(3.0),)],
        "same": shapedirs,
        "f": np.array([[0, 1, 2]], dtype=np.uint32),
    }
    path = _dump(tmp_path, model, protocol)
    _unimport_chumpy()  # the loader must not need chumpy at all
    out = safe_load_pickle(path)
    assert type(out["shapedirs"]) is np.ndarray
    np.testing.assert_array_equal(out["shapedirs"], np.arange(12.0).reshape(2, 3, 2))
    np.testing.assert_array_equal(out["J"][0], [1.0, 2.0])
    assert out["J"][1][0] == 3.0 and isinstance(out["J"][1], tuple)
    assert out["same"] is out["shapedirs"]
    assert "chumpy" not in sys.modules


def test_chumpy_expression_without_value_is_refused(tmp_path, fake_chumpy):
    path = _dump(tmp_path, {"J": fake_chumpy.Select(fake_chumpy.Ch([1.0]))})
    _unimport_chumpy()
    with pytest.raises(InputError, match="chumpy.reordering.Select has no stored value"):
        safe_load_pickle(path)


def test_sparse_matrices_become_dense(tmp_path):
    sp = pytest.importorskip("scipy.sparse")
    dense = np.array([[0.0, 1.5, 0.0, 0.0], [2.0, 0.0, 0.0, -3.0], [0.0, 0.0, 0.0, 0.0]])
    obj = {"csc": sp.csc_matrix(dense), "csr": sp.csr_matrix(dense), "coo": sp.coo_matrix(dense)}
    for protocol in (2, 5):
        out = safe_load_pickle(_dump(tmp_path, obj, protocol))
        for key in obj:
            assert type(out[key]) is np.ndarray
            np.testing.assert_array_equal(out[key], dense)
    # Python-2 era module names (scipy.sparse.csc) resolve the same way.
    raw = pickle.dumps(obj["csc"], protocol=2).replace(b"scipy.sparse._csc", b"scipy.sparse.csc")
    path = tmp_path / "old.pkl"
    path.write_bytes(raw)
    np.testing.assert_array_equal(safe_load_pickle(path), dense)


def test_malformed_sparse_is_an_input_error(tmp_path):
    sp = pytest.importorskip("scipy.sparse")
    bad_index = sp.csc_matrix(np.eye(3))
    bad_index.indices = bad_index.indices.copy()
    bad_index.indices[0] = 7
    with pytest.raises(InputError, match="outside"):
        safe_load_pickle(_dump(tmp_path, bad_index, name="a.pkl"))
    bomb = sp.csr_matrix((10**5, 10**5))
    with pytest.raises(InputError, match="out of range"):
        safe_load_pickle(_dump(tmp_path, bomb, name="b.pkl"))


class _Reduce:
    def __init__(self, fn, args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return (self.fn, self.args)


@pytest.mark.parametrize(
    "fn, args, shown",
    [
        (os.system, ("touch {marker}",), "system"),
        (builtins.eval, ("open({marker!r}, 'w')",), "eval"),
        (builtins.exec, ("open({marker!r}, 'w')",), "exec"),
        (subprocess.call, (["touch", "{marker}"],), r"\.call"),
        (builtins.getattr, (1, "real"), "getattr"),
        (np.load, ("{marker}",), "numpy.load"),
    ],
)
@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_code_execution_is_refused(tmp_path, fn, args, shown, protocol):
    marker = str(tmp_path / "pwned")
    args = tuple(
        a.format(marker=marker)
        if isinstance(a, str)
        else [x.format(marker=marker) for x in a]
        if isinstance(a, list)
        else a
        for a in args
    )
    path = _dump(tmp_path, {"poses": _Reduce(fn, args)}, protocol)
    # Protocols 0-2 name globals the Python-2 way (__builtin__.eval, commands.call).
    with pytest.raises(InputError, match=f"refusing to unpickle .*{shown}: only arrays are allowed") as err:
        safe_load_pickle(path)
    assert str(path) in str(err.value)
    assert not os.path.exists(marker)


def test_cycles_are_kept(tmp_path):
    a: list = [np.zeros(2)]
    a.append(a)
    out = safe_load_pickle(_dump(tmp_path, {"a": a}))
    assert out["a"][1] is out["a"]


@pytest.mark.parametrize(
    "content",
    [b"", b"\x80\x02}q\x00(X\x01\x00\x00", b"not a pickle at all", b"\x80\x05\x95\xff\xff\xff\xff\xff\xff\xff\x7f"],
)
def test_corrupt_or_truncated_is_an_input_error(tmp_path, content):
    path = tmp_path / "bad.pkl"
    path.write_bytes(content)
    with pytest.raises(InputError) as err:
        safe_load_pickle(path)
    assert str(path) in str(err.value)


def test_truncated_real_pickle_at_every_length(tmp_path):
    raw = pickle.dumps({"poses": np.arange(30.0).reshape(5, 6), "name": "x"}, protocol=2)
    path = tmp_path / "cut.pkl"
    for n in range(0, len(raw) - 1, 7):
        path.write_bytes(raw[:n])
        with pytest.raises(InputError):
            safe_load_pickle(path)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        safe_load_pickle(tmp_path / "absent.pkl")
