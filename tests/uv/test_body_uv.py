"""The UV map of the real Anny body: the reference pixel counts, and what the balanced atlas buys."""

import numpy as np
import pytest
import torch

from scale_render.body.base import BODY_PARTS
from scale_render.body.retarget import STANDING_ROOT
from scale_render.geometry import face_areas
from scale_render.uv.atlas import atlas_stats
from scale_render.uv.info import body_info_text, body_uv_layout
from scale_render.uv.posmap import body_points, local_frames, normalise_by_root, posmap_image


@pytest.mark.parametrize("resolution,expected", [(32, 615), (64, 2454), (128, 9832)])
def test_native_layout_pixel_counts_match_the_spec(anny_body, resolution, expected):
    layout = body_uv_layout(anny_body, resolution, "native")
    assert layout.num_pixels == expected
    assert not anny_body.internal_face_mask[torch.as_tensor(np.array(layout.face_ids))].any()


def _density_spread(body, atlas):
    """Max/min over body parts of (pixel share / area share) at 64²."""
    counts = atlas_stats(body_uv_layout(body, 64, atlas), body.face_parts, BODY_PARTS)
    areas = face_areas(body.rest_vertices, body.faces).numpy() * (~body.internal_face_mask.numpy())
    part_area = np.bincount(body.face_parts.numpy(), weights=areas, minlength=len(BODY_PARTS))
    big = [i for i, p in enumerate(BODY_PARTS) if part_area[i] / part_area.sum() > 0.02]
    pixels = np.array([counts[BODY_PARTS[i]] for i in big], dtype=float)
    ratio = (pixels / pixels.sum()) / (part_area[big] / part_area[big].sum())
    return ratio.max() / ratio.min()


def test_balanced_atlas_evens_out_pixel_density(anny_body):
    native, balanced = _density_spread(anny_body, "native"), _density_spread(anny_body, "balanced")
    assert native > 5.0  # the head-heavy native layout (head ~3.5×, shins ~0.4× the mean density)
    assert balanced < 1.6
    assert balanced < native / 4


def test_posmap_of_a_posed_body_ignores_global_orientation_and_translation(anny_body):
    layout = body_uv_layout(anny_body, 32)
    generator = torch.Generator().manual_seed(1)
    poses = 0.3 * torch.randn(1, 24, 3, generator=generator)
    moved = poses.clone()
    moved[0, 0] = STANDING_ROOT  # same body pose, another global orientation and place
    a = anny_body.pose(poses, torch.zeros(1, 3))
    b = anny_body.pose(moved, torch.tensor([[2.0, -1.0, 0.9]]))
    maps = []
    for posed in (a, b):
        points = body_points(posed.vertices, anny_body.faces, layout)
        normalised = normalise_by_root(points, posed.root_rotation, posed.root_position)
        maps.append(posmap_image(normalised, layout))
    assert maps[0].shape == (1, 3, 32, 32)
    assert torch.allclose(maps[0], maps[1], atol=1e-4)
    frames = local_frames(a.vertices, anny_body.faces, layout)
    assert frames.shape == (1, 615, 3, 3)
    assert torch.allclose(frames[..., 2].norm(dim=-1), torch.ones(1, 615), atol=1e-5)


def test_body_info_reports_k_and_parts(anny_body):
    text = body_info_text(anny_body, 32, "native")
    assert "K             615 valid pixels" in text
    assert "vertices      13718" in text and "bones         104" in text
    assert "head" in text and "forearm.L" in text
