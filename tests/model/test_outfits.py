"""One SCALE model for several outfits: codes learnt from mixed batches, blends, fitting a new
outfit with the network frozen, choosing outfits on the command line, and the shipped
single-outfit models untouched."""

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from scale_render.cli import main
from scale_render.config import config_from_dict, make_config
from scale_render.evaluate import frame_metrics
from scale_render.outfit_choice import outfit_weights, parse_outfit_choice
from scale_render.scale_run import build_model, load_scale_run
from scale_render.train import load_split, train
from smplpix.runs import CSVLog
from tests.model.fake_data import write_fake_dataset

# two garments on the same poses (one seed): a tight red one and a loose blue one
TIGHT = {"outfit": "tight", "inflate": 0.01, "color": (0.9, 0.15, 0.1)}
LOOSE = {"outfit": "loose", "inflate": 0.07, "color": (0.1, 0.3, 0.9)}
SNUG = {"outfit": "snug", "inflate": 0.02, "color": (0.2, 0.8, 0.2)}  # fitted later, off the others' mean
SMALL = {"num_sequences": 3, "frames": 2, "points": 2000}


@pytest.fixture(scope="module")
def outfit_data(anny_body, tmp_path_factory):
    root = tmp_path_factory.mktemp("outfits")
    return {
        spec["outfit"]: write_fake_dataset(root / spec["outfit"], anny_body, **SMALL, **spec)
        for spec in (TIGHT, LOOSE, SNUG)
    }


@pytest.fixture(scope="module")
def two_outfit_run(outfit_data, tmp_path_factory):
    """``train --data tight loose`` end to end: a tiny model with a vector code and a texture per outfit."""
    root = tmp_path_factory.mktemp("two_outfit_run")
    settings = root / "settings.json"
    settings.write_text(json.dumps({"normal_color_from": 0, "model": {"color": "texture"}}))
    run = root / "run"
    argv = ["train", "--data", str(outfit_data["tight"]), str(outfit_data["loose"]), "--out", str(run)]
    argv += [
        "--preset",
        "tiny",
        "--config",
        str(settings),
        "--epochs",
        "30",
        "--batch-size",
        "2",
        "--lr",
        "3e-3",
        "--threads",
        "1",
    ]
    assert main(argv) == 0
    return run


def decode_frame(run, frames, index: int, weights: list[float]):
    """The eval-mode output of frame ``index`` of ``frames`` in the outfit blend ``weights``: B×P×3 fields."""
    inputs = frames.batch(torch.tensor([index]))[0]
    inputs.outfit_weights = torch.tensor([weights])
    with torch.no_grad():
        return run.model(inputs).flat()


def test_train_on_two_datasets_makes_a_two_outfit_run(two_outfit_run, outfit_data):
    run = load_scale_run(two_outfit_run)
    assert run.outfits == ["tight", "loose"] and run.config.data == [str(outfit_data[n]) for n in run.outfits]
    from scale_render.data.packed import list_samples

    frames = sum(len(list_samples(outfit_data[name], "train")) for name in run.outfits)
    assert len(CSVLog(two_outfit_run / "log.csv").rows()) == 30 * (frames // 2)  # both outfits' frames, batches of 2
    keys = set(load_file(str(two_outfit_run / "model.safetensors")))
    assert {"model.outfit_codes.codes.0", "model.outfit_codes.codes.1", "model.outfit_codes.project.weight"} <= keys
    assert {"model.color.textures.0.logits", "model.color.textures.1.logits"} <= keys
    # eval decodes a dataset in its own outfit (meta.json), or the one asked for
    from scale_render.errors import InputError
    from scale_render.evaluate import evaluate_run

    assert evaluate_run(two_outfit_run, outfit_data["loose"], seeds=1, progress=False)["outfit_weights"] == [0, 1]
    blend = evaluate_run(two_outfit_run, outfit_data["snug"], seeds=1, progress=False, outfit="tight:1,loose:3")
    assert blend["outfit_weights"] == [0.25, 0.75]
    with pytest.raises(InputError, match="'snug' .* not among the model's outfits"):
        evaluate_run(two_outfit_run, outfit_data["snug"], seeds=1, progress=False)


def test_each_outfit_is_decoded_closer_to_its_own_garment(two_outfit_run, outfit_data):
    run = load_scale_run(two_outfit_run)
    truth = {name: load_split(outfit_data[name], "train", run.body, run.layout, gt_points=2000) for name in run.outfits}
    # the same pose in both sets (one seed): frame 0 of each
    assert torch.equal(truth["tight"].body_points[0], truth["loose"].body_points[0])
    outputs = {name: decode_frame(run, truth["tight"], 0, w) for name, w in (("tight", [1, 0]), ("loose", [0, 1]))}

    def errors(name, of):
        out, gt = outputs[name], truth[of]
        return frame_metrics(
            out.points[0], out.normals[0], out.colors[0], gt.gt_points[0], gt.gt_normals[0], gt.gt_colors[0]
        )

    for own, other in (("tight", "loose"), ("loose", "tight")):
        mine, theirs = errors(own, own), errors(own, other)
        assert mine["chamfer_l2"] < 0.7 * theirs["chamfer_l2"], (own, mine, theirs)
        assert mine["color_l1"] < 0.05 < 0.4 < theirs["color_l1"], (own, mine, theirs)
    colour_gap = (outputs["tight"].colors - outputs["loose"].colors).abs().mean()
    assert colour_gap > 0.4, colour_gap
    assert (outputs["tight"].points - outputs["loose"].points).norm(dim=-1).mean() > 0.01


def test_a_blend_at_weight_one_is_the_pure_outfit_and_halfway_lies_between(two_outfit_run, outfit_data):
    run = load_scale_run(two_outfit_run)
    frames = load_split(outfit_data["tight"], "train", run.body, run.layout, gt_points=500)
    tight, loose = decode_frame(run, frames, 1, [1, 0]), decode_frame(run, frames, 1, [0, 1])
    default = decode_frame(run, frames, 1, [1, 0])
    inputs = frames.batch(torch.tensor([1]))[0]  # no weights: outfit 0
    with torch.no_grad():
        unweighted = run.model(inputs).flat()
    for pure, blend in ((tight, default), (tight, unweighted)):
        assert torch.equal(pure.points, blend.points) and torch.equal(pure.colors, blend.colors)
    parsed = outfit_weights("loose:1,tight:0", run.outfits)
    assert parsed == [0.0, 1.0] and torch.equal(decode_frame(run, frames, 1, parsed).points, loose.points)
    half = decode_frame(run, frames, 1, outfit_weights("tight:0.5,loose:0.5", run.outfits))
    # colours blend linearly; the garment's offset from the body lies between the two outfits'
    assert torch.allclose(half.colors, (tight.colors + loose.colors) / 2, atol=1e-6)
    body = inputs.body_points[0]

    def offset(out):
        return torch.cdist(out.points[0], body).min(dim=1).values.mean()

    assert offset(tight) + 0.003 < offset(half) < offset(loose) - 0.003, (offset(tight), offset(half), offset(loose))


def test_eval_mode_inference_keeps_the_folded_decoder_path(anny_body):
    """The outfit code is added to z_k: the decoder (and its C kernel) sees the usual input."""
    for kind in ("vector", "uvmap"):
        config = make_config("tiny", {"model": {"outfits": ["a", "b"], "outfit_code": kind, "color": "texture"}})
        model, layout = build_model(config, anny_body)
        model.eval()
        from scale_render.model.scale import body_inputs

        posed = anny_body.pose(
            0.2 * torch.randn(2, 24, 3, generator=torch.Generator().manual_seed(0)), torch.zeros(2, 3)
        )
        inputs = body_inputs(posed.vertices, anny_body.faces, layout, posed.root_rotation, posed.root_position)
        inputs.outfit_weights = torch.tensor([[1.0, 0.0], [0.3, 0.7]])
        assert not hasattr(model.decoder, "_folded_cache")
        with torch.no_grad():
            folded = model(inputs)
        assert hasattr(model.decoder, "_folded_cache")  # built by the folded (kernel) path only
        plain = model(inputs)  # with gradients: the layer-by-layer path
        assert torch.allclose(folded.points, plain.points, atol=1e-4), kind
        assert model.outfit_codes.codes[0].shape == ((16,) if kind == "vector" else (model.num_patches, 4))


def fit_start(run_folder, config, body):
    """The model a fit starts from: the run's network and outfits, the new one at their mean."""
    from smplpix.runs import init_weights

    model, layout = build_model(config, body)
    init_weights(model, run_folder)
    model.start_outfit_as_mean(len(config.model.outfits) - 1)
    return model.eval(), layout


def test_fit_outfit_fits_only_the_new_outfit(two_outfit_run, outfit_data, anny_body, tmp_path):
    from scale_render.evaluate import evaluate_model

    fitted = tmp_path / "fitted"
    argv = ["fit-outfit", "--run", str(two_outfit_run), "--data", str(outfit_data["snug"]), "--name", "snug"]
    assert main([*argv, "--out", str(fitted), "--epochs", "8", "--eval-data", str(outfit_data["snug"])]) == 0
    assert len(CSVLog(fitted / "eval_log.csv").rows()) >= 2  # the held-out curve, in the new outfit's code
    run = load_scale_run(fitted)
    assert run.outfits == ["tight", "loose", "snug"] and run.config.fit_outfit == "snug"
    # the new outfit's errors on its frames fall from where the fit started (the others' mean)
    start, layout = fit_start(two_outfit_run, run.config, anny_body)
    frames = load_split(outfit_data["snug"], "train", anny_body, layout, gt_points=2000, outfit_weights=[0, 0, 1])
    before = evaluate_model(start, frames, seeds=1, progress=False)
    after = evaluate_model(run.model, frames, seeds=1, progress=False)
    assert after["color_l1"] < 0.5 * before["color_l1"], (before, after)
    assert after["chamfer_l2_1e4"] < 0.95 * before["chamfer_l2_1e4"], (before, after)
    weights_before = load_file(str(two_outfit_run / "model.safetensors"))
    weights_after = load_file(str(fitted / "model.safetensors"))
    new = {"model.outfit_codes.codes.2", "model.color.textures.2.logits"}
    assert set(weights_after) == set(weights_before) | new
    for key, value in weights_before.items():  # the network, its BatchNorm statistics, the other outfits: bit for bit
        assert torch.equal(weights_after[key], value), key
    # an interrupted fit resumes to the same weights
    again = tmp_path / "again"
    config = config_from_dict({**json.loads((fitted / "config.json").read_text()), "out": str(again)})
    train(config, progress=False, stop_after_steps=5)
    assert main(["fit-outfit", "--out", str(again), "--resume"]) == 0
    resumed = load_file(str(again / "model.safetensors"))
    for key, value in weights_after.items():
        assert torch.allclose(resumed[key], value, atol=1e-6), key


def test_an_old_single_outfit_run_loads_and_decodes_unchanged():
    """A shipped model (config.json with ``data`` a string, no outfit keys) keeps its state dict,
    and decodes exactly as the path before outfit codes existed: the decoder on z_k alone."""
    from scale_render.model.decoder import grid_pairs
    from scale_render.model.scale import body_inputs

    run = load_scale_run("blazerlong")
    # (its data: one set, or more since a stretch added frames of other motions)
    assert run.outfits == [] and isinstance(run.config.data, list) and run.config.data
    assert all(isinstance(d, str) for d in run.config.data)
    assert set(run.model.state_dict()) == {
        k[len("model.") :] for k in load_file(str(run.path / "model.safetensors")) if k.startswith("model.")
    }
    assert run.model.outfit_codes is None and run.with_outfit("blazerlong").outfit_weights is None
    generator = torch.Generator().manual_seed(0)
    poses = 0.2 * torch.randn(1, 24, 3, generator=generator)
    posed = run.body.pose(poses, torch.tensor([[0.0, 0.0, 0.9]]))
    inputs = body_inputs(posed.vertices, run.body.faces, run.layout, posed.root_rotation, posed.root_position)
    model = run.model
    patch_index, positions = grid_pairs(model.num_patches, model.grid)
    with torch.no_grad():
        now = model.decode_points(inputs, patch_index, positions)
        before = model.decoder(model.encode(inputs), model.pixel_uv, patch_index, positions)
    assert torch.equal(now.residuals, before["residuals"])


def test_a_run_saved_before_outfits_resumes_with_its_data_as_a_string(outfit_data, tmp_path):
    data = str(outfit_data["tight"])
    run = tmp_path / "old"
    train(
        make_config("tiny", {"data": data, "out": str(run), "epochs": 1, "threads": 1}),
        progress=False,
        stop_after_steps=1,
    )
    saved = json.loads((run / "config.json").read_text())
    assert saved["data"] == [data] and saved["model"]["outfits"] == []
    (run / "config.json").write_text(json.dumps({**saved, "data": data}))  # as older runs wrote it
    assert main(["train", "--resume", "--out", str(run), "--data", data]) == 0
    assert load_scale_run(run).config.data == [data] and load_scale_run(run).outfits == []


def test_two_captures_of_one_outfit_train_one_single_outfit_model_on_both(anny_body, outfit_data, tmp_path):
    more = write_fake_dataset(tmp_path / "tight_more", anny_body, **{**SMALL, "seed": 1}, **TIGHT)  # other poses
    steps = {}
    for name, datas in {"one": [outfit_data["tight"]], "both": [outfit_data["tight"], more]}.items():
        config = make_config(
            "tiny", {"data": [str(d) for d in datas], "out": str(tmp_path / name), "epochs": 1, "batch_size": 2}
        )
        train(config, progress=False)
        steps[name] = len(CSVLog(tmp_path / name / "log.csv").rows())
        assert load_scale_run(tmp_path / name).outfits == []  # no codes: one outfit
    assert steps["both"] == 2 * steps["one"] > 0  # an epoch visits the frames of both


def test_outfit_choices_parse_and_normalise():
    assert parse_outfit_choice("blazerlong") == {"blazerlong": 1.0}
    assert parse_outfit_choice("a:1, b:3") == {"a": 0.25, "b": 0.75}
    assert outfit_weights("b:2", ["a", "b", "c"]) == [0.0, 1.0, 0.0]


def bad_outfit_calls(run, data, tmp) -> dict[str, tuple[list[str], str]]:
    from tests.test_cli_errors import CLIP

    render = ["render", "--motion", CLIP, "--out", str(tmp / "r.mp4"), "--mode", "points", "--frames", "0:1"]
    return {
        "unknown outfit": ([*render, "--scale-run", str(run), "--outfit", "tuxedo"], "one of tight, loose"),
        "negative weight": ([*render, "--scale-run", str(run), "--outfit", "tight:-1,loose:2"], "≥ 0"),
        "no weight": ([*render, "--scale-run", str(run), "--outfit", "tight,loose"], "NAME:WEIGHT"),
        "weights sum to 0": ([*render, "--scale-run", str(run), "--outfit", "tight:0,loose:0"], "sum to 0"),
        "blend, no run": ([*render, "--outfit", "tight:0.5,loose:0.5"], "no shipped model holds"),
        "blend, single run": ([*render, "--scale-run", "blazerlong", "--outfit", "a:0.5,b:0.5"], "single-outfit"),
        "one set twice": (
            ["train", "--data", str(data["tight"]), str(data["tight"]), "--out", str(tmp / "t"), "--preset", "tiny"],
            "given twice",
        ),
        "fit a single-outfit run": (
            ["fit-outfit", "--run", "blazerlong", "--data", str(data["snug"]), "--name", "m", "--out", str(tmp / "f")],
            "single-outfit",
        ),
        "fit an existing name": (
            ["fit-outfit", "--run", str(run), "--data", str(data["snug"]), "--name", "loose", "--out", str(tmp / "g")],
            "already an outfit",
        ),
    }


@pytest.mark.parametrize("name", list(bad_outfit_calls("run", {"tight": "a", "snug": "b"}, Path("/tmp"))))
def test_bad_outfit_choices_are_one_line(name, two_outfit_run, outfit_data, tmp_path, capsys):
    argv, expected = bad_outfit_calls(two_outfit_run, outfit_data, tmp_path)[name]
    assert main(argv) == 2, name
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scale-render: error: ") and expected in err[0], err
    flag = {"one set twice": "--data", "fit a single-outfit run": "--run", "fit an existing name": "--name"}
    assert flag.get(name, "--outfit") in err[0], err


def test_render_dresses_in_a_blend_of_a_multi_outfit_run(two_outfit_run, tmp_path):
    from tests.test_cli_errors import CLIP

    base = ["render", "--motion", CLIP, "--mode", "points", "--frames", "0:1", "--size", "64", "--raster", "cpu"]
    base += ["--scale-run", str(two_outfit_run), "--camera", "fixed"]
    for outfit in ("loose", "tight:0.5,loose:0.5"):
        assert main([*base, "--out", str(tmp_path / f"{outfit}.mp4"), "--outfit", outfit]) == 0
        assert (tmp_path / f"{outfit}.mp4").stat().st_size > 0
    from scale_render.render import load_render_scale_run

    assert load_render_scale_run("tight:0.5,loose:0.5", str(two_outfit_run)).outfit_weights == [0.5, 0.5]
    assert load_render_scale_run(None, str(two_outfit_run)).outfit_weights is None  # the first outfit


def test_renderer_pairs_dress_each_dataset_in_its_own_outfit(two_outfit_run, outfit_data, tmp_path):
    import json
    import shutil

    from scale_render.errors import InputError
    from scale_render.neural import PairConfig, PairMaker
    from smplpix.raster_select import CPURasteriser

    config = PairConfig(scale_runs=[str(two_outfit_run)] * 2, datas=[str(outfit_data[n]) for n in ("tight", "loose")])
    makers = {
        n: PairMaker(config, str(two_outfit_run), CPURasteriser(), data=outfit_data[n]) for n in ("tight", "loose")
    }
    assert makers["tight"].scale_run.outfit_weights == [1.0, 0.0]
    assert makers["loose"].scale_run.outfit_weights == [0.0, 1.0]
    stranger = tmp_path / "stranger"
    shutil.copytree(outfit_data["tight"], stranger)
    meta = json.loads((stranger / "meta.json").read_text())
    (stranger / "meta.json").write_text(json.dumps({**meta, "outfit": "skirt"}))
    with pytest.raises(InputError, match="outfit 'skirt' is not one of"):
        PairMaker(config, str(two_outfit_run), CPURasteriser(), data=stranger)


def test_an_outfit_or_blend_without_a_run_picks_the_shipped_model_that_dresses_in_it(tmp_path, monkeypatch):
    import scale_render.assets as assets
    from scale_render.errors import InputError
    from scale_render.outfit_choice import check_outfit_flag

    for name in ("jacket", "renderer"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "model.safetensors").write_bytes(b"")
    multi = tmp_path / assets.MULTI_OUTFIT
    multi.mkdir()
    (multi / "model.safetensors").write_bytes(b"")
    (multi / "config.json").write_text(json.dumps({"model": {"outfits": ["jacket", "skirt", "dress"]}}))
    monkeypatch.setattr(assets, "MODELS", tmp_path)

    assert assets.shipped_outfits() == ["jacket"] and assets.shipped_multi_outfits() == ["jacket", "skirt", "dress"]
    pick = assets.shipped_model_for
    assert pick({"jacket": 1.0}) == tmp_path / "jacket"  # its own model first
    assert pick({"skirt": 1.0}) == multi and pick({"jacket": 0.5, "dress": 0.5}) == multi
    assert pick({"tuxedo": 1.0}) is None and pick({"jacket": 0.5, "tuxedo": 0.5}) is None
    assert assets.shipped_scale_model(assets.MULTI_OUTFIT) == multi and assets.shipped_scale_model("skirt") is None
    check_outfit_flag("skirt:1,dress:3", None)
    with pytest.raises(InputError, match="blends of jacket, skirt, dress"):
        check_outfit_flag("skirt:1,tuxedo:3", None)

    (multi / "model.safetensors").unlink()  # without a multi-outfit model, only single models
    assert pick({"skirt": 1.0}) is None and assets.shipped_scale_model(assets.MULTI_OUTFIT) is None


def test_every_outfit_of_the_shipped_multi_outfit_model_renders_and_blends(tmp_path):
    from scale_render.assets import MODELS, MULTI_OUTFIT, shipped_multi_outfits
    from scale_render.render import load_render_scale_run
    from tests.test_cli_errors import CLIP

    outfits = shipped_multi_outfits()
    assert len(outfits) >= 2, "no multi-outfit model is shipped"
    base = ["render", "--motion", CLIP, "--mode", "points", "--frames", "0:1", "--size", "64", "--raster", "cpu"]
    half = f"{outfits[0]}:0.5,{outfits[1]}:0.5"
    for choice in (*outfits, half):
        out = tmp_path / f"{choice.replace(':', '_')}.mp4"
        assert main([*base, "--scale-run", MULTI_OUTFIT, "--outfit", choice, "--out", str(out)]) == 0
        assert out.stat().st_size > 0
    # without --scale-run a blend is the shipped multi-outfit model's
    assert main([*base, "--outfit", half, "--out", str(tmp_path / "blend.mp4")]) == 0
    run = load_render_scale_run(half, None)
    assert run.path == MODELS / MULTI_OUTFIT and run.outfit_weights == [0.5, 0.5] + [0.0] * (len(outfits) - 2)
