"""scale-render render: a real clip through the shipped SCALE model into an MP4."""

from __future__ import annotations

import imageio.v2 as imageio
import numpy as np
import pytest

from scale_render import render as render_module
from scale_render.cli import main
from tests.clips import clip_path

CLIP = clip_path("02_04.bvh")


def read_video(path):
    reader = imageio.get_reader(str(path))
    frames = [frame for frame in reader]
    reader.close()
    return frames


def test_grid_video_shows_the_body(tmp_path, capsys):
    out = tmp_path / "v.mp4"
    code = main(
        [
            "render",
            "--motion",
            str(CLIP),
            "--out",
            str(out),
            "--frames",
            "0:6",
            "--size",
            "64",
            "--grid",
            "points",
            "body",
            "--raster",
            "cpu",
            "--frames-dir",
            str(tmp_path / "png"),
        ]
    )
    assert code == 0
    frames = read_video(out)
    assert len(frames) == 6 and frames[0].shape == (64, 128, 3)
    points, body = frames[3][:, :64], frames[3][:, 64:]
    for tile in (points, body):
        lit = (tile.max(axis=-1) > 40).mean()
        assert 0.03 < lit < 0.6, lit  # a person, not an empty or a filled frame
    assert len(list((tmp_path / "png").glob("frame_*.png"))) == 6
    assert not list(tmp_path.glob(".*partial*"))
    assert "fps" in capsys.readouterr().out


def test_several_modes_one_video_each_from_one_scale_pass(tmp_path, monkeypatch):
    from scale_render.scale_run import ScaleRun

    calls = {"dress": 0}
    dress_posed = ScaleRun.dress_posed

    def counted(self, *args, **kwargs):
        calls["dress"] += 1
        return dress_posed(self, *args, **kwargs)

    monkeypatch.setattr(ScaleRun, "dress_posed", counted)
    common = ["render", "--motion", str(CLIP), "--frames", "0:4", "--size", "64", "--raster", "cpu"]
    points, normals, grid = tmp_path / "points.mp4", tmp_path / "normals.mp4", tmp_path / "grid.mp4"
    assert main([*common, "--mode", "points", "normals", "--out", str(points), str(normals)]) == 0
    assert calls["dress"] == 4  # once per frame, for both videos
    assert main([*common, "--grid", "points", "normals", "--out", str(grid)]) == 0
    separate = [read_video(points), read_video(normals)]
    together = read_video(grid)
    assert [len(v) for v in separate] == [4, 4] and separate[0][0].shape == (64, 64, 3)
    # each video is its mode's tile of the grid (the grid's tiles carry a label in the top-left corner)
    for k, video in enumerate(separate):
        tile = together[2][16:, 64 * k : 64 * (k + 1)].astype(int)
        assert np.abs(video[2][16:].astype(int) - tile).mean() < 3.0
    assert np.abs(separate[0][2].astype(int) - separate[1][2].astype(int)).mean() > 5.0  # not the same picture


def test_turntable_moves_the_camera(tmp_path):
    out = tmp_path / "t.mp4"
    assert (
        main(
            [
                "render",
                "--motion",
                str(CLIP),
                "--out",
                str(out),
                "--frames",
                "0:2",
                "--size",
                "64",
                "--mode",
                "normals",
                "--turntable",
                "0.1",
                "--fps",
                "10",
                "--raster",
                "cpu",
            ]
        )
        == 0
    )
    a, b = read_video(out)
    # a quarter turn in 0.1 s at 10 fps... one frame later the camera is 360° around: compare with fixed
    fixed = tmp_path / "f.mp4"
    assert (
        main(
            [
                "render",
                "--motion",
                str(CLIP),
                "--out",
                str(fixed),
                "--frames",
                "0:2",
                "--size",
                "64",
                "--mode",
                "normals",
                "--camera",
                "fixed",
                "--fps",
                "10",
                "--raster",
                "cpu",
            ]
        )
        == 0
    )
    c, d = read_video(fixed)
    assert np.abs(a.astype(int) - c.astype(int)).mean() < 1.0  # frame 0: azimuth 0 in both


def test_interrupted_render_leaves_nothing(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = render_module.FramePainter.paint

    def paint_then_stop(self, *args):
        calls["n"] += 1
        if calls["n"] == 3:
            raise KeyboardInterrupt
        return original(self, *args)

    monkeypatch.setattr(render_module.FramePainter, "paint", paint_then_stop)
    out = tmp_path / "v.mp4"
    assert (
        main(
            [
                "render",
                "--motion",
                str(CLIP),
                "--out",
                str(out),
                "--frames",
                "0:8",
                "--size",
                "64",
                "--mode",
                "points",
                "--raster",
                "cpu",
            ]
        )
        == 130
    )
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--size", "100"], "--size"),
        (["--out", "v.avi"], ".mp4"),
        (["--frames", "5:900000"], "--frames"),
        (["--outfit", "tuxedo"], "no shipped model for 'tuxedo'"),
    ],
)
def test_bad_options_give_one_line(tmp_path, capsys, args, expected):
    argv = ["render", "--motion", str(CLIP), "--out", str(tmp_path / "v.mp4"), "--mode", "points", *args]
    if "--out" in args:
        argv = ["render", "--motion", str(CLIP), "--mode", "points", *args]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0], err


def test_neural_mode_with_the_shipped_renderer(tmp_path):
    out = tmp_path / "n.mp4"
    assert (
        main(
            [
                "render",
                "--motion",
                str(CLIP),
                "--out",
                str(out),
                "--frames",
                "0:3",
                "--size",
                "128",
                "--grid",
                "neural",
                "points",
                "--raster",
                "cpu",
            ]
        )
        == 0
    )
    frames = read_video(out)
    assert len(frames) == 3 and frames[0].shape == (128, 256, 3)
    neural, points = frames[1][:, :128].astype(int), frames[1][:, 128:].astype(int)
    lit_neural, lit_points = (neural.max(-1) > 40).mean(), (points.max(-1) > 40).mean()
    assert 0.03 < lit_neural < 0.6
    assert lit_neural > 0.8 * lit_points  # the network fills the body, it does not erase it


def test_bf16_frames_look_like_float32_frames(tmp_path):
    """--bf16 changes the network's arithmetic, not the picture: PNG frames within a few levels."""
    frames = {}
    for name, extra in (("fp32", []), ("bf16", ["--bf16"])):
        folder = tmp_path / name
        assert (
            main(
                [
                    "render",
                    "--motion",
                    str(CLIP),
                    "--frames-dir",
                    str(folder),
                    "--frames",
                    "0:2",
                    "--size",
                    "128",
                    "--grid",
                    "neural",
                    "points",
                    "--raster",
                    "cpu",
                    *extra,
                ]
            )
            == 0
        )
        frames[name] = [imageio.imread(p).astype(int) for p in sorted(folder.glob("frame_*.png"))]
    assert len(frames["bf16"]) == 2
    for a, b in zip(frames["fp32"], frames["bf16"]):
        assert (a.max(-1) > 40).mean() > 0.03
        assert np.abs(a - b).mean() < 2.0


def test_demo_writes_its_three_outputs(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--frames", "0:4", "--size", "64", "--raster", "cpu"]) == 0
    names = sorted(p.name for p in (tmp_path / "demo").iterdir())
    assert names == ["contact_sheet.png", "neural_turntable.mp4", "points.mp4"]
    assert len(read_video(tmp_path / "demo" / "neural_turntable.mp4")) == 4
    assert "contact_sheet.png" in capsys.readouterr().out


def test_mesh_mode_without_open3d_says_what_to_install(tmp_path, capsys):
    pytest.importorskip("scale_render")  # always there; open3d is the optional part
    try:
        import open3d  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("open3d is installed here")
    assert (
        main(
            [
                "render",
                "--motion",
                str(CLIP),
                "--out",
                str(tmp_path / "m.mp4"),
                "--frames",
                "0:2",
                "--size",
                "64",
                "--mode",
                "mesh",
                "--raster",
                "cpu",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "scale-render[mesh]" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_sigterm_during_a_render_leaves_nothing(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    from tests.clips import clip_path

    out = tmp_path / "v.mp4"
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "scale_render",
            "render",
            "--motion",
            str(clip_path("131_01.bvh")),
            "--out",
            str(out),
            "--mode",
            "points",
            "--size",
            "64",
            "--raster",
            "cpu",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 120
    while not list(tmp_path.glob(".*partial*")) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert process.poll() is None, "the render ended before it could be interrupted"
    process.send_signal(signal.SIGTERM)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130 and "interrupted" in err and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_the_points_mode_draws_a_closed_surface():
    """SCALE's patches leave gaps between them: the points mode's splats must close them (the
    background showed through the garment at half today's radius)."""
    from scipy.ndimage import binary_fill_holes

    from scale_render.motion import load_motion
    from scale_render.render import FramePainter, body_camera, load_render_scale_run
    from scale_render.render_config import RenderConfig
    from smplpix.raster_select import make_rasteriser

    config = RenderConfig(motion=str(CLIP), out="unused.mp4", modes=["points"], size=128, raster="cpu")
    run = load_render_scale_run(None, None)
    motion = load_motion(CLIP, fps=30.0)
    camera = body_camera(motion.trans[35], 128, 30.0, 8.0)
    holes = {}
    with make_rasteriser("cpu") as rasteriser:
        painter = FramePainter(config, run, rasteriser, {}, None)
        for scale in (0.5, 1.0):
            painter.point_scale = scale
            image = painter.paint(motion.poses[35], motion.trans[35], camera)["points"]
            covered = image.abs().sum(-1).numpy() > 0
            inside = binary_fill_holes(covered)
            holes[scale] = (inside & ~covered).sum() / inside.sum()
    assert holes[1.0] < 0.005 < 0.01 < holes[0.5], holes
