"""The compiled decoder kernel: its values and gradient against torch, its fused decoder layers
against their torch composition, and the folded inference decoder against the training graph,
with the kernel and with torch's fallback."""

import platform

import pytest
import torch
from torch.nn import functional as F

from scale_render.model import decoder as decoder_module
from scale_render.model import decoder_kernel as kernel
from scale_render.model.decoder import PatchDecoder, grid_pairs, patch_grid


@pytest.fixture(params=["c", "c-chunks", "torch"])
def backend(request, monkeypatch):
    """The C decoder on MKL; the kernel under torch's products over chunks; torch alone."""
    if request.param == "c-chunks":
        monkeypatch.setattr(decoder_module, "decoder_forward", lambda *args: None)
    if request.param == "torch":
        monkeypatch.setattr(kernel, "load_kernel", lambda: None)
    return request.param


def test_the_c_decoder_runs_on_torchs_mkl_here():
    assert kernel.kernel_name() == "c+mkl"


def test_the_kernel_is_built_on_this_machine():
    """make installs gcc, so a missing kernel here is a bug (the fallback is about twice as slow)."""
    assert kernel.kernel_name() in ("c", "c+mkl")


def edge_values() -> torch.Tensor:
    return torch.cat(
        [
            torch.linspace(-120, 120, 240_001),
            torch.randn(100_000) * 4,
            torch.tensor([0.0, -0.0, 1e-30, -1e-30, 1e5, -1e5, 20.0, -20.0, 80.0, -80.0]),
        ]
    )


def test_values_match_torch_in_double_to_float_rounding():
    x = edge_values()
    reference = F.softplus(x.double())
    error = (kernel.softplus(x).double() - reference).abs() / reference.abs().clamp_min(1.0)
    assert error.max() < 2e-7
    assert (kernel.softplus(x) >= 0).all()


def test_gradient_matches_torch():
    x = edge_values().requires_grad_()
    grad = torch.randn_like(x)
    kernel.softplus(x).backward(grad)
    expected = grad.double() * torch.sigmoid(x.detach().double())
    assert ((x.grad.double() - expected).abs() / grad.abs().double().clamp_min(1.0)).max() < 2e-7


def test_fused_layers_equal_their_torch_composition(backend):
    torch.manual_seed(0)
    rows, cols = 300, 64
    x, bias = torch.randn(rows, cols) * 3, torch.randn(cols)
    table, table_rows = torch.randn(20, cols), torch.randint(0, 20, (rows,))
    p, w_p = torch.rand(rows, 2), torch.randn(2, cols)
    expected = F.softplus(x + table[table_rows] + p @ w_p + bias)
    assert torch.allclose(kernel.softplus_rows(x, bias, table, table_rows, p, w_p), expected, atol=1e-6)
    assert torch.allclose(
        kernel.softplus_rows(None, bias, table, table_rows, p, w_p),
        F.softplus(table[table_rows] + p @ w_p + bias),
        atol=1e-6,
    )
    inplace = x.clone()
    kernel.softplus_rows(inplace, bias, out=inplace)
    assert torch.allclose(inplace, F.softplus(x + bias), atol=1e-6)
    weight, weight_bias = torch.randn(3, cols), torch.randn(3)
    assert torch.allclose(
        kernel.softplus_project(x, bias, weight, weight_bias),
        F.linear(F.softplus(x + bias), weight, weight_bias),
        atol=1e-4,
    )


@pytest.mark.parametrize("flags", [{}, {"use_uv_coords": False}, {"predict_normals": False, "predict_colors": False}])
def test_folded_inference_equals_the_training_graph(backend, flags):
    """BatchNorm statistics from a few training batches, then eval: the folded, chunked path
    (no grad) must give what the layer-by-layer graph gives (grad enabled), for two bodies."""
    torch.manual_seed(0)
    decoder = PatchDecoder(feature_dim=16, width=64, **flags).train()
    grid = patch_grid(16)
    with torch.no_grad():
        for _ in range(3):
            decoder(torch.randn(2, 30, 16) * 2, torch.rand(30, 2), *grid_pairs(30, grid))
    decoder.eval()
    features, uv = torch.randn(2, 40, 16), torch.rand(40, 2)
    pairs = grid_pairs(40, grid)
    expected = decoder(features, uv, *pairs)
    with torch.no_grad():
        folded = decoder._forward_folded(
            torch.cat([features, uv[None].expand(2, -1, -1)], -1) if decoder.use_uv_coords else features,
            *pairs,
            chunk=100,
        )
        through_forward = decoder(features, uv, *pairs)
    assert set(folded) == set(expected)
    for name in expected:
        assert torch.allclose(folded[name], expected[name], atol=2e-5), name
        assert torch.allclose(through_forward[name], expected[name], atol=2e-5), name


def test_folded_weights_follow_parameter_updates():
    torch.manual_seed(0)
    decoder = PatchDecoder(feature_dim=8, width=32).eval()
    features, uv, pairs = torch.randn(1, 5, 8), torch.rand(5, 2), grid_pairs(5, patch_grid(4))
    with torch.no_grad():
        before = decoder(features, uv, *pairs)["residuals"]
        decoder.residual.l8.bias += 1.0
        after = decoder(features, uv, *pairs)["residuals"]
    assert torch.allclose(after, before + 1.0, atol=1e-5)


def test_bf16_autocast_stays_close_to_float32():
    torch.manual_seed(0)
    decoder = PatchDecoder(feature_dim=8, width=32).eval()
    features, uv, pairs = torch.randn(1, 5, 8), torch.rand(5, 2), grid_pairs(5, patch_grid(4))
    with torch.no_grad():
        fp32 = decoder(features, uv, *pairs)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            bf16 = decoder(features, uv, *pairs)
    for name in fp32:
        assert (bf16[name].float() - fp32[name]).abs().max() < 0.05, name


def train_step_state(monkeypatch, use_kernel: bool, flags: dict) -> dict[str, torch.Tensor]:
    """Outputs, gradients and BatchNorm running statistics after one training forward/backward."""
    with monkeypatch.context() as patch:
        if not use_kernel:
            patch.setattr(kernel, "load_kernel", lambda: None)
        torch.manual_seed(0)
        decoder = PatchDecoder(feature_dim=16, width=64, **flags).train()
        features = (torch.randn(2, 30, 16) * 2).requires_grad_()
        out = decoder(features, torch.rand(30, 2), *grid_pairs(30, patch_grid(16)))
        loss = sum((value * torch.linspace(-1, 1, value.numel()).view_as(value)).sum() for value in out.values())
        loss.backward()
        state = {f"out.{k}": v.detach() for k, v in out.items()}
        state["grad.features"] = features.grad
        state.update(
            {f"grad.{k}": p.grad if p.grad is not None else torch.zeros_like(p) for k, p in decoder.named_parameters()}
        )
        state.update({f"buffer.{k}": b.float() for k, b in decoder.named_buffers()})
        return state


@pytest.mark.parametrize("flags", [{}, {"use_uv_coords": False}])
def test_fused_training_layers_equal_the_separate_modules(monkeypatch, flags):
    fused = train_step_state(monkeypatch, True, flags)
    separate = train_step_state(monkeypatch, False, flags)
    assert fused.keys() == separate.keys()
    for key, expected in separate.items():
        scale = expected.abs().max().clamp_min(1.0)
        if key.startswith("grad.") and key.endswith(".bias"):
            # a bias before a BatchNorm has an exactly zero gradient; the separate modules give rounding noise
            scale = torch.maximum(scale, separate[key[:-4] + "weight"].abs().max())
        assert (fused[key] - expected).abs().max() <= 1e-4 * scale, key


def test_adding_patch_rows_on_the_grid_is_the_indexed_add_with_its_gradients():
    from scale_render.model.decoder import add_patch_rows

    torch.manual_seed(0)
    grid_index, _ = grid_pairs(7, patch_grid(4))
    weights = torch.randn(2, 28, 5)

    def gradients(add, index):
        per_point = torch.randn(2, 28, 5, generator=torch.Generator().manual_seed(1)).requires_grad_()
        per_patch = torch.randn(2, 7, 5, generator=torch.Generator().manual_seed(2)).requires_grad_()
        out = add(per_point, per_patch, index)
        (out * weights).sum().backward()
        return out.detach(), per_point.grad, per_patch.grad

    for index in (grid_index, grid_index[torch.randperm(28)]):
        ours = gradients(add_patch_rows, index)
        indexed = gradients(lambda a, b, i: a + b[:, i], index)
        for mine, theirs in zip(ours, indexed):
            assert torch.allclose(mine, theirs, atol=1e-6)


@pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64"), reason="an x86 flag")
def test_the_portable_build_without_avx512_gives_the_same_values(tmp_path, monkeypatch):
    """Machines without AVX-512 read the same table through plain loads (the other branch of decoder_kernel.c)."""
    portable = kernel.build_kernel(tmp_path, kernel.PORTABLE_FLAGS)
    assert portable is not None
    monkeypatch.setattr(kernel, "load_kernel", lambda: portable)
    x = edge_values()
    assert torch.allclose(kernel.softplus(x), F.softplus(x), atol=2e-7, rtol=2e-7)
    torch.manual_seed(0)
    rows, cols = 50, 40
    z, bias = torch.randn(rows, cols) * 3, torch.randn(cols)
    table, table_rows, p, w_p = (
        torch.randn(9, cols),
        torch.randint(0, 9, (rows,)),
        torch.rand(rows, 2),
        torch.randn(2, cols),
    )
    assert torch.allclose(
        kernel.softplus_rows(z, bias, table, table_rows, p, w_p),
        F.softplus(z + table[table_rows] + p @ w_p + bias),
        atol=1e-6,
    )


def test_an_unwritable_cache_falls_back_with_one_notice(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert kernel.build_kernel(blocker / "kernels") is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fast decoder kernel unavailable" in err[0] and "cannot build it" in err[0]


def test_softplus_of_other_dtypes_is_torchs():
    x = torch.linspace(-6, 6, 101)
    for dtype in (torch.bfloat16, torch.float64):
        assert torch.equal(kernel.softplus(x.to(dtype)), F.softplus(x.to(dtype)))
