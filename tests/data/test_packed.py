"""The packed SCALE format: round trip, validation, atomic writes, the split by sequence."""

import numpy as np
import pytest

from scale_render.data.packed import (
    Sample,
    list_samples,
    read_meta,
    read_sample,
    split_sequences,
    write_meta,
    write_sample,
)
from scale_render.errors import InputError


def make_sample(n=100, r=8, frame=3) -> Sample:
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return Sample(
        posmap=rng.normal(size=(r, r, 3)).astype(np.float32),
        body_verts=rng.normal(size=(50, 3)),
        points=rng.normal(size=(n, 3)),
        normals=normals,
        colors=rng.random((n, 3)),
        pose=rng.normal(size=(24, 3)),
        trans=rng.normal(size=3),
        outfit="skirt",
        sequence="walk_001",
        frame=frame,
    )


def test_round_trip_with_the_official_keys(tmp_path):
    sample = make_sample()
    path = tmp_path / "train" / f"{sample.name}.npz"
    write_sample(path, sample)
    with np.load(path, allow_pickle=False) as npz:
        assert {
            "posmap8",
            "body_verts",
            "scan_pc",
            "scan_n",
            "scan_name",
            "scan_c",
            "pose",
            "outfit",
            "sequence",
            "frame",
        } <= set(npz.files)
        assert npz["scan_pc"].dtype == np.float32 and str(npz["scan_name"]) == "walk_001_00003"
    back = read_sample(path)
    assert np.allclose(back.points, sample.points, atol=1e-6) and back.frame == 3 and back.outfit == "skirt"
    assert not list(path.parent.glob(".*.tmp"))


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("normals", np.ones((100, 3)), "unit length"),
        ("colors", np.full((100, 3), 1.5), r"\[0, 1\]"),
        ("points", np.full((100, 3), np.nan), "NaN"),
        ("pose", np.zeros((23, 3)), "pose: expected shape"),
    ],
)
def test_bad_samples_are_refused(tmp_path, field, value, message):
    sample = make_sample()
    setattr(sample, field, value)
    with pytest.raises(InputError, match=message):
        write_sample(tmp_path / "x.npz", sample)
    assert not list(tmp_path.iterdir()) or not (tmp_path / "x.npz").exists()


def test_reading_garbage_names_the_file(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz"):
        read_sample(bad)
    np.savez(tmp_path / "nokeys.npz", foo=np.zeros(3))
    with pytest.raises(InputError, match="missing key"):
        read_sample(tmp_path / "nokeys.npz")
    with pytest.raises(InputError, match="meta.json"):
        read_meta(tmp_path)


def test_split_is_by_sequence_seeded_and_roughly_70_30():
    names = [f"seq{i:02d}" for i in range(20)]
    split = split_sequences(names, 0.3, seed=1)
    assert sum(v == "test" for v in split.values()) == 6
    assert split == split_sequences(list(reversed(names)), 0.3, seed=1)
    assert split != split_sequences(names, 0.3, seed=2)
    two = split_sequences(["a", "b"], 0.3, 0)
    assert sorted(two.values()) == ["test", "train"]


def test_meta_and_listing(tmp_path):
    write_meta(tmp_path, {"outfit": "skirt"})
    assert read_meta(tmp_path)["outfit"] == "skirt"
    for frame in (2, 0, 1):
        s = make_sample(frame=frame)
        write_sample(tmp_path / "test" / f"{s.name}.npz", s)
    assert [p.name for p in list_samples(tmp_path, "test")] == [f"walk_001_0000{i}.npz" for i in range(3)]
    with pytest.raises(InputError):
        list_samples(tmp_path, "train")
