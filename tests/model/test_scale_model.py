"""The SCALE network: shapes, articulation, the factorised decoder, every ablation builds and runs."""

import math

import pytest
import torch

from scale_render.model.config import LossWeights, ScaleModelConfig
from scale_render.model.decoder import PatchDecoder, grid_pairs, patch_grid
from scale_render.model.losses import nearest_indices, scale_losses
from scale_render.model.scale import ScaleModel, body_inputs
from scale_render.uv.info import body_uv_layout


@pytest.fixture(scope="module")
def layout16(anny_body):
    return body_uv_layout(anny_body, 16)


def posed_inputs(body, layout, poses, trans):
    posed = body.pose(poses, trans)
    return body_inputs(posed.vertices, body.faces, layout, posed.root_rotation, posed.root_position)


def test_patch_grid_is_a_regular_grid_of_cell_centres():
    grid = patch_grid(16)
    assert grid.shape == (16, 2)
    assert torch.allclose(torch.unique(grid[:, 0]), torch.tensor([0.125, 0.375, 0.625, 0.875]))
    assert torch.allclose(patch_grid(1), torch.tensor([[0.5, 0.5]]))


def test_factorised_decoder_equals_the_plain_mlp_on_concatenated_inputs():
    torch.manual_seed(0)
    decoder = PatchDecoder(feature_dim=8, width=32).eval()
    features, uv, grid = torch.randn(2, 5, 8), torch.rand(5, 2), patch_grid(4)
    out = decoder(features, uv, *grid_pairs(5, grid))["residuals"].reshape(2, 5, 4, 3)
    # the same layers applied to the explicit per-point input [z_k, u_k, p]
    full_in = torch.cat(
        [
            features[:, :, None].expand(-1, -1, 4, -1),
            uv[None, :, None].expand(2, -1, 4, -1),
            grid[None, None].expand(2, 5, -1, -1),
        ],
        dim=-1,
    )
    w1 = torch.cat([decoder.l1.patch.weight, decoder.l1.point.weight], dim=1)
    h = decoder.n1(full_in @ w1.T + decoder.l1.point.bias)
    h = decoder.n3(decoder.l3(decoder.n2(decoder.l2(h))))
    w4 = torch.cat([decoder.l4.patch.weight, decoder.l4.point.weight], dim=1)
    skip = torch.cat([full_in[..., :10], h, full_in[..., 10:]], dim=-1)
    h = decoder.n5(decoder.l5(decoder.n4(skip @ w4.T + decoder.l4.point.bias)))
    assert torch.allclose(out, decoder.residual(h), atol=1e-5)


def test_a_per_frame_decoder_decodes_each_frame_on_its_own_statistics():
    """decoder_norm 'frame': a frame's output is the same alone or in any batch, in training
    and in inference (no running statistics), and equals instance norm over its points."""
    torch.manual_seed(0)
    decoder = PatchDecoder(feature_dim=8, width=32, norm="frame")
    features, uv, grid = torch.randn(3, 6, 8), torch.rand(6, 2), patch_grid(4)
    pairs = grid_pairs(6, grid)
    batch = decoder(features, uv, *pairs)["residuals"]
    alone = decoder(features[1:2], uv, *pairs)["residuals"]
    assert torch.allclose(batch[1:2], alone, atol=1e-5)
    assert torch.equal(decoder.n1.norm.running_mean, torch.zeros(32))  # nothing accumulated
    with torch.no_grad():
        inference = decoder.eval()(features, uv, *pairs)["residuals"]
    assert torch.allclose(inference, batch, atol=1e-5)
    # against a batch-norm decoder with the same weights, on one frame in training mode: the same
    batch_norm = PatchDecoder(feature_dim=8, width=32, norm="batch")
    batch_norm.load_state_dict(decoder.state_dict())
    assert torch.allclose(batch_norm.train()(features[1:2], uv, *pairs)["residuals"], alone, atol=1e-4)


def test_an_unknown_decoder_norm_is_refused():
    from scale_render.errors import InputError

    with pytest.raises(InputError, match="decoder_norm"):
        ScaleModelConfig(decoder_norm="layer")


@pytest.mark.parametrize(
    "field, value",
    [("unet_width", -1), ("feature_dim", 0), ("mlp_width", -5), ("patch_points", 0), ("color_octaves", -1)],
)
def test_an_impossible_network_size_is_refused_naming_the_field(field, value):
    from scale_render.errors import InputError

    with pytest.raises(InputError, match=f"model config: {field}: expected"):
        ScaleModelConfig(**{field: value})


def test_points_follow_the_body_rigidly_in_world(anny_body, layout16):
    """With root-normalised inputs the prediction moves rigidly with the global orientation."""
    torch.manual_seed(0)
    model = ScaleModel(ScaleModelConfig(uv_res=16), layout16).eval()
    poses = 0.3 * torch.randn(1, 24, 3)
    turned = poses.clone()
    turned[0, 0] = torch.tensor([math.pi / 2, 0.0, 0.4])
    a = model(posed_inputs(anny_body, layout16, poses, torch.zeros(1, 3)))
    b = model(posed_inputs(anny_body, layout16, turned, torch.tensor([[1.0, 2.0, 0.9]])))
    assert torch.allclose(a.points, b.points, atol=5e-4)  # float32 round-off through an untrained net
    assert a.points.shape == (1, layout16.num_pixels, 16, 3)
    assert torch.allclose(a.normals.norm(dim=-1), torch.ones(1), atol=1e-5)
    assert a.colors.min() >= 0 and a.colors.max() <= 1


def test_articulation_puts_zero_residuals_on_the_body_points(anny_body, layout16):
    model = ScaleModel(ScaleModelConfig(uv_res=16), layout16).eval()
    for head in (model.decoder.residual.l8,):
        torch.nn.init.zeros_(head.weight)
        torch.nn.init.zeros_(head.bias)
    inputs = posed_inputs(anny_body, layout16, torch.zeros(1, 24, 3), torch.zeros(1, 3))
    out = model(inputs)
    assert torch.allclose(out.points, inputs.body_points[:, :, None].expand_as(out.points), atol=1e-6)


@pytest.mark.parametrize(
    "flags",
    [
        {"articulation": False},
        {"use_uv_coords": False},
        {"encoder": "pointnet"},
        {"encoder": "global"},
        {"predict_normals": False},
        {"vert_offset": True},
        {"vert_offset": True, "decoder_norm": "frame"},
    ],
)
def test_every_ablation_builds_and_trains_a_step(anny_body, layout16, flags):
    torch.manual_seed(0)
    model = ScaleModel(ScaleModelConfig(uv_res=16, mlp_width=32, unet_width=8, **flags), layout16)
    inputs = posed_inputs(anny_body, layout16, 0.2 * torch.randn(2, 24, 3), torch.zeros(2, 3))
    out = model(inputs).flat()
    assert out.points.shape[1] == layout16.num_pixels * (1 if flags.get("vert_offset") else 16)
    assert (out.normals is None) == (flags.get("predict_normals") is False)
    gt = inputs.body_points + 0.01
    terms = scale_losses(
        out.points,
        out.normals,
        out.colors,
        out.residuals,
        gt,
        torch.nn.functional.normalize(gt, dim=-1),
        torch.rand_like(gt),
        LossWeights(normal=0.1, color=0.1),
    )
    terms["total"].backward()
    assert all(p.grad is not None for p in model.decoder.residual.parameters())


def test_nearest_indices_agree_with_brute_force():
    torch.manual_seed(0)
    queries, targets = torch.randn(300, 3), torch.randn(500, 3)
    assert torch.equal(nearest_indices(queries, targets), torch.cdist(queries, targets).argmin(1))


def test_chamfer_is_zero_on_identical_sets_and_grows_with_an_offset():
    points = torch.randn(1, 200, 3)
    normals = torch.nn.functional.normalize(points, dim=-1)
    zero = scale_losses(
        points, normals, None, torch.zeros_like(points), points, normals, torch.rand_like(points), LossWeights()
    )
    assert float(zero["chamfer"]) < 1e-10 and float(zero["normal"]) < 1e-6
    shifted = scale_losses(
        points + torch.tensor([0.0, 0.0, 0.01]),
        normals,
        None,
        torch.zeros_like(points),
        points,
        normals,
        torch.rand_like(points),
        LossWeights(),
    )
    assert 0 < float(shifted["chamfer"]) <= 2 * 1e-4 + 1e-9


@pytest.mark.parametrize("training", [False, True])
def test_a_widened_unet_computes_what_the_narrow_one_does_and_its_new_channels_learn(training):
    from scale_render.model.unet import PosmapUNet, widen_state

    torch.manual_seed(0)
    narrow, wide = PosmapUNet(3, 24, 8, 32), PosmapUNet(3, 24, 16, 32)
    for module in narrow.modules():  # trained-looking statistics, so that a misplaced channel shows
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.normal_()
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.normal_()
            module.bias.data.normal_()
    wide.load_state_dict(widen_state(narrow, wide))
    narrow.train(training)
    wide.train(training)
    posmap = torch.randn(3, 3, 32, 32)
    expected = narrow(posmap)
    assert torch.allclose(wide(posmap), expected, atol=1e-5)
    wide(posmap).square().mean().backward()
    bottleneck = wide.up[0][1].weight.grad  # ConvTranspose: in × out; the extra inputs are rows 64:
    assert bottleneck[64:].abs().sum() > 0


def test_widening_refuses_unets_of_other_levels():
    from scale_render.model.unet import PosmapUNet, widen_state

    with pytest.raises(ValueError, match="levels"):
        widen_state(PosmapUNet(3, 24, 8, 16), PosmapUNet(3, 24, 16, 32))
