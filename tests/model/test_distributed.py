"""torchrun with 2 CPU processes (gloo) computes the same training as 1 process with the same
global batch split into 2 micro-batches: with M points on every patch, and with the points
spread by the patches' areas (each micro-batch, or process, spreads its own)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from scale_render.config import make_config
from scale_render.train import train
from tests.model.fake_data import write_fake_dataset


@pytest.mark.parametrize("area_density", [False, True], ids=["per_patch", "area_density"])
def test_two_processes_equal_one_process_with_the_same_global_batch(anny_body, tmp_path, area_density):
    data = write_fake_dataset(tmp_path / "data", anny_body, num_sequences=3, frames=4, points=1500)
    common = {"data": str(data), "epochs": 2, "batch_size": 4, "area_density": area_density}
    single = make_config("tiny", {**common, "out": str(tmp_path / "one"), "micro_batches": 2})
    settings = tmp_path / "settings.json"
    settings.write_text(json.dumps({"area_density": area_density}))
    train(single, progress=False)
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(
        [
            str(torchrun),
            "--nproc_per_node",
            "2",
            "--master_port",
            str(29533 + area_density),  # a port per case: they may run side by side
            "-m",
            "scale_render",
            "train",
            "--preset",
            "tiny",
            "--data",
            str(data),
            "--out",
            str(tmp_path / "two"),
            "--epochs",
            "2",
            "--batch-size",
            "4",
            "--threads",
            "1",
            "--config",
            str(settings),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    # Compare what the models compute, in training mode (batch statistics): biases that feed a
    # BatchNorm get no true gradient, so Adam turns round-off into lr-sized drift there, and the
    # running statistics are rank 0's in a DDP job; neither changes the predictions.
    from scale_render.scale_run import build_model, load_scale_run
    from scale_render.train import load_split

    one = load_scale_run(tmp_path / "one", anny_body)
    model_one, layout = one.model, one.layout
    model_two = load_scale_run(tmp_path / "two", anny_body).model
    frames = load_split(data, "train", anny_body, layout, gt_points=100)
    inputs = frames.batch(torch.arange(min(4, len(frames))))[0]
    with torch.no_grad():
        a, b = model_one.train()(inputs), model_two.train()(inputs)
    untrained = make_config("tiny", {**common, "out": str(tmp_path / "fresh")})
    fresh = build_model(untrained, anny_body)[0].train()
    with torch.no_grad():
        c = fresh(inputs)
    moved = (a.points - c.points).abs().max()
    assert moved > 1e-3  # training changed the model...
    print(f"moved {float(moved):.4g}, difference {float((a.points - b.points).abs().max()):.4g}")
    # ...and both jobs changed it the same way (spread by area, not to round-off: the second
    # micro-batch measures its areas after the first one's BatchNorm update, the second process
    # with rank 0's statistics from before it; 0.2 % of the move here, against 1e-5 per patch)
    assert (a.points - b.points).abs().max() < 0.02 * moved
