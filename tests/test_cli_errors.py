"""Every sub-command, given one bad value, answers with one line on stderr and exit code 2."""

from pathlib import Path

import pytest

from scale_render.cli import main

CLIP = str(Path(__file__).resolve().parents[1] / "scale_render" / "assets" / "motion" / "131_01.bvh")
MISSING = "/nonexistent/nothing.bvh"


def bad_calls(tmp: Path) -> dict[str, list[str]]:
    not_json = tmp / "config.json"
    not_json.write_text("{ not json")
    empty = tmp / "empty"
    empty.mkdir(exist_ok=True)
    return {
        "body-info": ["body-info", "--phenotype", "gender"],
        "motion-info": ["motion-info", MISSING],
        "preview": ["preview", "--motion", MISSING, "--out", str(tmp / "p.png")],
        "synth": ["synth", "--outfit", "skirt", "--motion", MISSING, "--out", str(tmp / "synth")],
        "show-data": ["show-data", str(empty), "--out", str(tmp / "s.png")],
        "prepare": ["prepare", "--scans", str(empty), "--poses", MISSING, "--out", str(tmp / "prep")],
        "train": ["train", "--data", str(empty), "--out", str(tmp / "run"), "--config", str(not_json)],
        "train --init-from": [
            "train",
            "--data",
            str(empty),
            "--out",
            str(tmp / "run2"),
            "--init-from",
            "no_such_outfit",
        ],
        "fit-outfit": [
            "fit-outfit",
            "--run",
            "blazerlong",
            "--data",
            str(empty),
            "--name",
            "new",
            "--out",
            str(tmp / "f"),
        ],
        "fit-outfit, nothing to fit": ["fit-outfit", "--out", str(tmp / "f2")],
        "eval": ["eval", "--run", str(empty), "--data", str(empty)],
        "infer": ["infer", "--run", str(empty), "--motion", CLIP, "--out", str(tmp / "inf")],
        "render": ["render", "--motion", MISSING, "--out", str(tmp / "r.mp4")],
        "render --outfit": ["render", "--motion", CLIP, "--out", str(tmp / "r.mp4"), "--outfit", "no_such_outfit"],
        "render --mode a b, one --out": ["render", "--motion", CLIP, "--mode", "neural", "points", "--out", "a.mp4"],
        "render --mode a b, same --out": [
            "render",
            "--motion",
            CLIP,
            "--mode",
            "neural",
            "points",
            "--out",
            str(tmp / "a.mp4"),
            str(tmp / "a.mp4"),
        ],
        "render --grid, two --out": [
            "render",
            "--motion",
            CLIP,
            "--grid",
            "neural",
            "points",
            "--out",
            str(tmp / "a.mp4"),
            str(tmp / "b.mp4"),
        ],
        "render-batch": ["render-batch", "--motions", str(tmp / "none"), "--out", str(tmp / "batch")],
        "render-batch --mode a b": [
            "render-batch",
            "--motions",
            str(tmp),
            "--out",
            str(tmp / "batch"),
            "--mode",
            "neural",
            "points",
        ],
        "train-renderer": ["train-renderer", "--out", str(tmp / "renderer")],
        "eval-renderer": ["eval-renderer", "--run", str(empty)],
        "bench": ["bench", "scale", "--threads", "-3"],
        "demo": ["demo", "--frames", "ten:twenty", "--out", str(tmp / "demo")],
    }


@pytest.mark.parametrize("name", list(bad_calls(Path("/tmp"))))
def test_one_line_and_exit_2(name, tmp_path, capsys):
    argv = bad_calls(tmp_path)[name]
    assert main(argv) == 2, name
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scale-render: error: "), err


def test_corrupt_shipped_style_models_are_one_line(tmp_path, capsys):
    """A copy of a shipped model with truncated weights, or a config of the wrong types."""
    import shutil

    from scale_render.assets import ASSETS

    clip = CLIP
    broken = tmp_path / "blazerlong"
    shutil.copytree(ASSETS / "models" / "blazerlong", broken)
    weights = broken / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    renderer = tmp_path / "renderer"
    shutil.copytree(ASSETS / "models" / "renderer", renderer)
    (renderer / "config.json").write_text('{"network": {"width": "sixteen"}}')
    for argv in (
        ["render", "--motion", clip, "--out", str(tmp_path / "a.mp4"), "--scale-run", str(broken), "--mode", "points"],
        ["render", "--motion", clip, "--out", str(tmp_path / "b.mp4"), "--renderer-run", str(renderer)],
        ["eval-renderer", "--run", str(renderer)],
    ):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("scale-render: error: "), err


def numeric_flags() -> list[tuple[str, str, object]]:
    """(sub-command, flag, its Number type) for every numeric flag the CLI has."""
    import argparse

    from scale_render.cli import Number, build_parser

    found = []
    for action in build_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                for flag in child._actions:
                    if isinstance(flag.type, Number):
                        found.append((name, flag.option_strings[0] if flag.option_strings else flag.dest, flag.type))
                    else:
                        assert flag.type not in (int, float), (name, flag.dest)  # every number is bounded
    return found


def bad_numbers(kind) -> list[str]:
    values = ["nan", "inf", "-inf", "-1", "1e12" if kind.kind is float else "1000000000000"]
    if kind.low > 0:
        values.append("0")
    return values


@pytest.mark.parametrize(
    "command,flag,value",
    [(c, f, v) for c, f, kind in numeric_flags() for v in bad_numbers(kind)],
    ids=lambda x: str(x),
)
def test_every_numeric_flag_refuses_nan_infinity_and_out_of_range_values(command, flag, value, capsys):
    assert main([command, f"{flag}={value}"]) == 2  # "=": argparse reads a bare -1 as an option
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"scale-render: error: {command}: argument {flag}"), err
    assert "expected" in err[0] and repr(value) in err[0]


def test_the_numeric_table_covers_every_sub_command_that_takes_numbers():
    commands = {c for c, _, _ in numeric_flags()}
    assert {
        "render",
        "render-batch",
        "train",
        "train-renderer",
        "synth",
        "prepare",
        "view",
        "demo",
        "bench",
    } <= commands
    assert len(numeric_flags()) >= 40
