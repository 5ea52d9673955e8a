"""train-renderer and eval-renderer end to end on a tiny dataset and a tiny SCALE run."""

from __future__ import annotations

import json

import pytest

from scale_render.cli import main
from scale_render.config import make_config
from scale_render.train import train
from smplpix.pairs import ImagePairs
from tests.model.fake_data import write_fake_dataset

TINY_NETWORK = {"network": {"width": 4, "levels": 3, "max_width": 8}, "checkpoint_minutes": 0}


@pytest.fixture(scope="module")
def scale_run(anny_body, tmp_path_factory):
    root = tmp_path_factory.mktemp("neural")
    data = write_fake_dataset(root / "data", anny_body, num_sequences=3, frames=2, points=4000)
    config = make_config("tiny", {"data": str(data), "out": str(root / "scale"), "epochs": 1, "batch_size": 2})
    train(config, progress=False)
    return root / "scale", data


def test_train_then_evaluate_the_renderer(scale_run, tmp_path, capsys):
    run, data = scale_run
    (tmp_path / "net.json").write_text(json.dumps(TINY_NETWORK))
    code = main(
        [
            "train-renderer",
            "--scale-run",
            str(run),
            "--data",
            str(data),
            "--out",
            str(tmp_path / "r"),
            "--size",
            "64",
            "--views",
            "2",
            "--epochs",
            "1",
            "--batch-size",
            "2",
            "--raster",
            "cpu",
            "--config",
            str(tmp_path / "net.json"),
        ]
    )
    assert code == 0
    pairs = ImagePairs.load(tmp_path / "r" / "pairs_train.safetensors")
    train_frames = len(list((data / "train").glob("*.npz")))
    assert len(pairs) == 2 * train_frames and pairs.size == (64, 64)
    assert pairs.target_mask.float().mean() > pairs.input_mask.float().mean() > 0.01  # the target is the closed one
    assert (tmp_path / "r" / "model.safetensors").exists()

    code = main(
        [
            "eval-renderer",
            "--run",
            str(tmp_path / "r"),
            "--json",
            str(tmp_path / "e.json"),
            "--strip",
            str(tmp_path / "strip.png"),
        ]
    )
    assert code == 0
    result = json.loads((tmp_path / "e.json").read_text())
    assert set(result["methods"]) == {"network", "oracle", "raw_splat", "large_splat", "pull_push"}
    temporal = result["temporal"]
    assert temporal["pairs"] >= 1 and temporal["consecutive_diff"]["ground_truth"] > 0
    assert set(temporal["flicker_vs_ground_truth"]) == {"network", "raw_splat", "pull_push"}
    assert result["views"] == 4 and result["frames"] == len(list((data / "test").glob("*.npz")))
    raw, filled = result["methods"]["raw_splat"], result["methods"]["pull_push"]
    assert filled["psnr_masked"] > raw["psnr_masked"]  # filling holes beats leaving them black
    assert (tmp_path / "strip.png").stat().st_size > 0
    assert "pull-push" in capsys.readouterr().out


def test_eval_renderer_on_a_folder_that_is_no_run(tmp_path, capsys):
    assert main(["eval-renderer", "--run", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a renderer run" in err[0]


def test_train_renderer_needs_its_sources(tmp_path, capsys):
    assert main(["train-renderer", "--out", str(tmp_path / "r"), "--scale-run", "a", "b", "--data", "x"]) == 2
    assert "one dataset per SCALE run" in capsys.readouterr().err


def test_a_dataset_finds_the_scale_model_of_its_outfit(tmp_path):
    from scale_render.errors import InputError
    from scale_render.neural import PairConfig, matching_scale_run

    config = PairConfig(scale_runs=["models/blazerlong", "models/skirt"], datas=["d/blazerlong", "d/skirt"])
    (tmp_path / "meta.json").write_text(json.dumps({"outfit": "skirt"}))
    assert matching_scale_run(config, str(tmp_path)) == "models/skirt"
    (tmp_path / "meta.json").write_text(json.dumps({"outfit": "tuxedo"}))
    with pytest.raises(InputError, match="tuxedo"):
        matching_scale_run(config, str(tmp_path))


def test_native_sizes_keep_the_splat_density_of_256():
    import math

    from scale_render.neural import input_point_size, native_density

    assert native_density(256) == 1.0 and native_density(128) == 1.0 and native_density(512) == 4.0
    for size in (256, 384, 512, 1024):
        density = native_density(size)
        # points per pixel² and the splat width in pixels are those of 256² at any size
        assert math.isclose(input_point_size(size, density), 1.0)
        assert math.isclose(density / (size / 256) ** 2, 1.0)
    assert input_point_size(512) == 2.0  # the model's own points at 512²: twice as wide
