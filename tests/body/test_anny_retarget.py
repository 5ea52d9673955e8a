"""Retargeting the canonical SMPL pose onto Anny: directions, sides, T-pose, agreement with SMPL LBS."""

import math

import numpy as np
import torch

from scale_render.body.base import BODY_PARTS
from scale_render.body.retarget import STANDING_ROOT
from scale_render.motion.skeleton import JOINT_INDEX as J


def standing_pose(**joint_rotvecs) -> tuple[torch.Tensor, torch.Tensor]:
    poses = torch.zeros(1, 24, 3)
    poses[0, 0] = STANDING_ROOT
    for name, value in joint_rotvecs.items():
        poses[0, J[name]] = torch.tensor(value, dtype=torch.float32)
    return poses, torch.tensor([[0.0, 0.0, 1.0]])


def direction(joints: torch.Tensor, a: str, b: str) -> torch.Tensor:
    d = joints[0, J[b]] - joints[0, J[a]]
    return d / d.norm()


def angle_deg(u: torch.Tensor, v: torch.Tensor) -> float:
    return math.degrees(math.acos(float(torch.clamp((u * v).sum() / (u.norm() * v.norm()), -1, 1))))


def part_vertices(body, part: str) -> torch.Tensor:
    faces = body.faces[body.face_parts == BODY_PARTS.index(part)]
    return torch.unique(faces.reshape(-1))


def test_anny_rest_data(anny_body):
    assert anny_body.rest_vertices.shape == (13718, 3)
    assert anny_body.faces.shape == (27420, 3)
    assert len(anny_body.bone_names) == 104
    assert int(anny_body.internal_face_mask.sum()) == 2696
    assert anny_body.uvs.min() >= 0 and anny_body.uvs.max() <= 1
    assert anny_body.face_uv_indices.shape == anny_body.faces.shape
    # every body part owns faces
    assert set(torch.unique(anny_body.face_parts).tolist()) == set(range(len(BODY_PARTS)))


def test_zero_pose_is_a_tpose_with_horizontal_arms(anny_body):
    posed = anny_body.pose(torch.zeros(1, 24, 3), torch.zeros(1, 3))
    # zero pose: the body stands in SMPL's own frame (Y up), arms along ±X
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for a, b in ((f"{side}_shoulder", f"{side}_elbow"), (f"{side}_elbow", f"{side}_wrist")):
            assert angle_deg(direction(posed.joints, a, b), torch.tensor([sign, 0.0, 0.0])) < 5.0
    spine = direction(posed.joints, "pelvis", "neck")
    assert angle_deg(spine, torch.tensor([0.0, 1.0, 0.0])) < 10.0


def test_standing_root_puts_the_body_upright_facing_minus_y(anny_body):
    posed = anny_body.pose(*standing_pose())
    assert angle_deg(direction(posed.joints, "pelvis", "head"), torch.tensor([0.0, 0.0, 1.0])) < 10.0
    toes = posed.joints[0, J["left_foot"]] - posed.joints[0, J["left_ankle"]]
    assert toes[1] < -0.05  # toes point to the front (−Y)
    assert posed.joints[0, J["left_hip"], 0] > 0.05 and posed.joints[0, J["right_hip"], 0] < -0.05


def test_knee_flexion_moves_that_shin_backward_and_leaves_the_other_leg(anny_body):
    rest = anny_body.pose(*standing_pose())
    bent = anny_body.pose(*standing_pose(left_knee=[math.pi / 2, 0, 0]))
    shin = direction(bent.joints, "left_knee", "left_ankle")
    assert angle_deg(shin, torch.tensor([0.0, 1.0, 0.0])) < 15.0  # backward is +Y for a body facing −Y
    assert angle_deg(direction(rest.joints, "left_knee", "left_ankle"), torch.tensor([0.0, 0.0, -1.0])) < 10.0
    right_leg = torch.cat([part_vertices(anny_body, p) for p in ("thigh.R", "shin.R", "foot.R")])
    assert (bent.vertices[0, right_leg] - rest.vertices[0, right_leg]).abs().max() < 1e-5
    left_shin = part_vertices(anny_body, "shin.L")
    assert (bent.vertices[0, left_shin] - rest.vertices[0, left_shin]).norm(dim=-1).max() > 0.15


def test_elbow_and_shoulder_rotations_go_the_smpl_way(anny_body):
    # SMPL: the left elbow flexes about −Y (forearm to the front), the right about +Y.
    bent = anny_body.pose(*standing_pose(left_elbow=[0, -math.pi / 2, 0], right_elbow=[0, math.pi / 2, 0]))
    front = torch.tensor([0.0, -1.0, 0.0])
    assert angle_deg(direction(bent.joints, "left_elbow", "left_wrist"), front) < 10.0
    assert angle_deg(direction(bent.joints, "right_elbow", "right_wrist"), front) < 10.0
    # SMPL: rotating the left shoulder about −Z lowers the left arm; the right one about +Z.
    down = anny_body.pose(*standing_pose(left_shoulder=[0, 0, -math.pi / 2], right_shoulder=[0, 0, math.pi / 2]))
    assert angle_deg(direction(down.joints, "left_shoulder", "left_elbow"), torch.tensor([0.0, 0.0, -1.0])) < 10.0
    assert angle_deg(direction(down.joints, "right_shoulder", "right_elbow"), torch.tensor([0.0, 0.0, -1.0])) < 10.0


def test_left_and_right_are_not_swapped(anny_body):
    rest = anny_body.pose(*standing_pose())
    lifted = anny_body.pose(*standing_pose(left_hip=[-math.pi / 2, 0, 0]))  # SMPL: −X lifts the thigh forward
    thigh = direction(lifted.joints, "left_hip", "left_knee")
    assert angle_deg(thigh, torch.tensor([0.0, -1.0, 0.0])) < 15.0
    left_thigh = part_vertices(anny_body, "thigh.L")
    moved = (lifted.vertices[0, left_thigh] - rest.vertices[0, left_thigh]).norm(dim=-1)
    assert moved.max() > 0.2
    assert float(rest.vertices[0, left_thigh, 0].mean()) > 0.05  # the character's left is +X


def test_anny_joints_agree_with_smpl_lbs_on_the_same_skeleton(anny_body, tmp_path):
    """An SMPL-layout model whose rest joints are Anny's T-pose joints must put every joint where
    Anny puts it, for any pose: the retargeting is exactly SMPL's kinematics."""
    from scale_render.body.smpl_body import SMPLBody
    from tests.body.smpl_fixture import synthetic_smpl_arrays, write_smpl_npz

    tpose = anny_body.pose(torch.zeros(1, 24, 3), torch.zeros(1, 3)).joints[0].double().numpy()
    smpl = SMPLBody(write_smpl_npz(tmp_path / "smpl.npz", synthetic_smpl_arrays(tpose)))
    generator = torch.Generator().manual_seed(3)
    poses = 0.6 * torch.randn(16, 24, 3, generator=generator)
    trans = torch.randn(16, 3, generator=generator)
    a = anny_body.pose(poses, trans).joints
    b = smpl.pose(poses, trans).joints
    assert (a - b).norm(dim=-1).max() < 1e-4


def test_the_cache_holds_only_the_compact_data(anny_body):
    """The one-time build leaves its compact files and nothing of anny's own 790 MB cache."""
    from scale_render.body.anny_body import anny_build_lock, anny_cache_dir

    with anny_build_lock():  # a build by another process in progress keeps its anny cache until done
        files = sorted(anny_cache_dir().iterdir())
    names = [p.name for p in files]
    assert "anny_model_data_v1.safetensors" in names and "anny_rig_v1.safetensors" in names
    # (rest shapes of other phenotypes may be written beside this test, temporaries included)
    assert not [n for n in names if n.startswith(("anny_cache_", ".anny_model_data", ".anny_rig"))]
    total = sum(p.stat().st_size for p in files if not p.name.startswith(".") and p.is_file())
    assert total < 60e6


def test_an_amass_standing_frame_stands_upright_on_anny(anny_body, tmp_path):
    """AMASS bodies live in a Z-up world with the Y-up→Z-up turn in the root rotation: on Anny the
    person must stand upright, face −Y and keep the pelvis at trans + SMPL's rest pelvis offset."""
    from scale_render.motion import load_motion
    from scale_render.motion.amass import SMPL_REST_PELVIS

    poses = np.zeros((2, 156))
    poses[:, 0] = math.pi / 2
    trans = np.array([[0.5, 0.2, 0.95], [0.6, 0.2, 0.95]])
    np.savez(tmp_path / "walk_poses.npz", poses=poses, trans=trans, mocap_framerate=np.array(120.0), betas=np.zeros(16))
    motion = load_motion(tmp_path / "walk_poses.npz")
    posed = anny_body.pose_numpy(motion.poses, motion.trans)
    assert np.allclose(posed.joints[:, J["pelvis"]].numpy(), trans + SMPL_REST_PELVIS, atol=1e-5)
    assert angle_deg(direction(posed.joints, "pelvis", "head"), torch.tensor([0.0, 0.0, 1.0])) < 10.0
    feet_z = posed.vertices[0, :, 2].min()
    # near the floor: Anny (1.63 m) stands ~10 cm shorter than an average SMPL body at the same pelvis height
    assert -0.05 < float(feet_z) < 0.15


def test_root_rotation_without_posing_matches_the_posed_root(anny_body, tmp_path):
    from scale_render.body.smpl_body import SMPLBody
    from tests.body.smpl_fixture import synthetic_smpl_arrays, write_smpl_npz

    poses = torch.randn(4, 24, 3)
    smpl = SMPLBody(
        write_smpl_npz(tmp_path / "s.npz", synthetic_smpl_arrays(np.random.default_rng(0).normal(size=(24, 3))))
    )
    for body in (anny_body, smpl):
        posed = body.pose(poses, torch.zeros(4, 3))
        assert torch.allclose(body.root_rotation(poses), posed.root_rotation, atol=1e-6)


def test_a_killed_build_leaves_nothing_for_the_next_to_trip_on(tmp_path, monkeypatch):
    """The anny cache of a build that was killed is removed by the next build, under the lock
    that keeps a second process from building (and deleting) beside a running one."""
    import fcntl
    import subprocess
    import sys

    from scale_render.body.anny_body import anny_build_lock, anny_cache_dir, remove_partial_builds

    monkeypatch.setenv("SCALE_RENDER_CACHE", str(tmp_path))
    stale = anny_cache_dir() / "anny_cache_killed" / "sub"
    stale.mkdir(parents=True)
    (stale / "big.bin").write_bytes(b"x" * 1000)
    kept = anny_cache_dir() / "rest_v1_kept.safetensors"
    kept.write_bytes(b"y")
    with anny_build_lock():
        remove_partial_builds()
        holder = subprocess.run(
            [
                sys.executable,
                "-c",
                "import fcntl, sys; fcntl.flock(open(sys.argv[1], 'a'), fcntl.LOCK_EX | fcntl.LOCK_NB)",
                str(anny_cache_dir() / "build.lock"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert sorted(p.name for p in anny_cache_dir().iterdir()) == ["build.lock", "rest_v1_kept.safetensors"]
    assert holder.returncode != 0 and "BlockingIOError" in holder.stderr  # the lock held off the other process
    with open(anny_cache_dir() / "build.lock", "a") as lock:  # and it is free again afterwards
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
