"""Every kind of bad motion file ends in an InputError that names the file, never a traceback."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import numpy as np
import pytest

from scale_render.cli import main
from scale_render.errors import InputError
from scale_render.motion import describe_motion, load_motion
from tests.clips import clip_path

TINY_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT LeftUpLeg
  {
    OFFSET 0.1 -0.05 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT LeftLeg
    {
      OFFSET 0 -0.42 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 -0.42 0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 0.9 0 0 0 0 0 0 0 0 0 0
0 0.9 0.01 0 0 0 0 0 0 0 0 10
0 0.9 0.02 0 0 0 0 0 0 0 0 20
"""
# "Frames:" is line 22; lines 24-26 hold the frames.


class _RunsShell:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, str):
        path.write_text(content)
    else:
        path.write_bytes(content)
    return path


def _npz(path: Path, **arrays) -> Path:
    np.savez(path, **arrays)
    return path


def _good_amass(**override):
    arrays = dict(poses=np.zeros((4, 156)), trans=np.zeros((4, 3)), mocap_framerate=np.array(60.0))
    arrays.update(override)
    return {k: v for k, v in arrays.items() if v is not None}


CASES = {
    "missing file": (lambda d: d / "nope.bvh", "no such file"),
    "empty bvh": (lambda d: _write(d / "empty.bvh", ""), "empty"),
    "blank bvh": (lambda d: _write(d / "blank.bvh", " \n\n\t\n"), "empty"),
    "empty npz": (lambda d: _write(d / "empty.npz", b""), "empty"),
    "truncated bvh": (
        lambda d: _write(d / "trunc.bvh", TINY_BVH[: TINY_BVH.index("0 0.9 0.01") + 12]),
        "line 25: expected 12 values",
    ),
    "truncated after a row": (
        lambda d: _write(d / "trunc2.bvh", TINY_BVH[: TINY_BVH.index("0 0.9 0.01")]),
        "line 22: 'Frames: 3' but only 1",
    ),
    "cut in HIERARCHY": (lambda d: _write(d / "trunc3.bvh", TINY_BVH[:200]), "MOTION"),
    "wrong column count": (
        lambda d: _write(
            d / "cols.bvh", TINY_BVH.replace("0 0.9 0.01 0 0 0 0 0 0 0 0 10", "0 0.9 0.01 0 0 0 0 0 0 0 10")
        ),
        "line 25: expected 12 values",
    ),
    "NaN in a row": (lambda d: _write(d / "nan.bvh", TINY_BVH.replace("0 0.9 0.02", "0 nan 0.02")), "line 26"),
    "inf in a row": (lambda d: _write(d / "inf.bvh", TINY_BVH.replace("0 0.9 0.02", "0 -inf 0.02")), "line 26"),
    "word in a row": (lambda d: _write(d / "word.bvh", TINY_BVH.replace("0 0.9 0.02", "0 zero 0.02")), "line 26"),
    "Frames: abc": (lambda d: _write(d / "frames.bvh", TINY_BVH.replace("Frames: 3", "Frames: abc")), "line 22"),
    "more rows than Frames": (
        lambda d: _write(d / "extra.bvh", TINY_BVH.replace("Frames: 3", "Frames: 2")),
        "line 26: more frame rows",
    ),
    "huge Frames count": (
        lambda d: _write(d / "huge.bvh", TINY_BVH.replace("Frames: 3", "Frames: 99999999999")),
        "only 3 frame rows",
    ),
    "bad Frame Time": (lambda d: _write(d / "ft.bvh", TINY_BVH.replace("0.0333333", "0")), "Frame Time"),
    "unknown channel": (
        lambda d: _write(
            d / "chan.bvh",
            TINY_BVH.replace(
                "3 Zrotation Yrotation Xrotation\n    JOINT", "3 Zrotation Yrotation Wrotation\n    JOINT"
            ),
        ),
        "line 9: unknown channel",
    ),
    "not a bvh": (lambda d: _write(d / "text.bvh", "hello world\n"), "HIERARCHY"),
    "npz in a .bvh": (lambda d: _npz(d / "x.npz", **_good_amass()).rename(d / "x.bvh") or d / "x.bvh", "zip"),
    "npz wrong-shape poses": (lambda d: _npz(d / "shape.npz", **_good_amass(poses=np.zeros((4, 50)))), "F×72"),
    "npz poses/trans frame mismatch": (lambda d: _npz(d / "mis.npz", **_good_amass(trans=np.zeros((5, 3)))), "4×3"),
    "NaN in trans": (lambda d: _npz(d / "nantrans.npz", **_good_amass(trans=np.full((4, 3), np.nan))), "NaN"),
    "missing trans": (lambda d: _npz(d / "notrans.npz", **_good_amass(trans=None)), "trans"),
    "string poses": (lambda d: _npz(d / "str.npz", **_good_amass(poses=np.array(["a"] * 4))), "poses"),
    "unknown npz layout": (lambda d: _npz(d / "other.npz", verts=np.zeros((3, 3))), "unknown .npz layout"),
    "project with bad poses": (
        lambda d: _npz(
            d / "proj.npz",
            poses=np.zeros((2, 23, 3)),
            trans=np.zeros((2, 3)),
            fps=np.array(30.0),
            format_version=np.array(1),
        ),
        "F×24×3",
    ),
    "zero fps": (lambda d: _npz(d / "fps0.npz", **_good_amass(mocap_framerate=np.array(0.0))), "frame rate"),
    "unknown extension": (lambda d: _write(d / "clip.xyz", "HIERARCHY\n"), "unknown motion file extension '.xyz'"),
    "no extension": (lambda d: _write(d / "clip", "HIERARCHY\n"), "unknown motion file extension"),
    "random bytes npz": (lambda d: _write(d / "rand.npz", np.random.default_rng(0).bytes(4096)), "rand.npz"),
    "broken zip npz": (lambda d: _write(d / "zip.npz", b"PK\x03\x04" + b"\x00" * 100), "npz"),
    "npy as npz": (
        lambda d: (np.save(d / "arr.npy", np.zeros(3)), (d / "arr.npy").rename(d / "arr.npz"))[1],
        "content is a .npy array",
    ),
    "directory": (lambda d: (d / "dir.bvh").mkdir() or d / "dir.bvh", "directory"),
    "truncated pkl": (
        lambda d: _write(d / "t.pkl", pickle.dumps({"poses": np.zeros((2, 72))}, 2)[:60]),
        "not a valid pickle",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_file_is_an_input_error_naming_it(tmp_path, case):
    make, expected = CASES[case]
    path = make(tmp_path)
    with pytest.raises(InputError) as err:
        load_motion(path)
    message = str(err.value)
    assert str(path) in message, message
    assert expected in message, message
    assert "\n" not in message


def test_pickle_with_os_system_is_refused_and_not_run(tmp_path):
    marker = tmp_path / "pwned"
    path = _write(tmp_path / "evil.pkl", pickle.dumps(_RunsShell(marker), protocol=2))
    with pytest.raises(InputError, match="refusing to unpickle .*system: only arrays are allowed") as err:
        load_motion(path)
    assert str(path) in str(err.value)
    assert not marker.exists()


def test_motion_info_error_is_one_line(tmp_path, capsys):
    path = _write(tmp_path / "frames.bvh", TINY_BVH.replace("Frames: 3", "Frames: abc"))
    assert main(["motion-info", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.endswith("\n")
    assert err.startswith(f"scale-render: error: {path}: line 22")
    assert "Traceback" not in err


def test_motion_info_success(tmp_path, capsys):
    path = _write(tmp_path / "ok.bvh", TINY_BVH)
    assert main(["motion-info", str(path)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert "frames: 3" in out and "fps: 30" in out and "duration: 0.100 s" in out
    assert "LeftLeg -> left_knee" in out and "bvh (metres)" in out


def test_describe_motion_lists_mapped_and_unmapped():
    path = clip_path("02_04.bvh")
    text = describe_motion(load_motion(path))
    lines = text.splitlines()
    assert "format: bvh (CMU ASF units)" in lines and "frames: 484" in lines and "fps: 120" in lines
    assert "duration: 4.033 s" in lines
    assert "  LeftShoulder -> left_collar" in lines and "  LeftArm -> left_shoulder" in lines
    unmapped = next(line for line in lines if line.startswith("unmapped joints"))
    assert "Neck1" in unmapped and "LHipJoint" in unmapped


def test_an_npz_declaring_an_enormous_array_is_refused_before_allocating(tmp_path):
    import io
    import zipfile

    import numpy as np

    from scale_render.errors import InputError
    from scale_render.motion import load_motion

    path = tmp_path / "huge.npz"
    with zipfile.ZipFile(path, "w") as archive:
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (10**9, 72)})
        archive.writestr("poses.npy", header.getvalue() + b"\0" * 64)
        small = io.BytesIO()
        np.save(small, np.zeros((3,), np.float32))
        archive.writestr("trans.npy", small.getvalue())
    with pytest.raises(InputError, match="declares 268.2 GiB"):
        load_motion(path)
