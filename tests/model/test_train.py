"""SCALE training for real on a tiny dataset: the loss falls, checkpoints resume exactly."""

import json

import pytest
import torch

from scale_render.config import make_config
from scale_render.scale_run import build_model, load_scale_run
from scale_render.train import train
from smplpix.runs import CSVLog
from tests.model.fake_data import write_fake_dataset


@pytest.fixture(scope="module")
def fake_data(anny_body, tmp_path_factory):
    return write_fake_dataset(tmp_path_factory.mktemp("fake"), anny_body)


def test_training_lowers_the_chamfer_distance(fake_data, tmp_path):
    config = make_config(
        "tiny",
        {
            "data": str(fake_data),
            "out": str(tmp_path / "run"),
            "epochs": 12,
            "batch_size": 2,
            "lr": 3e-3,
            "normal_color_from": 6,
        },
    )
    train(config, progress=False)
    rows = CSVLog(tmp_path / "run" / "log.csv").rows()
    first = sum(float(r["chamfer"]) for r in rows[:4]) / 4
    last = sum(float(r["chamfer"]) for r in rows[-4:]) / 4
    assert last < 0.5 * first, (first, last)
    assert (tmp_path / "run" / "model.safetensors").exists() and (tmp_path / "run" / "config.json").exists()
    run = load_scale_run(tmp_path / "run")
    assert run.config.model.uv_res == 16 and not run.model.training and run.body.name == "anny"


def test_resume_continues_exactly_where_it_stopped(anny_body, fake_data, tmp_path):
    overrides = {"data": str(fake_data), "epochs": 3, "batch_size": 2}
    straight = make_config("tiny", {**overrides, "out": str(tmp_path / "a")})
    train(straight, progress=False)
    interrupted = make_config("tiny", {**overrides, "out": str(tmp_path / "b")})
    train(interrupted, progress=False, stop_after_steps=4)  # stops mid-epoch 1 (3 steps per epoch)
    train(interrupted, resume=True, progress=False)
    from safetensors.torch import load_file

    wa, wb = load_file(str(tmp_path / "a" / "model.safetensors")), load_file(str(tmp_path / "b" / "model.safetensors"))
    assert wa.keys() == wb.keys()
    for key in wa:
        assert torch.allclose(wa[key].float(), wb[key].float(), atol=1e-5), key


def test_a_weight_average_is_the_final_weights_and_survives_a_resume(fake_data, tmp_path):
    from safetensors.torch import load_file

    overrides = {"data": str(fake_data), "epochs": 3, "batch_size": 2, "lr": 3e-3, "ema_decay": 0.5}
    straight = make_config("tiny", {**overrides, "out": str(tmp_path / "a")})
    train(straight, progress=False)
    interrupted = make_config("tiny", {**overrides, "out": str(tmp_path / "b")})
    train(interrupted, progress=False, stop_after_steps=4)
    train(interrupted, resume=True, progress=False)
    final = load_file(str(tmp_path / "a" / "model.safetensors"))
    checkpoint = load_file(str(tmp_path / "a" / "checkpoint.safetensors"))  # the last epoch's end
    resumed = load_file(str(tmp_path / "b" / "model.safetensors"))
    names = [k[len("model.") :] for k in final]
    for name in names:  # the average, also after a resume
        weights = final[f"model.{name}"].float()
        assert torch.allclose(weights, checkpoint[f"average.module.{name}"].float()), name
        assert torch.allclose(weights, resumed[f"model.{name}"].float(), atol=1e-5), name
    # not the trained weights: half of each step's weights is the step before's
    assert any(not torch.allclose(final[f"model.{n}"], checkpoint[f"model.{n}"]) for n in names if n.endswith("weight"))
    steps = len(CSVLog(tmp_path / "a" / "log.csv").rows())
    assert int(checkpoint["average.n_averaged"]) == 1 + steps  # the start, then each step
    load_scale_run(tmp_path / "a")


def test_a_second_run_into_the_same_folder_is_refused(fake_data, tmp_path, capsys):
    from scale_render.cli import main
    from smplpix.runs import RunError

    config = make_config("tiny", {"data": str(fake_data), "out": str(tmp_path / "r"), "epochs": 1, "batch_size": 2})
    train(config, progress=False, stop_after_steps=1)
    with pytest.raises(RunError, match="--resume"):
        train(config, progress=False)
    assert main(["train", "--data", str(fake_data), "--out", str(tmp_path / "r"), "--preset", "tiny"]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_evaluation_reports_the_paper_metrics(fake_data, tmp_path):
    from scale_render.evaluate import evaluate_run

    config = make_config("tiny", {"data": str(fake_data), "out": str(tmp_path / "run"), "epochs": 1, "batch_size": 2})
    train(config, progress=False)
    result = evaluate_run(tmp_path / "run", fake_data, "test", seeds=2, progress=False)
    assert result["frames"] > 0 and result["seeds"] == 2
    assert result["chamfer_l2_1e4"] > 0 and 0 <= result["normal_diff_1e1"] <= 20 and 0 <= result["color_l1"] <= 1


def test_warm_start_takes_every_matching_tensor_and_says_what_is_new(fake_data, tmp_path):
    from scale_render.body import load_body
    from scale_render.train import init_weights

    source = make_config("tiny", {"data": str(fake_data), "out": str(tmp_path / "mlp"), "epochs": 1, "batch_size": 2})
    train(source, progress=False)
    trained = load_scale_run(tmp_path / "mlp").model
    target = make_config("tiny", {"data": str(fake_data), "out": str(tmp_path / "tex"), "model": {"color": "texture"}})
    model, _ = build_model(target, load_body("anny"))
    report = init_weights(model, tmp_path / "mlp")
    assert "fresh: color.logits" in report
    for key, value in model.encoder.state_dict().items():
        assert torch.equal(value, trained.encoder.state_dict()[key]), key
    for key, value in model.decoder.l5.state_dict().items():
        assert torch.equal(value, trained.decoder.l5.state_dict()[key])


def test_a_wider_unet_warm_started_from_a_narrower_run_decodes_the_same_points(fake_data, tmp_path):
    from scale_render.body import load_body
    from scale_render.train import load_split, warm_start

    source = make_config("tiny", {"data": str(fake_data), "out": str(tmp_path / "narrow"), "epochs": 1})
    train(source, progress=False)
    trained = load_scale_run(tmp_path / "narrow")
    wide_config = make_config("tiny", {"data": str(fake_data), "model": {"unet_width": 16}})
    body = load_body("anny")
    model, _ = build_model(wide_config, body)
    report = warm_start(model, tmp_path / "narrow", body)
    assert "widened from 8 to 16 channels" in report
    model.eval()
    frames = load_split(fake_data, "train", body, trained.layout, "paper", gt_points=64, seed=0, progress=False)
    batch, *_ = frames.batch(torch.arange(2), "cpu")
    with torch.no_grad():
        narrow_out, wide_out = trained.model(batch), model(batch)
    assert torch.allclose(narrow_out.points, wide_out.points, atol=1e-5)
    assert torch.allclose(narrow_out.normals, wide_out.normals, atol=1e-4)
    assert sum(p.numel() for p in model.encoder.parameters()) > 3 * sum(
        p.numel() for p in trained.model.encoder.parameters()
    )


def test_a_budgeted_run_ends_with_weights_and_a_held_out_curve(fake_data, tmp_path):
    config = make_config(
        "tiny",
        {
            "data": str(fake_data),
            "out": str(tmp_path / "run"),
            "epochs": 1000,
            "batch_size": 2,
            "max_minutes": 0.05,
            "eval_data": str(fake_data),
            "eval_minutes": 0.005,
            "eval_frames": 2,
            "lr_schedule": "cosine",
        },
    )
    train(config, progress=False)
    run = tmp_path / "run"
    rows, curve = CSVLog(run / "log.csv").rows(), CSVLog(run / "eval_log.csv").rows()
    assert (run / "model.safetensors").exists() and 1 <= len(rows) < 1000 * 3
    assert len(curve) >= 2 and curve[-1]["step"] == rows[-1]["step"]
    assert all(float(r["chamfer_l2_1e4"]) > 0 for r in curve)
    assert not any(k.startswith("raw_") for k in curve[0])  # no average: one set of numbers
    load_scale_run(run)


def test_a_held_out_curve_with_a_weight_average_measures_both_weights(fake_data, tmp_path):
    config = make_config(
        "tiny",
        {
            "data": str(fake_data),
            "out": str(tmp_path / "run"),
            "epochs": 2,
            "batch_size": 2,
            "lr": 3e-3,
            "ema_decay": 0.9,
            "eval_data": str(fake_data),
            "eval_minutes": 0.0,
            "eval_frames": 2,
        },
    )
    train(config, progress=False)
    curve = CSVLog(tmp_path / "run" / "eval_log.csv").rows()
    assert [int(r["step"]) for r in curve] == list(range(1, len(curve) + 1))  # every step (eval_minutes 0)
    first, last = curve[0], curve[-1]
    # after one step the average is still nine tenths the weights it started from
    assert first["chamfer_l2_1e4"] != first["raw_chamfer_l2_1e4"]
    assert all(float(r["raw_chamfer_l2_1e4"]) > 0 and float(r["chamfer_l2_1e4"]) > 0 for r in curve)
    assert last["chamfer_l2_1e4"] != last["raw_chamfer_l2_1e4"]


def test_cosine_schedule_warms_up_then_decays_to_zero():
    from smplpix.runs import lr_factor

    f = lr_factor("cosine", 0.1)
    assert f(0.05) == pytest.approx(0.5) and f(0.1) == pytest.approx(1.0)
    assert f(0.55) == pytest.approx(0.5) and f(1.0) == pytest.approx(0.0, abs=1e-9)
    assert lr_factor("constant", 0.1)(0.05) == pytest.approx(0.5) and lr_factor("constant", 0.1)(0.9) == 1.0


def test_one_cycle_rises_from_a_25th_to_its_peak_then_falls_far_below_and_cycles_beta1_against_it():
    from smplpix.runs import lr_factor
    from smplpix.runs.loop import beta1_factor

    f, beta1 = lr_factor("onecycle", 0.3), beta1_factor("onecycle", 0.3)
    assert f(0.0) == pytest.approx(1 / 25) and f(0.3) == pytest.approx(1.0) and f(1.0) == pytest.approx(4e-6)
    assert f(0.15) == pytest.approx((1 + 1 / 25) / 2)  # half-way up the cosine
    assert beta1(0.0) == pytest.approx(0.95) and beta1(0.3) == pytest.approx(0.85) and beta1(1.0) == pytest.approx(0.95)
    assert beta1_factor("cosine", 0.1) is None


def test_resume_takes_the_runs_own_settings_and_refuses_contradictions(fake_data, tmp_path, capsys):
    from scale_render.cli import main

    run = tmp_path / "r"
    config = make_config("tiny", {"data": str(fake_data), "out": str(run), "epochs": 3, "batch_size": 2})
    train(config, progress=False, stop_after_steps=2)
    assert main(["train", "--resume", "--out", str(run), "--lr", "0.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lr is 0.0003" in err[0] and "0.1" in err[0]
    assert main(["train", "--resume", "--out", str(run), "--threads", "1"]) == 0  # no preset, no --data: its own
    rows = CSVLog(run / "log.csv").rows()
    assert int(rows[-1]["step"]) == 3 * (len(list((fake_data / "train").glob("*.npz"))) // 2)
    import json

    assert json.loads((run / "model.json").read_text())["config"]["epochs"] == 3


def test_a_truncated_checkpoint_is_one_line(fake_data, tmp_path, capsys):
    from scale_render.cli import main

    run = tmp_path / "r"
    train(
        make_config("tiny", {"data": str(fake_data), "out": str(run), "epochs": 2, "batch_size": 2}),
        progress=False,
        stop_after_steps=1,
    )
    checkpoint = run / "checkpoint.safetensors"
    checkpoint.write_bytes(checkpoint.read_bytes()[:100])
    assert main(["train", "--resume", "--out", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("scale-render: error:")]  # (after the loading bar)
    assert len(errors) == 1 and "checkpoint.safetensors: cannot read this checkpoint" in errors[0], err
    assert "Traceback" not in "\n".join(err)
    (run / "config.json").write_text("{ not json")
    assert main(["eval", "--run", str(run), "--data", str(fake_data)]) == 2
    assert "not valid JSON" in capsys.readouterr().err


def test_resume_refuses_a_nested_setting_that_contradicts_the_run(fake_data, tmp_path, capsys):
    from scale_render.cli import main

    run = tmp_path / "r"
    train(
        make_config("tiny", {"data": str(fake_data), "out": str(run), "epochs": 2, "batch_size": 2}),
        progress=False,
        stop_after_steps=1,
    )
    assert main(["train", "--resume", "--out", str(run), "--color", "texture"]) == 2
    assert "model is" in capsys.readouterr().err


def test_training_on_points_spread_by_area_lowers_the_chamfer_distance(fake_data, tmp_path):
    from scale_render.evaluate import evaluate_run

    overrides = {"data": str(fake_data), "epochs": 12, "batch_size": 2, "lr": 3e-3, "normal_color_from": 6}
    config = make_config("tiny", {**overrides, "out": str(tmp_path / "run"), "area_density": True})
    train(config, progress=False)
    rows = CSVLog(tmp_path / "run" / "log.csv").rows()
    first = sum(float(r["chamfer"]) for r in rows[:4]) / 4
    last = sum(float(r["chamfer"]) for r in rows[-4:]) / 4
    assert last < 0.5 * first, (first, last)
    patch = evaluate_run(tmp_path / "run", fake_data, "test", seeds=1, progress=False)
    area = evaluate_run(tmp_path / "run", fake_data, "test", seeds=1, progress=False, adaptive=True)
    assert patch["density"] == "patch" and area["density"] == "area"
    assert area["points_per_frame"] == patch["points_per_frame"]
    assert area["chamfer_l2_1e4"] != patch["chamfer_l2_1e4"]  # the same points, spread otherwise
    from scale_render.cli import main

    result = tmp_path / "area.json"
    command = ["eval", "--run", str(tmp_path / "run"), "--data", str(fake_data), "--seeds", "1", "--adaptive"]
    assert main([*command, "--json", str(result)]) == 0
    assert json.loads(result.read_text())["chamfer_l2_1e4"] == pytest.approx(area["chamfer_l2_1e4"])


def test_area_pairs_spread_the_points_by_area_and_leave_the_training_state_alone(fake_data, tmp_path):
    from scale_render.infer import adaptive_counts, area_pairs, grid_patch_areas
    from scale_render.model.decoder import patch_grid
    from scale_render.train import load_split

    config = make_config("tiny", {"data": str(fake_data), "out": str(tmp_path / "run"), "epochs": 1, "batch_size": 2})
    train(config, progress=False)
    run = load_scale_run(tmp_path / "run")
    model = run.model.train()
    frames = load_split(fake_data, "train", run.body, run.layout, run.config.model.frame_mode, 512, 0, progress=False)
    inputs = frames.batch(torch.arange(2))[0]
    before = {k: v.clone() for k, v in model.state_dict().items()}
    total = 4 * model.num_patches
    index, positions = area_pairs(model, inputs, total, seed=3)
    assert model.training
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())  # BatchNorm's statistics too
    counts = torch.bincount(index, minlength=model.num_patches)
    assert int(counts.sum()) == total and int(counts.min()) >= 1 and positions.shape == (total, 2)
    model.eval()
    with torch.no_grad():
        areas = grid_patch_areas(model(inputs, patch_grid(16)).points).mean(0)
    assert torch.equal(counts, adaptive_counts(areas, total))  # the batch's mean areas, in eval mode
    again = area_pairs(model, inputs, total, seed=3)
    assert torch.equal(again[0], index) and torch.equal(again[1], positions)
