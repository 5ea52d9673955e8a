"""Fitted garments: coverage, offsets outside the body, layering, textures, pose dependence."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from scale_render.geometry import face_normals, sample_surface
from scale_render.synth import garments as G
from scale_render.synth.outfit import sample_pieces
from scale_render.synth.outfits import ShortLong

STANDING_TRANS = torch.tensor([[0.0, 0.0, 0.93]])


def pose_with(**joints: tuple[float, float, float]) -> torch.Tensor:
    """An upright pose with some joints bent (axis-angle per SMPL joint name)."""
    poses, _ = G.standing_pose()
    for name, rotvec in joints.items():
        poses[0, G.JOINT_INDEX[name]] = torch.tensor(rotvec)
    return poses


STAND = G.standing_pose()[0]
BENT = pose_with(
    left_elbow=(0.0, -math.pi / 2, 0.0),
    right_elbow=(0.0, math.pi / 2, 0.0),
    left_knee=(math.pi / 2, 0.0, 0.0),
    right_knee=(math.pi / 2, 0.0, 0.0),
)
HIP_FLEXED = pose_with(left_hip=(-math.pi / 2, 0.0, 0.0), left_knee=(math.pi / 2, 0.0, 0.0))
REACHING = pose_with(left_shoulder=(0.0, -math.pi / 2, 0.0), right_shoulder=(0.0, math.pi / 2, 0.0))


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """These tensors are small: one thread is fastest, and steady on a shared machine."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def outfits(anny_body, one_thread):
    return {cls.name: cls(anny_body) for cls in (ShortLong, G.JacketTopLong, G.FittedTop)}


def pose(body, poses):
    return body.pose(poses, STANDING_TRANS)


def body_samples(body, posed, num=400_000):
    """Dense samples of the posed body: (KD-tree, points N×3, unit normals N×3)."""
    faces = body.surface_faces
    vertices = posed.vertices[0]
    face_ids, bary = sample_surface(vertices, faces, num, torch.Generator().manual_seed(5))
    points = (bary[..., None] * vertices[faces[face_ids]]).sum(1)
    return cKDTree(points.numpy()), points, face_normals(vertices, faces)[face_ids]


def garment_points(pieces, num=150_000):
    points, normals, colours, owner = sample_pieces(pieces, num, torch.Generator().manual_seed(7))
    return [(p.name, points[owner == i], normals[owner == i], colours[owner == i]) for i, p in enumerate(pieces)]


def offset_fields(outfit, posed):
    """Per garment: |garment vertex − body point under it| (N metres)."""
    vertices = posed.vertices[0]
    return [
        (positions - g.surface.interpolate(vertices)).norm(dim=-1)
        for g, (positions, _) in zip(outfit.garments, outfit.garment_surfaces(posed))
    ]


@pytest.mark.parametrize("name", ["shortlong", "jackettoplong", "fittedtop"])
def test_skin_and_garments_cover_every_visible_face_once(outfits, anny_body, name):
    outfit = outfits[name]
    internal = anny_body.internal_face_mask
    covered = torch.zeros_like(internal)
    for garment in outfit.garments:
        assert not (garment.coverage & internal).any()
        covered |= garment.coverage
    assert torch.equal(outfit.skin_mask, G.uncovered_skin_faces(internal, [g.coverage for g in outfit.garments]))
    assert not (outfit.skin_mask & covered).any()
    assert torch.equal(outfit.skin_mask | covered, ~internal)
    # Inside body faces a garment edge crosses, every lattice face is skin or cloth.
    lattice = outfit.lattice
    fine_skin = outfit.skin_mask[lattice.surface.coarse_face]
    fine_skin[outfit.skin_fine_faces] = True
    fine_cloth = torch.zeros_like(fine_skin)
    for garment in outfit.garments:
        fine_cloth |= garment.fine_cover
    assert not (fine_skin & fine_cloth).any()
    assert (fine_skin | fine_cloth).all()


def test_cuts_follow_the_body_landmarks(outfits):
    shirt = outfits["shortlong"].garments[1]
    jacket = outfits["jackettoplong"].garments[1]
    trousers = outfits["shortlong"].garments[0]
    canon = outfits["shortlong"].canon
    neck = canon.joint("neck")

    def on_arms(points):
        return points[points[:, 0].abs() > float(canon.joint("left_shoulder")[0]) + 0.02]

    sleeve_reach = G.side_parameter(on_arms(shirt.canonical_points), canon, "shoulder", "elbow").max()
    assert 0.33 < sleeve_reach < 0.45
    cuff_reach = G.side_parameter(on_arms(jacket.canonical_points), canon, "elbow", "wrist").max()
    assert 0.85 < cuff_reach < 1.0
    for garment, front_drop in ((shirt, 0.05), (jacket, 0.18)):
        p = garment.canonical_points
        assert float(p[:, 2].max()) < neck[2] - 0.01  # the neck is bare
        chest_front = (p[:, 0].abs() < 0.015) & (p[:, 1] < neck[1] - 0.03)
        assert p[chest_front, 2].max() < neck[2] - front_drop  # and a bit of the upper chest
    z = trousers.canonical_points[:, 2]
    assert abs(float(z.max()) - canon.waist_z) < 0.01
    assert canon.ankle_z + 0.03 < float(z.min()) < canon.ankle_z + 0.08
    assert 0.1 < canon.waist_z - float(canon.joint("pelvis")[2]) < 0.25
    # Open edges: neck, hem and two sleeve ends; waist and two cuffs.
    assert len(G.boundary_loops(shirt.surface.faces)) == 4
    assert len(G.boundary_loops(jacket.surface.faces)) == 4
    assert len(G.boundary_loops(trousers.surface.faces)) == 3


@pytest.mark.parametrize("poses", [STAND, BENT], ids=["standing", "bent"])
def test_tight_outfit_lies_just_outside_the_body(outfits, anny_body, poses):
    outfit = outfits["shortlong"]
    posed = pose(anny_body, poses)
    tree, body_points, body_normals = body_samples(anny_body, posed)
    for name, points, normals, _ in garment_points(outfit.dress(posed, 0))[:-1]:
        distance, nearest = tree.query(points.numpy())
        away = points - body_points[nearest]
        assert float((normals * away).sum(-1).mean()) > 0.002, name  # normals point outwards
        inside = ((away * body_normals[nearest]).sum(-1) < 0).float().mean()
        in_range = ((distance > 0.002) & (distance < 0.03)).mean()
        # Behind a knee bent 90° the skinned body folds into itself: the cloth there is pressed
        # to its 1.5 mm floor, and partly inside the other side of the fold.
        assert inside < (0.005 if poses is STAND else 0.01), name
        assert in_range > (0.995 if poses is STAND else 0.99) and distance.max() < 0.03, name


def test_jacket_is_loose_and_outside(outfits, anny_body):
    posed = pose(anny_body, STAND)
    tree, body_points, body_normals = body_samples(anny_body, posed)
    name, points, normals, _ = garment_points(outfits["jackettoplong"].dress(posed, 0))[1]
    distance, nearest = tree.query(points.numpy())
    away = points - body_points[nearest]
    assert float((normals * away).sum(-1).mean()) > 0.01
    assert ((away * body_normals[nearest]).sum(-1) < 0).float().mean() < 0.005
    assert 0.02 < np.median(distance) < 0.04 and np.percentile(distance, 99) < 0.045


@pytest.mark.parametrize("name", ["shortlong", "jackettoplong"])
@pytest.mark.parametrize("poses", [STAND, BENT, HIP_FLEXED, REACHING], ids=["standing", "bent", "hip", "reach"])
def test_outer_layer_stays_strictly_outside_where_garments_overlap(outfits, anny_body, name, poses):
    outfit = outfits[name]
    ((outer, inner, on_outer, on_inner),) = outfit.layers
    assert len(on_outer) > 1000  # the top's hem really overlaps the waistband
    overlap_z = outfit.garments[outer].canonical_points[on_outer, 2]
    assert float(overlap_z.max() - overlap_z.min()) > 0.1
    offsets = [o for _, o in outfit.garment_surfaces(pose(anny_body, poses))]
    assert float((offsets[outer][on_outer] - offsets[inner][on_inner]).min()) > 0.003


def test_offsets_are_smooth(outfits, anny_body):
    for poses in (STAND, BENT, HIP_FLEXED):
        outfit = outfits["jackettoplong"]
        for garment, (_, offsets) in zip(outfit.garments, outfit.garment_surfaces(pose(anny_body, poses))):
            f = garment.surface.faces
            edges = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
            length = (garment.canonical_points[edges[:, 0]] - garment.canonical_points[edges[:, 1]]).norm(dim=-1)
            slope = (offsets[edges[:, 0]] - offsets[edges[:, 1]]).abs() / length
            assert float(slope.max()) < 2.0, garment.name  # a spike would rise by its height in one 5 mm edge


def test_garments_are_textured(outfits, anny_body):
    posed = pose(anny_body, STAND)
    for outfit in outfits.values():
        for piece in outfit.dress(posed, 0):
            raw = piece.pattern(piece.material_uv)
            assert raw.min() >= 0 and raw.max() <= 1, piece.name
            floor = 0.015 if piece.name == "skin" else 0.04  # a plain colour would be ~0
            assert float(raw.std(0).max()) > floor, piece.name


def test_tshirt_stripes_alternate_up_the_front(outfits, anny_body):
    posed = pose(anny_body, STAND)
    shirt = outfits["shortlong"].dress(posed, 0)[1]
    points, _, colours, owner = sample_pieces([shirt], 200_000, torch.Generator().manual_seed(3))
    centre_front = (points[:, 0].abs() < 0.02) & (points[:, 1] < -0.05) & (points[:, 2] > 1.0) & (points[:, 2] < 1.3)
    z = points[centre_front, 2]
    dark = colours[centre_front].mean(-1)[z.argsort()] < 0.5
    changes = int((dark[1:] != dark[:-1]).sum())
    assert changes >= 14  # ~30 cm of 3 cm stripes: about 20 edges (a few flickers allowed)
    assert 0.3 < float(dark.float().mean()) < 0.6


def test_hair_on_top_and_back_of_head_only(outfits, anny_body):
    posed = pose(anny_body, STAND)
    skin = outfits["shortlong"].dress(posed, 0)[-1]
    points, _, colours, _ = sample_pieces([skin], 200_000, torch.Generator().manual_seed(4))
    top = points[:, 2].max()
    crown = points[:, 2] > top - 0.03
    face = (points[:, 2] > top - 0.17) & (points[:, 2] < top - 0.11) & (points[:, 1] < -0.09)
    hands = points[:, 0].abs() > 0.7
    assert colours[crown].mean() < 0.25 and colours[face].mean() > 0.5 and colours[hands].mean() > 0.5


def fold_term(outfit, garment, posed):
    vertices = posed.vertices[0]
    normals = G.unit(garment.surface.interpolate(G.vertex_normals(vertices, outfit.surface_faces)))
    features = G.pose_features(posed.joints[0], posed.root_rotation[0], outfit.skeleton)
    return garment.offset_terms(normals, features)["folds"]


@pytest.mark.parametrize(
    "name, joint, poses",
    [
        ("shortlong", "left_knee", pose_with(left_knee=(math.pi / 2, 0.0, 0.0))),
        ("jackettoplong", "left_elbow", pose_with(left_elbow=(0.0, -math.pi / 2, 0.0))),
    ],
)
def test_bending_folds_the_cloth_near_the_joint_only(outfits, anny_body, name, joint, poses):
    outfit = outfits[name]
    straight, bent = pose(anny_body, STAND), pose(anny_body, poses)
    index = 0 if name == "shortlong" else 1
    garment = outfit.garments[index]
    from_joint = (garment.canonical_points - outfit.canon.joint(joint)).norm(dim=-1)
    base = garment.surface.interpolate
    moved = (base(bent.vertices[0]) - base(straight.vertices[0])).norm(dim=-1)
    far = (from_joint > 0.3) & (moved < 0.001)
    assert far.sum() > 1000
    # The fold term itself: absent when straight, rings a few mm high near the bent joint only.
    assert float(fold_term(outfit, garment, straight).abs().max()) == 0.0
    folds = fold_term(outfit, garment, bent)
    assert float(folds[from_joint < 0.12].max()) > 0.003 and float(folds[far].abs().max()) < 0.0005
    axis = G.unit(outfit.canon.joint(G.BENDS[joint][2]) - outfit.canon.joint(joint))
    along = (garment.canonical_points - outfit.canon.joint(joint)) @ axis
    ring = (from_joint < 0.12) & (folds > 0)
    profile = np.histogram(along[ring].numpy(), bins=36, range=(-0.09, 0.09), weights=folds[ring].numpy())[
        0
    ] / np.maximum(np.histogram(along[ring].numpy(), bins=36, range=(-0.09, 0.09))[0], 1)
    peaks = (profile[1:-1] > profile[:-2]) & (profile[1:-1] > profile[2:]) & (profile[1:-1] > 0.3 * profile.max())
    assert peaks.sum() >= 3  # several rings along the limb, not one bump
    # The whole offset field (garment − body) changes the same way.
    before = offset_fields(outfit, straight)[index]
    after = offset_fields(outfit, bent)[index]
    change = (after - before).abs()
    assert float(change[from_joint < 0.12].max()) > 0.003 and float(change[far].max()) < 0.0005


def test_reaching_forward_stretches_the_back(outfits, anny_body):
    outfit = outfits["shortlong"]
    shirt = outfit.garments[1]
    back = shirt.back > 0.9
    before = offset_fields(outfit, pose(anny_body, STAND))[1][back]
    after = offset_fields(outfit, pose(anny_body, REACHING))[1][back]
    assert float((before - after).mean()) > 0.002


def test_jacket_hem_ring_is_the_jackets_lower_edge(outfits, anny_body):
    outfit = outfits["jackettoplong"]
    posed = pose(anny_body, STAND)
    ring = outfit.hem_ring(posed)
    assert len(ring) > 50
    pelvis = posed.joints[0, G.JOINT_INDEX["pelvis"]]
    assert abs(float(ring[:, 2].mean() - pelvis[2]) - outfit.hem_attach_height) < 0.01
    assert abs(outfit.hem_attach_height - (outfit.canon.hip_z - float(outfit.canon.joint("pelvis")[2]))) < 0.02
    around = torch.atan2(ring[:, 1] - pelvis[1], ring[:, 0] - pelvis[0])
    assert float(around.max() - around.min()) > 1.9 * math.pi  # it goes all the way round
    jacket = outfit.dress(posed, 0)[1]
    assert torch.cdist(ring, jacket.vertices, compute_mode="donot_use_mm_for_euclid_dist").min(1).values.max() < 1e-6
    # The clearance a hanging hem needs to start where the jacket ends.
    tree, _, _ = body_samples(anny_body, posed, 100_000)
    assert abs(float(np.mean(tree.query(ring.numpy())[0])) - outfit.hem_attach_offset) < 0.004
    top = outfits["fittedtop"]
    assert abs(top.hem_attach_height - (top.canon.waist_z - float(top.canon.joint("pelvis")[2]))) < 0.01


def assert_same_pieces(first, again):
    for a, b in zip(first, again, strict=True):
        assert a.name == b.name
        assert torch.equal(a.vertices, b.vertices) and torch.equal(a.faces, b.faces)
        assert torch.equal(a.material_uv, b.material_uv)


def test_dressing_is_deterministic_and_fast_enough(outfits, anny_body):
    import time

    posed = pose(anny_body, BENT)
    for outfit in outfits.values():
        start = time.perf_counter()
        first = outfit.dress(posed, 0)
        elapsed = time.perf_counter() - start
        assert_same_pieces(first, outfit.dress(posed, 0))
        assert elapsed < 1.0  # ~30 ms on one idle core; generous for a loaded machine
    assert_same_pieces(outfits["shortlong"].dress(posed, 0), ShortLong(anny_body).dress(posed, 0))
