"""AMASS, SMPL-parameter and project motion files, built synthetically in a temporary directory."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from scale_render.errors import InputError
from scale_render.motion import Motion, amass, load_motion, save_motion
from scale_render.motion.amass import SMPL_REST_PELVIS


def _rng_poses(frames: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, size=(frames, width)).astype(np.float32)


@pytest.mark.parametrize("width, model", [(72, "SMPL"), (156, "SMPL-H"), (165, "SMPL-X")])
def test_amass_pose_widths(tmp_path, width, model):
    poses = _rng_poses(7, width)
    trans = np.random.default_rng(1).normal(size=(7, 3))
    path = tmp_path / f"clip_{width}.npz"
    np.savez(
        path, poses=poses, trans=trans, mocap_framerate=np.array(60.0), betas=np.zeros(16), gender=np.array("female")
    )
    m = load_motion(path)
    assert m.format == f"amass ({model})"
    assert m.poses.shape == (7, 24, 3) and m.trans.shape == (7, 3) and m.fps == 60.0
    # The 22 body joints are shared by SMPL, SMPL-H and SMPL-X.
    np.testing.assert_array_equal(m.poses[:, :22].reshape(7, -1), poses[:, :66])
    if width == 72:
        np.testing.assert_array_equal(m.poses[:, 22:].reshape(7, -1), poses[:, 66:72])
    else:  # SMPL's hand joints have no counterpart among the finger joints
        assert not m.poses[:, 22:].any()
    np.testing.assert_allclose(m.trans, trans + SMPL_REST_PELVIS, rtol=1e-6)  # SMPL transl → pelvis


def test_amass_frame_rate_key_variant_and_unreadable_extras(tmp_path):
    path = tmp_path / "variant.npz"
    # An object array is stored pickled; the loader must never need to read it.
    np.savez(
        path,
        poses=_rng_poses(3, 156),
        trans=np.zeros((3, 3)),
        mocap_frame_rate=np.float64(120),
        gender=np.array(["male"], dtype=object),
    )
    m = load_motion(path)
    assert m.fps == 120.0 and m.num_frames == 3


def test_smpl_params_global_orient_body_pose(tmp_path):
    rng = np.random.default_rng(2)
    go, bp, transl = rng.normal(size=(5, 3)), rng.normal(size=(5, 69)) * 0.3, rng.normal(size=(5, 3))
    np.savez(tmp_path / "a.npz", global_orient=go, body_pose=bp, transl=transl, fps=np.array(24))
    np.savez(tmp_path / "b.npz", global_orient=go, body_pose=bp.reshape(5, 23, 3), transl=transl)
    a, b = load_motion(tmp_path / "a.npz"), load_motion(tmp_path / "b.npz")
    assert a.format == "smpl" and a.fps == 24.0
    assert b.fps == 30.0 and "fps assumed 30" in b.format
    for m in (a, b):
        np.testing.assert_allclose(m.poses[:, 0], go, rtol=1e-6)
        np.testing.assert_allclose(m.poses[:, 1:].reshape(5, -1), bp, rtol=1e-6)
        np.testing.assert_allclose(m.trans, transl + SMPL_REST_PELVIS, rtol=1e-6)


def test_smpl_params_poses_and_single_frame(tmp_path):
    poses = _rng_poses(4, 72)
    np.savez(tmp_path / "p.npz", poses=poses, trans=np.ones((4, 3)), fps=np.array(50.0))
    m = load_motion(tmp_path / "p.npz")
    assert m.format == "smpl" and m.fps == 50.0
    np.testing.assert_array_equal(m.poses.reshape(4, -1), poses)
    np.savez(tmp_path / "one.npz", global_orient=np.zeros(3), body_pose=np.full(69, 0.1), transl=np.zeros(3))
    one = load_motion(tmp_path / "one.npz")
    assert one.num_frames == 1 and np.allclose(one.poses[0, 1:], 0.1)


def test_smplx_body_pose_63(tmp_path):
    np.savez(
        tmp_path / "x.npz",
        global_orient=np.zeros((2, 3)),
        body_pose=np.full((2, 63), 0.2),
        transl=np.zeros((2, 3)),
        mocap_frame_rate=np.array(30.0),
    )
    m = load_motion(tmp_path / "x.npz")
    assert "SMPL-X" in m.format
    assert np.allclose(m.poses[:, 1:22], 0.2) and not m.poses[:, 22:].any()


def test_project_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    motion = Motion(rng.normal(size=(6, 24, 3)) * 0.5, rng.normal(size=(6, 3)), 30.0, "synthetic", "generated")
    path = tmp_path / "clip.npz"
    save_motion(path, motion)
    assert sorted(os.listdir(tmp_path)) == ["clip.npz"]  # no temporary left behind
    with np.load(path, allow_pickle=False) as data:
        assert set(data.files) == {"poses", "trans", "fps", "format_version"}
        assert int(data["format_version"]) == 1
    back = load_motion(path)
    assert back.format == "project" and back.fps == 30.0
    np.testing.assert_array_equal(back.poses, motion.poses)
    np.testing.assert_array_equal(back.trans, motion.trans)
    # Overwriting replaces the file in one step.
    save_motion(path, motion.slice(0, 2))
    assert load_motion(path).num_frames == 2


def test_save_motion_failure_keeps_old_file(tmp_path, monkeypatch):
    motion = Motion(np.zeros((2, 24, 3)), np.zeros((2, 3)), 30.0)
    path = tmp_path / "keep.npz"
    save_motion(path, motion)
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(amass.np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        save_motion(path, motion.slice(0, 1))
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["keep.npz"]


def test_save_motion_rejects_other_suffixes(tmp_path):
    with pytest.raises(InputError, match=".npz"):
        save_motion(tmp_path / "clip.bvh", Motion(np.zeros((1, 24, 3)), np.zeros((1, 3)), 30.0))


def test_project_format_version_is_checked(tmp_path):
    np.savez(
        tmp_path / "v2.npz",
        poses=np.zeros((2, 24, 3)),
        trans=np.zeros((2, 3)),
        fps=np.array(30.0),
        format_version=np.array(2),
    )
    with pytest.raises(InputError, match="format_version 2"):
        load_motion(tmp_path / "v2.npz")


@pytest.mark.parametrize("protocol", [0, 2, 4])
def test_pkl_smpl_params_load_through_safe_pickle(tmp_path, protocol):
    rng = np.random.default_rng(4)
    params = {
        "global_orient": rng.normal(size=(3, 3)),
        "body_pose": rng.normal(size=(3, 69)),
        "transl": rng.normal(size=(3, 3)),
        "betas": np.zeros(10),
        "fps": 60,
    }
    path = tmp_path / "params.pkl"
    path.write_bytes(pickle.dumps(params, protocol=protocol))
    m = load_motion(path)
    assert m.format == "smpl" and m.fps == 60.0 and m.num_frames == 3
    np.testing.assert_allclose(m.poses[:, 0], params["global_orient"], rtol=1e-6)
    np.testing.assert_allclose(m.trans, params["transl"] + SMPL_REST_PELVIS, rtol=1e-6)


def test_pkl_must_hold_smpl_params(tmp_path):
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(InputError, match="dict"):
        load_motion(tmp_path / "list.pkl")
    (tmp_path / "keys.pkl").write_bytes(pickle.dumps({"foo": np.zeros(3)}))
    with pytest.raises(InputError, match="'poses'"):
        load_motion(tmp_path / "keys.pkl")
