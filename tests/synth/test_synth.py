"""``synth``: the packed dataset it writes, determinism, resume after an interruption."""

import numpy as np
import pytest

from scale_render.data.packed import list_samples, read_meta, read_sample
from scale_render.synth.config import SynthConfig
from scale_render.synth.dataset import generate


def config(out, outfit="shortlong", **kw) -> SynthConfig:
    return SynthConfig(
        outfit=outfit, out=str(out), procedural=3, points=2000, uv_res=16, frames_per_seq=3, seed=7, **kw
    )


def all_frames(root):
    return sorted(p.relative_to(root) for p in root.glob("*/*.npz"))


@pytest.fixture(scope="module")
def shortlong(anny_body, tmp_path_factory):
    root = tmp_path_factory.mktemp("shortlong")
    summary = generate(config(root), progress=False)
    return root, summary


def test_writes_the_official_keys_split_by_sequence(shortlong):
    root, summary = shortlong
    assert summary["total"] == 9 and summary["written"] == 9
    meta = read_meta(root)
    assert meta["complete"] and meta["uv_res"] == 16 and meta["outfit"] == "shortlong"
    splits = {name: info["split"] for name, info in meta["sequences"].items()}
    assert set(splits.values()) == {"train", "test"}
    for split in ("train", "test"):
        for path in list_samples(root, split):
            with np.load(path, allow_pickle=False) as npz:
                assert {
                    "posmap16",
                    "body_verts",
                    "scan_pc",
                    "scan_n",
                    "scan_c",
                    "scan_name",
                    "pose",
                    "outfit",
                    "sequence",
                    "frame",
                } <= set(npz.files)
                assert npz["posmap16"].shape == (16, 16, 3) and npz["scan_pc"].shape == (2000, 3)
                assert npz["scan_pc"].dtype == np.float32
                assert splits[str(npz["sequence"])] == split  # a sequence never straddles the split
            sample = read_sample(path)
            assert np.allclose(np.linalg.norm(sample.normals, axis=1), 1, atol=1e-4)
            assert sample.colors.min() >= 0 and sample.colors.max() <= 1


def test_same_seed_same_files(shortlong, tmp_path):
    root, _ = shortlong
    again = tmp_path / "again"
    generate(config(again), progress=False)
    assert all_frames(root) == all_frames(again)
    for rel in all_frames(root):
        a, b = read_sample(root / rel), read_sample(again / rel)
        assert np.array_equal(a.points, b.points) and np.array_equal(a.colors, b.colors)


def test_an_interrupted_run_resumes_to_the_same_dataset(shortlong, tmp_path):
    root, _ = shortlong
    partial = tmp_path / "partial"
    first = generate(config(partial), progress=False, stop_after=4)
    assert first["written"] == 4 and not read_meta(partial)["complete"]
    assert not list(partial.glob("*/.*.tmp"))
    rest = generate(config(partial), progress=False)
    assert rest["written"] == 5 and read_meta(partial)["complete"]
    for rel in all_frames(root):
        assert np.array_equal(read_sample(root / rel).points, read_sample(partial / rel).points)


def test_the_skirt_is_simulated_and_stays_outside_the_legs(anny_body, tmp_path):
    import torch

    from scale_render.motion.procedural import walk_cycle
    from scale_render.synth.cloth import inside_body_fraction
    from scale_render.synth.outfits import make_outfit

    motion = walk_cycle(24, 30.0, 3)
    outfit = make_outfit("skirt", anny_body)
    poses, trans = torch.from_numpy(motion.poses), torch.from_numpy(motion.trans)
    outfit.start_sequence(poses, trans, 30.0)
    offsets, inside = [], []
    for f in range(len(poses)):
        posed = anny_body.pose(poses[f : f + 1], trans[f : f + 1])
        skirt = [p for p in outfit.dress(posed, f) if p.name == "skirt"][0]
        hem = skirt.vertices[-65:]  # the last render ring is the hem
        offsets.append((hem.mean(0) - trans[f]).numpy())
        from scale_render.geometry import sample_surface

        ids, bary = sample_surface(skirt.vertices, skirt.faces, 4000, torch.Generator().manual_seed(f))
        points = (bary[..., None] * skirt.vertices[skirt.faces[ids]]).sum(1)
        inside.append(inside_body_fraction(points, posed.vertices[0], anny_body.faces))
    offsets = np.array(offsets)
    # the hem moves relative to the pelvis (it swings), by more than a centimetre over the walk
    assert np.ptp(offsets[:, :2], axis=0).max() > 0.01
    assert max(inside) <= 0.005, inside
