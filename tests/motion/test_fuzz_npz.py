"""AMASS .npz files with mutated .npy headers (shapes, dtypes, orders) and mutated bytes: the
loader returns a valid Motion or raises InputError naming the file, nothing else, and never
allocates what a header merely declares."""

from __future__ import annotations

import io
import tempfile
import zipfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scale_render.errors import InputError
from scale_render.motion import load_motion

FRAMES = 6


def amass_members() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "poses": (0.1 * rng.standard_normal((FRAMES, 156))).astype(np.float64),
        "trans": rng.standard_normal((FRAMES, 3)).astype(np.float64),
        "mocap_framerate": np.array(120.0),
        "betas": np.zeros(16),
        "gender": np.array("neutral"),
    }


def npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def header_variant(raw: bytes, shape: str, descr: str, fortran: str) -> bytes:
    """The .npy ``raw`` with its header dict replaced (padded to the format's 64-byte alignment);
    the data bytes stay as they were: a header may now promise far more, or other, data."""
    header_len = int.from_bytes(raw[8:10], "little")
    data = raw[10 + header_len :]
    header = f"{{'descr': {descr}, 'fortran_order': {fortran}, 'shape': {shape}, }}"
    total = 10 + len(header) + 1
    header += " " * (-total % 64) + "\n"
    return raw[:8] + len(header).to_bytes(2, "little") + header.encode("latin1") + data


SHAPES = [
    "(6, 156)",
    "(6,)",
    "()",
    "(0, 156)",
    "(10**12, 156)",
    "(4294967296, 4294967296)",
    "(-1, 3)",
    "(6, 156, 2)",
    "(6, 3)",
    "(1, 156)",
    "'six'",
    "(6.5, 3)",
]
DESCRS = ["'<f8'", "'<f4'", "'>f8'", "'<i8'", "'|O'", "'<U7'", "'<c16'", "'|b1'", "'V8'", "'<f2'", "[('a', '<f8')]"]


def write_npz(path: Path, members: dict[str, bytes]) -> None:
    with zipfile.ZipFile(path, "w") as archive:
        for name, raw in members.items():
            archive.writestr(f"{name}.npy", raw)


def check(path: Path) -> None:
    try:
        motion = load_motion(path)
    except InputError as err:
        assert str(path) in str(err)
        return
    assert motion.num_frames >= 1 and motion.poses.shape == (motion.num_frames, 24, 3)
    assert np.isfinite(motion.poses).all() and np.isfinite(motion.trans).all() and motion.fps > 0


def test_the_seed_is_a_valid_motion(tmp_path):
    write_npz(tmp_path / "seed.npz", {k: npy_bytes(v) for k, v in amass_members().items()})
    motion = load_motion(tmp_path / "seed.npz")
    assert motion.num_frames == FRAMES and motion.fps == 120.0


@settings(max_examples=150, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    member=st.sampled_from(["poses", "trans", "mocap_framerate"]),
    shape=st.sampled_from(SHAPES),
    descr=st.sampled_from(DESCRS),
    fortran=st.sampled_from(["False", "True"]),
)
def test_a_mutated_npy_header_is_refused_in_one_line_or_read(member, shape, descr, fortran):
    members = {k: npy_bytes(v) for k, v in amass_members().items()}
    members[member] = header_variant(members[member], shape, descr, fortran)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "mutated.npz"
        write_npz(path, members)
        check(path)


@settings(max_examples=100, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_archive_bytes_are_refused_in_one_line_or_read(data):
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "seed.npz"
        write_npz(path, {k: npy_bytes(v) for k, v in amass_members().items()})
        raw = bytearray(path.read_bytes())
        for _ in range(data.draw(st.integers(1, 8))):
            at = data.draw(st.integers(0, len(raw) - 1))
            raw[at] = data.draw(st.integers(0, 255))
        if data.draw(st.booleans()):
            raw = raw[: data.draw(st.integers(0, len(raw)))]
        path.write_bytes(bytes(raw))
        check(path)


def test_an_archive_of_a_zip_version_python_cannot_read_is_refused_in_one_line(tmp_path):
    """Found by the test above (seed 235): zipfile raises NotImplementedError for a member whose
    "version needed to extract" it does not support."""
    path = tmp_path / "future.npz"
    write_npz(path, {k: npy_bytes(v) for k, v in amass_members().items()})
    raw = bytearray(path.read_bytes())
    directory = raw.index(b"PK\x01\x02")  # the first central-directory entry
    raw[directory + 6] = 64  # version needed to extract: 6.4
    path.write_bytes(bytes(raw))
    try:
        load_motion(path)
    except InputError as err:
        assert str(path) in str(err) and "\n" not in str(err) and "version" in str(err)
    else:
        raise AssertionError("a zip version Python cannot read was loaded")
