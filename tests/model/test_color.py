"""The colour representations: surface coordinates, texture sampling, and that a print is learnt."""

import pytest
import torch

from scale_render.config import make_config
from scale_render.model.color import ColorTexture, FourierColor, fourier_features, resample_texture, surface_uv
from scale_render.scale_run import load_scale_run
from scale_render.train import jittered_grid, train
from smplpix.runs import CSVLog
from tests.model.fake_data import write_fake_dataset


def test_surface_uv_spans_the_patch_pixel():
    pixel_uv = torch.tensor([[0.25, 0.75], [0.5, 0.5]])
    index = torch.tensor([0, 0, 1])
    positions = torch.tensor([[0.5, 0.5], [0.0, 1.0], [1.0, 0.0]])
    uv = surface_uv(pixel_uv, index, positions, resolution=4)
    assert torch.allclose(uv, torch.tensor([[0.25, 0.75], [0.125, 0.875], [0.625, 0.375]]))


def test_texture_returns_its_texels_at_their_centres_and_blends_between():
    texture = ColorTexture(4)
    with torch.no_grad():
        texture.logits.copy_(torch.randn(1, 3, 4, 4, generator=torch.Generator().manual_seed(0)))
    image = texture.image()  # row = v, column = u
    centres = torch.tensor([[0.125, 0.125], [0.625, 0.375], [0.875, 0.875]])
    expected = torch.stack([image[0, 0], image[1, 2], image[3, 3]])
    assert torch.allclose(texture(centres), expected, atol=1e-6)
    halfway = texture(torch.tensor([[0.25, 0.125]]))  # between texels (0, 0) and (0, 1), in logit space
    logits = texture.logits[0, :, 0, :2].mean(-1)
    assert torch.allclose(halfway[0], torch.sigmoid(logits), atol=1e-6)


def test_a_finer_texture_warm_started_from_a_coarse_one_keeps_its_colours():
    coarse = ColorTexture(8)
    with torch.no_grad():  # logits linear in (u, v): bilinear resampling keeps them exactly
        v, u = torch.meshgrid((torch.arange(8) + 0.5) / 8, (torch.arange(8) + 0.5) / 8, indexing="ij")
        coarse.logits.copy_(torch.stack([u * 4 - 2, v * 2, u - v])[None])
    fine = ColorTexture(32)
    resampled = resample_texture("color.logits", coarse.logits.detach(), fine.logits.shape)
    assert resampled.shape == (1, 3, 32, 32)
    fine.load_state_dict({"logits": resampled})
    inside = torch.rand(500, 2, generator=torch.Generator().manual_seed(3)) * 0.75 + 0.125  # away from the border
    assert (fine(inside) - coarse(inside)).abs().max() < 1e-5
    assert resample_texture("decoder.l1.weight", torch.zeros(4, 4), torch.Size([8, 8])) is None


def test_fourier_features_reach_the_highest_octave():
    x = torch.tensor([[0.0], [0.25]])
    f = fourier_features(x, octaves=3)
    assert f.shape == (2, 6)
    assert torch.allclose(f[1, :3], torch.sin(torch.pi * torch.tensor([0.25, 0.5, 1.0])), atol=1e-6)
    assert FourierColor(octaves=4)(torch.rand(5, 2)).shape == (5, 3)


def test_jittered_grid_puts_one_point_in_each_cell():
    grid = jittered_grid(16, torch.Generator().manual_seed(1))
    cells = torch.floor(grid * 4).long()
    assert len({tuple(c) for c in cells.tolist()}) == 16
    assert not torch.allclose(grid, jittered_grid(16, torch.Generator().manual_seed(2)))


@pytest.fixture(scope="module")
def striped_data(anny_body, tmp_path_factory):
    return write_fake_dataset(
        tmp_path_factory.mktemp("striped"), anny_body, num_sequences=3, frames=2, stripe_period=0.12
    )


def _colour_run(data, out, color, seed=0, epochs=30):
    config = make_config(
        "tiny",
        {
            "data": str(data),
            "out": str(out),
            "epochs": epochs,
            "batch_size": 2,
            "lr": 3e-3,
            "normal_color_from": 0,
            "seed": seed,
            "model": {"color": color},
        },
    )
    train(config, progress=False)
    rows = CSVLog(out / "log.csv").rows()
    return [float(r["color"]) for r in rows]


def test_a_texture_learns_a_printed_garment_and_keeps_it_at_any_density(striped_data, tmp_path):
    colour = _colour_run(striped_data, tmp_path / "texture", "texture", epochs=40)
    first, last = sum(colour[:3]) / 3, sum(colour[-3:]) / 3
    assert last < 0.65 * first, (first, last)
    run = load_scale_run(tmp_path / "texture", model_body())
    model, config, layout = run.model, run.config, run.layout
    assert config.model.color == "texture" and model.decoder.color is None
    # the same points decoded among more: the same colours (pose-independent, any density)
    from scale_render.train import load_split

    frames = load_split(striped_data, "test", model_body(), layout, gt_points=500)
    inputs = frames.batch(torch.tensor([0]))[0]
    k = model.num_patches
    index = torch.arange(k).repeat_interleave(4)
    positions = torch.rand(k * 4, 2, generator=torch.Generator().manual_seed(3))
    dense_index = torch.cat([index, torch.arange(k).repeat_interleave(9)])
    dense_positions = torch.cat([positions, torch.rand(k * 9, 2)])
    with torch.no_grad():
        sparse = model.decode_points(inputs, index, positions).colors
        dense = model.decode_points(inputs, dense_index, dense_positions).colors
    assert torch.allclose(sparse, dense[:, : index.shape[0]], atol=1e-6)


def test_colour_training_is_deterministic(striped_data, tmp_path):
    a = _colour_run(striped_data, tmp_path / "a", "fourier", epochs=3)
    b = _colour_run(striped_data, tmp_path / "b", "fourier", epochs=3)
    assert a == b


def model_body():
    from scale_render.body import load_body

    return load_body("anny")
