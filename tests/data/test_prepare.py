"""User scans → packed samples: a stand-in clothed scan set made from the posed Anny body."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from PIL import Image
from scipy.spatial import cKDTree

from scale_render.data.packed import read_meta, read_sample
from scale_render.data.prepare import (
    export_mesh_ply,
    export_scan_ply,
    prepare_scans,
    read_scan,
)
from scale_render.errors import InputError
from scale_render.geometry import interpolate, sample_surface, vertex_normals
from scale_render.motion import save_motion
from scale_render.motion.procedural import random_pose_trajectory

OFFSET = 0.01  # the stand-in garment floats 1 cm off the skin
POINTS = 5000
CLOUD_POINTS = 12000
NAMES = ["frame_9", "frame_10", "frame_11", "frame_12"]  # name order ≠ string order


def vertex_colours(rest: torch.Tensor) -> np.ndarray:
    """Smooth colours fixed to the body (≤ 0.1 change between neighbouring vertices)."""
    x = rest.numpy().astype(np.float64)
    return np.stack(
        [
            0.5 + 0.45 * np.sin(2 * np.pi * 1.5 * x[:, 0] + 0.3),
            0.5 + 0.45 * np.sin(2 * np.pi * 1.2 * x[:, 1] + 1.1),
            0.5 + 0.45 * np.sin(2 * np.pi * 1.7 * x[:, 2] + 2.0),
        ],
        axis=1,
    )


def clothed(body, posed, frame: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices, vertex normals, faces) of the body surface pushed out by OFFSET."""
    vertices = posed.vertices[frame]
    normals = vertex_normals(vertices, body.surface_faces)
    return (vertices + OFFSET * normals).numpy(), normals.numpy(), body.surface_faces.numpy()


def write_cloud(path, body, posed, frame: int, colours: np.ndarray, count: int = CLOUD_POINTS, seed: int = 0) -> None:
    vertices, _, faces = clothed(body, posed, frame)
    v, f = torch.from_numpy(vertices), torch.from_numpy(faces)
    face_ids, bary = sample_surface(v, f, count, torch.Generator().manual_seed(seed))
    points = interpolate(v, f, face_ids, bary)
    corners = v[f[face_ids]]
    normals = torch.linalg.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normals = normals / normals.norm(dim=1, keepdim=True)
    colors = interpolate(torch.from_numpy(colours), f, face_ids, bary.double())
    export_scan_ply(path, points.numpy(), normals.numpy(), colors.numpy())


@pytest.fixture(scope="module")
def scan_set(anny_body, tmp_path_factory):
    """Four frames of a procedural motion: two as coloured meshes, two as oriented point clouds."""
    root = tmp_path_factory.mktemp("scans")
    motion = random_pose_trajectory(4, 2.0, seed=1)  # half a second apart: four different poses
    posed = anny_body.pose_numpy(motion.poses, motion.trans)
    colours = vertex_colours(anny_body.rest_vertices)
    scans = root / "scans"
    for frame, name in enumerate(NAMES):
        if frame < 2:
            vertices, _, faces = clothed(anny_body, posed, frame)
            export_mesh_ply(scans / f"{name}.ply", vertices, faces, colours)
        else:
            write_cloud(scans / f"{name}.ply", anny_body, posed, frame, colours)
    save_motion(root / "walkabout.npz", motion)
    return {
        "root": root,
        "scans": scans,
        "poses": root / "walkabout.npz",
        "motion": motion,
        "posed": posed,
        "colours": colours,
    }


@pytest.fixture(scope="module")
def prepared(scan_set, anny_body):
    out = scan_set["root"] / "out"
    summary = prepare_scans(
        scan_set["scans"], scan_set["poses"], out, uv_res=32, num_points=POINTS, body=anny_body, progress=False
    )
    return out, summary


def test_one_sequence_is_written_frame_by_frame(prepared, scan_set):
    out, summary = prepared
    assert summary["sequences"] == {"walkabout": "train"} and summary["frames"] == {"train": 4, "test": 0}
    assert summary["written"] == 4 and summary["skipped"] == 0 and summary["warnings"] == []
    assert sorted(p.name for p in (out / "train").glob("*.npz")) == [f"walkabout_{i:05d}.npz" for i in range(4)]
    meta = read_meta(out)
    assert meta["source"] == "prepare" and meta["uv_res"] == 32 and meta["body_model"] == "anny"
    assert meta["counts"] == {"train": 4, "test": 0} and meta["complete"] is True
    assert meta["sequences"]["walkabout"]["scans"] == [f"{n}.ply" for n in NAMES]


def test_samples_hold_the_scan_and_the_posed_body(prepared, scan_set, anny_body):
    from scale_render.uv.info import body_uv_layout, normalised_posmap

    out, _ = prepared
    layout = body_uv_layout(anny_body, 32)
    motion, posed = scan_set["motion"], scan_set["posed"]
    dense = {}
    for frame in range(4):
        sample = read_sample(out / "train" / f"walkabout_{frame:05d}.npz")
        assert sample.frame == frame and sample.sequence == "walkabout" and sample.outfit == "scans"
        assert sample.posmap.shape == (32, 32, 3) and sample.points.shape == (POINTS, 3)
        assert sample.normals.shape == sample.colors.shape == (POINTS, 3)
        assert np.allclose(np.linalg.norm(sample.normals, axis=1), 1, atol=1e-4)
        # the frame of the scan named NAMES[frame] (name order, not string order)
        assert np.allclose(sample.body_verts, posed.vertices[frame].numpy(), atol=1e-5)
        assert np.allclose(sample.pose, motion.poses[frame]) and np.allclose(sample.trans, motion.trans[frame])
        one = anny_body.pose_numpy(motion.poses[frame : frame + 1], motion.trans[frame : frame + 1])
        direct = normalised_posmap(anny_body, layout, one)[0].numpy()
        assert np.allclose(sample.posmap, direct, atol=1e-5)
        # points float 1 cm off this frame's body surface, with outward normals
        v = posed.vertices[frame]
        face_ids, bary = sample_surface(v, anny_body.surface_faces, 300_000, torch.Generator().manual_seed(1))
        skin = interpolate(v, anny_body.surface_faces, face_ids, bary).numpy()
        distance, _ = cKDTree(skin).query(sample.points)
        assert 0.007 < np.median(distance) < 0.013 and np.quantile(distance, 0.95) < 0.02, np.median(distance)
        normals = vertex_normals(v, anny_body.surface_faces).numpy()
        surface = anny_body.surface_faces.unique().numpy()
        _, nearest = cKDTree(v.numpy()[surface]).query(sample.points)
        assert (sample.normals * normals[surface][nearest]).sum(1).mean() > 0.85
        # colours are those painted on the scan
        clothed_vertices, _, _ = clothed(anny_body, posed, frame)
        _, nearest = cKDTree(clothed_vertices[surface]).query(sample.points)
        error = np.abs(sample.colors - scan_set["colours"][surface][nearest]).max(1)
        assert np.median(error) < 0.03 and np.quantile(error, 0.95) < 0.08, np.median(error)
        dense[frame] = sample.points
    assert not np.allclose(dense[0].mean(0), dense[3].mean(0), atol=1e-3)


def test_rerun_skips_and_resumes(prepared, scan_set, anny_body):
    out, _ = prepared
    files = sorted((out / "train").glob("*.npz"))
    stamps = [p.stat().st_mtime_ns for p in files]
    again = prepare_scans(
        scan_set["scans"], scan_set["poses"], out, uv_res=32, num_points=POINTS, body=anny_body, progress=False
    )
    assert again["written"] == 0 and again["skipped"] == 4
    assert [p.stat().st_mtime_ns for p in files] == stamps
    # a missing frame and a corrupt one are redone, and come out as before
    before = read_sample(files[1])
    files[1].unlink()
    files[2].write_bytes(b"not a zip")
    resumed = prepare_scans(
        scan_set["scans"], scan_set["poses"], out, uv_res=32, num_points=POINTS, body=anny_body, progress=False
    )
    assert resumed["written"] == 2 and resumed["skipped"] == 2
    assert np.array_equal(read_sample(files[1]).points, before.points)
    read_sample(files[2])


def test_other_settings_redo_the_frames_and_another_split_moves_them(prepared, scan_set, anny_body, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(prepared[0], out)
    denser = prepare_scans(
        scan_set["scans"], scan_set["poses"], out, uv_res=32, num_points=POINTS + 1, body=anny_body, progress=False
    )
    assert denser["written"] == 4 and read_sample(out / "train" / "walkabout_00000.npz").points.shape[0] == POINTS + 1
    # a second sequence: now one of the two is held out, and it is "walkabout" (for seed 0 the
    # split picks the first name in order); its frames move to test/ rather than being recomputed
    before = read_sample(out / "train" / "walkabout_00002.npz")
    poses = tmp_path / "poses"
    poses.mkdir()
    save_motion(poses / "walkabout.npz", scan_set["motion"])
    save_motion(poses / "zigzag.npz", scan_set["motion"].slice(0, 1))
    scans = tmp_path / "scans"
    shutil.copytree(scan_set["scans"], scans / "walkabout")
    (scans / "zigzag").mkdir()
    shutil.copy(scan_set["scans"] / f"{NAMES[0]}.ply", scans / "zigzag" / "a.ply")
    both = prepare_scans(scans, poses, out, uv_res=32, num_points=POINTS + 1, body=anny_body, progress=False)
    assert both["sequences"] == {"walkabout": "test", "zigzag": "train"}
    assert both["moved"] == 4 and both["written"] == 1 and both["skipped"] == 0
    assert sorted(p.name for p in (out / "test").glob("*.npz")) == [f"walkabout_{i:05d}.npz" for i in range(4)]
    assert sorted(p.name for p in (out / "train").glob("*.npz")) == ["zigzag_00000.npz"]
    assert np.array_equal(read_sample(out / "test" / "walkabout_00002.npz").points, before.points)


def test_the_command_line(prepared, scan_set, capsys):
    out, _ = prepared
    from scale_render.cli import main

    args = ["prepare", "--poses", str(scan_set["poses"]), "--out", str(out), "--quiet"]
    assert main([*args, "--scans", str(scan_set["scans"]), "--points", str(POINTS)]) == 0
    assert "4 train / 0 test" in capsys.readouterr().out
    assert main([*args, "--scans", str(scan_set["root"] / "nowhere")]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "nowhere" in error[0] and "not a folder" in error[0]


def single_scan_folder(root, name: str, vertices, faces, colours) -> None:
    folder = root / name
    export_mesh_ply(folder / "scan.ply", vertices, faces, colours)


@pytest.mark.parametrize(
    "case,expected",
    [
        ("yup", "Y-up"),
        ("millimetres", "millimetres"),
        ("shifted", "different frames"),
    ],
)
def test_a_misaligned_scan_is_reported_once(scan_set, anny_body, tmp_path, capsys, case, expected):
    vertices, _, faces = clothed(anny_body, scan_set["posed"], 0)
    if case == "yup":
        vertices = np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1)  # Z-up → Y-up
    elif case == "millimetres":
        vertices = vertices * 1000
    else:
        vertices = vertices + np.array([0.0, 0.4, 0.0])
    single_scan_folder(tmp_path, "scans", vertices, faces, scan_set["colours"])
    save_motion(tmp_path / "one.npz", scan_set["motion"].slice(0, 1))
    summary = prepare_scans(
        tmp_path / "scans", tmp_path / "one.npz", tmp_path / "out", num_points=2000, body=anny_body, progress=False
    )
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and len(summary["warnings"]) == 1, lines
    assert "scan.ply" in lines[0] and expected in lines[0] and "does not line up" in lines[0]
    assert summary["written"] == 1  # a warning, not an error: the frame is still written


def test_inward_normals_are_flipped_with_a_warning(scan_set, anny_body, tmp_path, capsys):
    vertices, _, faces = clothed(anny_body, scan_set["posed"], 0)
    single_scan_folder(tmp_path, "scans", vertices, faces[:, ::-1], scan_set["colours"])
    save_motion(tmp_path / "one.npz", scan_set["motion"].slice(0, 1))
    summary = prepare_scans(
        tmp_path / "scans", tmp_path / "one.npz", tmp_path / "out", num_points=2000, body=anny_body, progress=False
    )
    assert len(summary["warnings"]) == 1 and "flipped" in capsys.readouterr().err
    sample = read_sample(tmp_path / "out" / "train" / "one_00000.npz")
    normals = vertex_normals(scan_set["posed"].vertices[0], anny_body.surface_faces).numpy()
    _, nearest = cKDTree(scan_set["posed"].vertices[0].numpy()).query(sample.points)
    assert (sample.normals * normals[nearest]).sum(1).mean() > 0.85


def test_point_clouds_need_normals_and_small_ones_are_kept_whole(scan_set, anny_body, tmp_path, capsys):
    write_cloud(tmp_path / "small" / "a.ply", anny_body, scan_set["posed"], 0, scan_set["colours"], count=800)
    save_motion(tmp_path / "one.npz", scan_set["motion"].slice(0, 1))
    summary = prepare_scans(
        tmp_path / "small", tmp_path / "one.npz", tmp_path / "out", num_points=2000, body=anny_body, progress=False
    )
    assert "only 800 points" in capsys.readouterr().err and len(summary["warnings"]) == 1
    assert read_sample(tmp_path / "out" / "train" / "one_00000.npz").points.shape == (800, 3)
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "a.ply").write_bytes(
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        b"property float z\nend_header\n0 0 0\n0 0 1\n"
    )
    with pytest.raises(InputError, match=r"a\.ply.*without normals"):
        prepare_scans(bare, tmp_path / "one.npz", tmp_path / "out2", num_points=10, body=anny_body, progress=False)


def test_count_mismatch_and_unreadable_files_are_input_errors(scan_set, anny_body, tmp_path):
    scans = tmp_path / "scans"
    shutil.copytree(scan_set["scans"], scans)
    (scans / f"{NAMES[-1]}.ply").unlink()
    with pytest.raises(InputError, match="has 4 frames but .* holds 3 scans"):
        prepare_scans(scans, scan_set["poses"], tmp_path / "out", body=anny_body, progress=False)
    (scans / "frame_13.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    with pytest.raises(InputError, match="frame_13.ply.*cannot be read"):
        prepare_scans(scans, scan_set["poses"], tmp_path / "out", num_points=500, body=anny_body, progress=False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no scans found"):
        prepare_scans(tmp_path / "empty", scan_set["poses"], tmp_path / "out", body=anny_body, progress=False)


def test_sub_folders_are_sequences_split_between_train_and_test(scan_set, anny_body, tmp_path):
    scans, poses = tmp_path / "scans", tmp_path / "poses"
    poses.mkdir()
    for name, frames in (("jump", (0, 1)), ("twirl", (2, 3))):
        (scans / name).mkdir(parents=True)
        for i, frame in enumerate(frames):
            shutil.copy(scan_set["scans"] / f"{NAMES[frame]}.ply", scans / name / f"{i}.ply")
        save_motion(poses / f"{name}.npz", scan_set["motion"].slice(frames[0], frames[1] + 1))
    summary = prepare_scans(scans, poses, tmp_path / "out", num_points=1000, body=anny_body, progress=False)
    assert sorted(summary["sequences"].values()) == ["test", "train"] and summary["frames"] == {"train": 2, "test": 2}
    for name, frames in (("jump", (0, 1)), ("twirl", (2, 3))):
        split = summary["sequences"][name]
        for i, frame in enumerate(frames):
            sample = read_sample(tmp_path / "out" / split / f"{name}_{i:05d}.npz")
            assert np.allclose(sample.body_verts, scan_set["posed"].vertices[frame].numpy(), atol=1e-5)
    with pytest.raises(InputError, match="folder with one motion file per sub-folder"):
        prepare_scans(scans, scan_set["poses"], tmp_path / "out", body=anny_body, progress=False)
    (poses / "twirl.npz").unlink()
    with pytest.raises(InputError, match="no motion file for the scans in .*twirl"):
        prepare_scans(scans, poses, tmp_path / "out", body=anny_body, progress=False)


def test_ply_exporters_round_trip_through_trimesh(tmp_path):
    import trimesh

    rng = np.random.default_rng(0)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    normals = rng.normal(size=(50, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    colors = rng.random((50, 3))
    export_scan_ply(tmp_path / "cloud.ply", points, normals, colors)
    cloud = trimesh.load(tmp_path / "cloud.ply", process=False)
    assert isinstance(cloud, trimesh.PointCloud) and np.allclose(cloud.vertices, points)
    scan = read_scan(tmp_path / "cloud.ply", 100, np.random.default_rng(0))
    assert np.allclose(scan.normals, normals, atol=1e-6) and np.abs(scan.colors - colors).max() <= 0.5 / 255 + 1e-6
    box = trimesh.creation.box()
    export_mesh_ply(tmp_path / "box.ply", box.vertices, box.faces, np.tile([1.0, 0.5, 0.0], (8, 1)))
    back = trimesh.load(tmp_path / "box.ply", process=False)
    assert np.allclose(back.vertices, box.vertices) and np.array_equal(back.faces, box.faces)
    assert np.array_equal(back.visual.vertex_colors[0, :3], [255, 128, 0])
    assert not list(tmp_path.glob(".*.tmp"))


def test_textured_obj_colours_come_from_the_texture(tmp_path):
    image = np.zeros((8, 8, 3), np.uint8)
    image[:, :4] = (255, 0, 0)
    image[:, 4:] = (0, 0, 255)
    Image.fromarray(image).save(tmp_path / "tex.png")
    (tmp_path / "tex.mtl").write_text("newmtl cloth\nKd 1 1 1\nmap_Kd tex.png\n")
    (tmp_path / "quad.obj").write_text(
        "mtllib tex.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "usemtl cloth\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    )
    scan = read_scan(tmp_path / "quad.obj", 4000, np.random.default_rng(0))
    assert scan.points.shape == (4000, 3) and np.allclose(np.abs(scan.normals[:, 2]), 1)
    left, right = scan.points[:, 0] < 0.4, scan.points[:, 0] > 0.6
    assert np.allclose(scan.colors[left], [1, 0, 0], atol=0.02)
    assert np.allclose(scan.colors[right], [0, 0, 1], atol=0.02)
