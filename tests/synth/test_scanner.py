"""The virtual scanner: ground truth holds what cameras around the body see, not hidden layers."""

import json

import pytest
import torch
import trimesh

from scale_render.errors import InputError
from scale_render.synth.config import SynthConfig
from scale_render.synth.dataset import generate
from scale_render.synth.scanner import rasterise_depth, scanned_points, scanner_directions, visible_from_scanner


def sphere(radius: float, centre=(0.0, 0.0, 0.0)) -> tuple[torch.Tensor, torch.Tensor]:
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    return torch.tensor(mesh.vertices, dtype=torch.float32) + torch.tensor(centre), torch.tensor(mesh.faces)


def test_directions_are_unit_and_surround_the_body():
    directions = scanner_directions()
    assert torch.allclose(directions.norm(dim=1), torch.ones(len(directions)))
    # cameras on every side: the mean view direction leans down (they stand above and around)
    assert directions[:, :2].mean(0).abs().max() < 1e-6 and directions[:, 2].mean() < 0


def test_the_depth_buffer_holds_the_nearest_triangle_plane():
    # two squares facing the camera, 0.1 and 0.3 m deep, the nearer one tilted
    vertices = torch.tensor(
        [[0.0, 0, 0.3], [1, 0, 0.3], [1, 1, 0.3], [0, 1, 0.3], [0.2, 0.2, 0.1], [0.8, 0.2, 0.1], [0.8, 0.8, 0.16]]
    )
    faces = torch.tensor([[0, 1, 2], [0, 2, 3], [4, 5, 6]])
    depth, gradient = rasterise_depth(vertices, faces, 0.01)
    assert depth[90, 10] == pytest.approx(0.3) and torch.isinf(depth[-1, -1])
    assert depth[70, 30] == pytest.approx(0.1 + 0.1 * (0.305 - 0.2), abs=1e-5)  # on the tilted triangle
    assert gradient[70, 30].tolist() == pytest.approx([0.0, 0.1], abs=1e-5)


def test_a_shell_hides_what_it_encloses():
    (outer, outer_faces), (inner, inner_faces) = sphere(0.3), sphere(0.2)
    points = torch.cat([outer, inner])
    seen = visible_from_scanner(
        points, points / points.norm(dim=1, keepdim=True), points, torch.cat([outer_faces, inner_faces + len(outer)])
    )
    assert seen[: len(outer)][outer[:, 2] > -0.29].all()  # no camera looks straight up at the bottom
    assert not seen[len(outer) :].any()


def test_the_legs_under_the_skirt_are_not_ground_truth(anny_body):
    from scale_render.synth.outfit import sample_pieces, standing_pose
    from scale_render.synth.outfits import make_outfit
    from scale_render.synth.scanner import scene_mesh

    outfit = make_outfit("skirt", anny_body)
    poses, trans = standing_pose(2)
    outfit.start_sequence(poses, trans, 30.0)
    pieces = outfit.dress(anny_body.pose(poses[:1], trans[:1]), 0)
    names = [p.name for p in pieces]
    points, normals, _, owner = sample_pieces(pieces, 40_000, torch.Generator().manual_seed(0))
    seen = visible_from_scanner(points, normals, *scene_mesh(pieces))
    skirt, skin = owner == names.index("skirt"), owner == names.index("skin")
    top, hem = points[skirt, 2].max(), points[skirt, 2].min()
    under = skin & (points[:, 2] < top - 0.05) & (points[:, 2] > hem + 0.05)
    shin = skin & (points[:, 2] < hem - 0.05) & (points[:, 2] > 0.2)
    assert seen[skirt].float().mean() > 0.995 and seen[owner == names.index("top")].float().mean() > 0.995
    assert seen[under].float().mean() < 0.01
    assert seen[shin].float().mean() > 0.99  # below the hem the legs are bare and seen

    chosen = scanned_points(pieces, 5000, torch.Generator().manual_seed(1))
    assert all(t.shape[0] == 5000 for t in chosen)

    def thighs(sample):  # skin between the skirt's waistband and its hem
        points, owner = sample[0], sample[3]
        return int(((owner == names.index("skin")) & (points[:, 2] < top - 0.05) & (points[:, 2] > hem + 0.05)).sum())

    # a camera below the hem may glimpse a thigh just above it: a handful, against a fifth unscanned
    assert thighs(chosen) <= 5 and thighs(sample_pieces(pieces, 5000, torch.Generator().manual_seed(1))) > 500
    again = scanned_points(pieces, 5000, torch.Generator().manual_seed(1))
    assert all(torch.equal(a, b) for a, b in zip(chosen, again))


def test_a_folder_of_another_generator_is_not_resumed(anny_body, tmp_path):
    config = SynthConfig(outfit="shortlong", out=str(tmp_path), procedural=1, points=500, uv_res=16, frames_per_seq=1)
    (tmp_path / "meta.json").write_text(json.dumps({"generator_version": 1, "config": {}}))
    with pytest.raises(InputError, match="generator_version is 1"):
        generate(config, progress=False)
    (tmp_path / "meta.json").write_text(json.dumps({"generator_version": 2, "config": {"points": 900}}))
    with pytest.raises(InputError, match="config differs in points"):
        generate(config, progress=False)
