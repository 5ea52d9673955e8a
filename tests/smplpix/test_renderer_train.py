"""The renderer network learns: on one fixed pair the loss falls and the PSNR passes the raw splat."""

from __future__ import annotations

import math

import pytest
import torch

from smplpix.camera import frame_bounds
from smplpix.config import RendererConfig, RendererTrainConfig, renderer_config_from_dict
from smplpix.fill import pull_push, target_holes
from smplpix.metrics import psnr, ssim
from smplpix.pairs import ImagePairs
from smplpix.raster import rasterise_points
from smplpix.runs import CSVLog
from smplpix.train import load_renderer, train_renderer


def sphere_pair(size: int = 64, dense: int = 20000, sparse: int = 1200, seed: int = 0):
    """A striped sphere: the dense cloud splatted wide is the target, a sparse subset at 1 px the input."""
    g = torch.Generator().manual_seed(seed)
    points = torch.nn.functional.normalize(torch.randn(dense, 3, generator=g), dim=-1) * 0.5
    colors = torch.stack(
        [0.5 + 0.5 * torch.sin(12 * points[:, 2]), 0.4 + 0.3 * points[:, 0], 0.6 - 0.3 * points[:, 1]], -1
    )
    camera = frame_bounds(torch.full((3,), -0.5), torch.full((3,), 0.5), size, size)
    target = rasterise_points(points, colors.clamp(0, 1), camera, 3.0)
    source = rasterise_points(points[:sparse], colors[:sparse].clamp(0, 1), camera, 1.0)
    return ImagePairs.from_rasters([source], [target])


def tiny_run(tmp_path, out: str, **settings):
    """The config of a tiny renderer run in ``tmp_path/out`` on four sphere pairs (written once
    per test folder), batch 2, a checkpoint at each epoch end; ``settings`` over that."""
    pairs = tmp_path / "pairs.safetensors"
    if not pairs.exists():
        ImagePairs.concat([sphere_pair(seed=s) for s in range(4)]).save(pairs)
    base = {
        "pairs": str(pairs),
        "out": str(tmp_path / out),
        "network": {"width": 4, "levels": 3, "max_width": 8},
        "batch_size": 2,
        "checkpoint_minutes": 0.0,
    }
    return renderer_config_from_dict({**base, **settings})


def test_pull_push_keeps_covered_pixels_and_fills_smooth_holes():
    y, x = torch.meshgrid(torch.linspace(0, 1, 48), torch.linspace(0, 1, 40), indexing="ij")
    image = torch.stack([x, y, x * y])[None]
    mask = torch.rand(1, 48, 40, generator=torch.Generator().manual_seed(1)) > 0.8
    filled = pull_push(image, mask)
    holes = ~mask[:, None].expand_as(image)
    assert torch.equal(filled[~holes], image[~holes])
    assert (filled - image)[holes].abs().mean() < 0.02  # zero-filled holes would be off by ~0.4


def test_masked_metrics_ignore_the_outside():
    a = torch.rand(1, 3, 32, 32)
    b = a.clone()
    b[..., :16] = 1 - b[..., :16]
    mask = torch.zeros(1, 32, 32, dtype=torch.bool)
    mask[..., 22:] = True  # beyond the 11-pixel SSIM window of the changed half
    assert math.isinf(psnr(a, b, mask).item()) or psnr(a, b, mask).item() > 90
    assert ssim(a, b, mask).item() > 0.99 > 0.9 > ssim(a, b).item()


def test_tiny_renderer_learns_one_pair(tmp_path):
    pairs = sphere_pair()
    ImagePairs.concat([pairs] * 150).save(tmp_path / "pairs.safetensors")  # one epoch of 150 steps on the same pair
    x, target, mask = ImagePairs.load(tmp_path / "pairs.safetensors").batch(torch.tensor([0]), prefill=True)
    raw = psnr(x[:, :3], target).item()
    config = RendererTrainConfig(
        pairs=str(tmp_path / "pairs.safetensors"),
        out=str(tmp_path / "run"),
        network=RendererConfig(width=8, levels=3, max_width=16),
        epochs=1,
        batch_size=1,
        lr=3e-3,
        augment=False,
        checkpoint_minutes=0.0,
    )
    train_renderer(config, progress=False)
    losses = [float(r["total"]) for r in CSVLog(tmp_path / "run" / "log.csv").rows()]
    assert sum(losses[-10:]) / 10 < 0.5 * sum(losses[:10]) / 10
    model, _ = load_renderer(tmp_path / "run")
    with torch.no_grad():
        learned = psnr(model(x), target).item()
    assert learned > raw + 3, (learned, raw)


def test_resume_equals_a_clean_run(tmp_path):
    train_renderer(tiny_run(tmp_path, "clean", epochs=2), progress=False)
    cut = tiny_run(tmp_path, "cut", epochs=2)
    train_renderer(cut, progress=False, stop_after_steps=3)
    train_renderer(cut, resume=True, progress=False)
    a, _ = load_renderer(tmp_path / "clean")
    b, _ = load_renderer(tmp_path / "cut")
    for (name, p), q in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.allclose(p.float(), q.float(), atol=1e-6), name


def test_unknown_setting_is_named():
    with pytest.raises(ValueError, match="network.depth"):
        renderer_config_from_dict({"network": {"depth": 3}})


def test_a_time_budget_ends_the_run_with_final_weights(tmp_path):
    summary = train_renderer(tiny_run(tmp_path, "r", epochs=50, max_minutes=1e-9), progress=False)
    assert summary["step"] == 1 and (tmp_path / "r" / "model.safetensors").exists()


def test_crops_cut_the_same_window_from_input_and_target():
    pairs = ImagePairs.concat([sphere_pair(64, seed=s) for s in range(3)])
    full_x, full_target, full_mask = pairs.batch(torch.arange(3))
    x, target, mask = pairs.batch(torch.arange(3), generator=None, crop=32)  # the centre
    assert x.shape[-2:] == (32, 32) and target.shape[-2:] == (32, 32) and mask.shape[-2:] == (32, 32)
    assert torch.equal(target, full_target[:, :, 16:48, 16:48]) and torch.equal(mask, full_mask[:, 16:48, 16:48])
    assert torch.equal(x[:, :3], full_x[:, :3, 16:48, 16:48])
    from smplpix.pairs import crop_windows

    same = ImagePairs.concat([sphere_pair(64)] * 4).target_rgb  # one pair four times: windows differ per pair
    windows = crop_windows([same], 16, torch.Generator().manual_seed(0))[0]
    assert len({tuple(w.flatten().tolist()) for w in windows}) >= 2
    with pytest.raises(Exception, match="crop"):
        RendererTrainConfig(crop=40)


def test_atomic_writes_leave_no_temporary_and_the_usual_mode(tmp_path):
    import os
    import stat

    from smplpix.runs import atomic_write, atomic_write_text

    atomic_write_text(tmp_path / "a.json", "{}")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o666 & ~umask
    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "b.bin", lambda tmp: (tmp.write_bytes(b"half"), (_ for _ in ()).throw(RuntimeError())))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_target_holes_are_the_gaps_inside_a_splat_not_the_background():
    mask = torch.zeros(1, 64, 64, dtype=torch.bool)
    mask[:, 16:48, 16:48] = True
    mask[:, 30, 30] = mask[:, 20, 40:42] = False  # two gaps a sparse sample leaves
    holes = target_holes(mask)
    assert holes[0, 30, 30] and holes[0, 20, 40] and holes[0, 20, 41]
    assert int(holes.sum()) == 3  # the background around the square is not a hole


def test_a_supersampled_splat_averages_a_print_finer_than_a_pixel():
    from smplpix.raster import supersampled_splat
    from smplpix.raster_select import CPURasteriser

    g = torch.Generator().manual_seed(0)
    xy = torch.rand(60000, 2, generator=g) - 0.5  # a plane facing the camera (z up, seen along y), 1 m wide
    points = torch.stack([xy[:, 0], torch.zeros(60000), xy[:, 1]], 1)
    stripes = ((xy[:, 0] * 400).floor() % 2)[:, None].expand(-1, 3)  # 2.5 mm stripes, a pixel is ~16 mm
    camera = frame_bounds(torch.tensor([-0.5, -0.01, -0.5]), torch.tensor([0.5, 0.01, 0.5]), 64, 64)
    raster = CPURasteriser()
    one = supersampled_splat(raster, points, stripes, camera, 0.003, 1)
    four = supersampled_splat(raster, points, stripes, camera, 0.003, 4)
    inside = one.mask & four.mask
    assert inside.float().mean() > 0.25  # the plane fills the middle of the frame
    assert four.rgb[inside].std() < 0.5 * one.rgb[inside].std()  # one point's colour per pixel is a coin toss
    assert abs(four.rgb[inside].mean() - 0.5) < 0.05


def test_the_loss_ignores_the_holes_of_the_target(tmp_path):
    clean = sphere_pair()
    holey = sphere_pair()
    gaps = (torch.rand(clean.target_mask.shape, generator=torch.Generator().manual_seed(3)) < 0.15) & clean.target_mask
    holey.target_rgb[gaps] = 0
    holey.target_mask[gaps] = False
    ImagePairs.concat([holey] * 150).save(tmp_path / "pairs.safetensors")
    x, target, _ = clean.batch(torch.tensor([0]), prefill=True)
    painted = {}
    for ignore in (True, False):
        config = RendererTrainConfig(
            pairs=str(tmp_path / "pairs.safetensors"),
            out=str(tmp_path / f"run{ignore}"),
            network=RendererConfig(width=8, levels=3, max_width=16),
            epochs=1,
            batch_size=1,
            lr=3e-3,
            augment=False,
            checkpoint_minutes=0.0,
            ignore_target_holes=ignore,
        )
        train_renderer(config, progress=False)
        model, _ = load_renderer(tmp_path / f"run{ignore}")
        with torch.no_grad():
            painted[ignore] = model(x)[0].permute(1, 2, 0)[gaps[0]]
    truth = target[0].permute(1, 2, 0)[gaps[0]]
    error = {k: float((v - truth).abs().mean()) for k, v in painted.items()}
    assert error[True] < 0.7 * error[False], error  # taught the background there, it paints it darker


def test_a_corrupt_newest_checkpoint_falls_back_to_the_previous_one(tmp_path, capsys):
    from smplpix.errors import RunError

    train_renderer(tiny_run(tmp_path, "clean", epochs=3), progress=False)
    cut = tiny_run(tmp_path, "cut", epochs=3)
    train_renderer(cut, progress=False, stop_after_steps=4)  # checkpoints after epochs 1 and 2
    newest = tmp_path / "cut" / "checkpoint.safetensors"
    assert (tmp_path / "cut" / "checkpoint.previous.safetensors").exists()
    newest.write_bytes(newest.read_bytes()[:100])  # a crash in the middle of writing it
    train_renderer(cut, resume=True, progress=False)
    assert "resuming from the previous checkpoint (step 2)" in capsys.readouterr().err
    a, _ = load_renderer(tmp_path / "clean")
    b, _ = load_renderer(tmp_path / "cut")
    for (name, p), q in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.allclose(p.float(), q.float(), atol=1e-6), name  # the lost steps were taken again
    for name in ("checkpoint.safetensors", "checkpoint.previous.safetensors"):
        path = tmp_path / "cut" / name
        path.write_bytes(b"not a checkpoint")
    with pytest.raises(RunError, match="cannot read this checkpoint"):
        train_renderer(cut, resume=True, progress=False)


def test_a_resumed_time_budget_goes_on_from_the_time_already_trained(tmp_path):
    import json

    config = tiny_run(tmp_path, "r", epochs=50, max_minutes=60.0, lr_schedule="cosine")
    train_renderer(config, progress=False, stop_after_steps=3)
    info_path = tmp_path / "r" / "checkpoint.json"
    first = json.loads(info_path.read_text())["trained_seconds"]
    logged = sum(float(r["step_seconds"]) for r in CSVLog(tmp_path / "r" / "log.csv").rows())
    assert first > 0 and abs(first - logged) < 1e-2
    info = json.loads(info_path.read_text())
    del info["trained_seconds"]  # a checkpoint from before it was recorded: the log tells
    info_path.write_text(json.dumps(info))
    train_renderer(config, resume=True, progress=False, stop_after_steps=1)
    second = json.loads(info_path.read_text())["trained_seconds"]
    last_step = float(CSVLog(tmp_path / "r" / "log.csv").rows()[-1]["step_seconds"])
    assert abs(second - (first + last_step)) < 1e-2  # the budget was not restarted


@pytest.mark.parametrize("side", [1, 3, 7, 21])
def test_the_separable_dilation_is_the_square_max_filter(side):
    from torch.nn import functional as F

    from smplpix.fill import dilate

    generator = torch.Generator().manual_seed(side)
    values = torch.randn(2, 3, 37, 50, generator=generator)
    coverage = (torch.rand(1, 1, 64, 64, generator=generator) > 0.8).float()
    for x in (values, coverage):
        assert torch.equal(dilate(x, side), F.max_pool2d(x, side, stride=1, padding=side // 2))
