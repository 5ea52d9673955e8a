"""render-batch: every motion file of a folder, finished ones skipped, ranks of a torchrun job sharing them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import imageio.v2 as imageio

from scale_render.cli import main
from scale_render.motion import load_motion
from scale_render.motion.amass import save_motion
from tests.clips import clip_path

OPTIONS = ["--mode", "points", "--size", "64", "--fps", "10", "--raster", "cpu"]


def short_clips(folder: Path, count: int) -> list[Path]:
    """``count`` 0.4-second pieces of a real clip as project .npz files (plus one broken file)."""
    folder.mkdir()
    motion = load_motion(clip_path("02_04.bvh"), fps=10)
    paths = []
    for i in range(count):
        piece = type(motion)(motion.poses[4 * i : 4 * i + 4], motion.trans[4 * i : 4 * i + 4], motion.fps)
        save_motion(folder / f"piece_{i}.npz", piece)
        paths.append(folder / f"piece_{i}.npz")
    (folder / "notes.txt").write_text("not a motion")
    return paths


def test_batch_renders_each_file_once(tmp_path, capsys):
    clips = short_clips(tmp_path / "motions", 2)
    assert (
        main(["render-batch", "--motions", str(tmp_path / "motions"), "--out", str(tmp_path / "videos"), *OPTIONS]) == 0
    )
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [v.stem for v in videos] == [c.stem for c in clips]
    assert imageio.get_reader(str(videos[0])).count_frames() == 4
    stamp = videos[0].stat().st_mtime_ns
    assert (
        main(["render-batch", "--motions", str(tmp_path / "motions"), "--out", str(tmp_path / "videos"), *OPTIONS]) == 0
    )
    assert videos[0].stat().st_mtime_ns == stamp  # done already: skipped
    out = capsys.readouterr().out
    assert "already done 2" in out and "piece_0.npz  already done" in out


def test_a_video_that_stops_short_is_rendered_again(tmp_path, capsys):
    import shutil

    short_clips(tmp_path / "motions", 2)
    args = ["render-batch", "--motions", str(tmp_path / "motions"), "--out", str(tmp_path / "videos"), *OPTIONS]
    assert main(args) == 0
    # a finished 4-frame video of another clip under this name: an MP4, but not of 8 frames
    (tmp_path / "motions" / "piece_0.npz").unlink()
    motion = load_motion(clip_path("02_04.bvh"), fps=10)
    save_motion(tmp_path / "motions" / "piece_0.npz", type(motion)(motion.poses[:8], motion.trans[:8], motion.fps))
    shutil.copy(tmp_path / "videos" / "piece_1.mp4", tmp_path / "videos" / "piece_0.mp4")
    capsys.readouterr()
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "rendered 1, already done 1" in out
    assert imageio.get_reader(str(tmp_path / "videos" / "piece_0.mp4")).count_frames() == 8


def test_two_torchrun_ranks_share_the_files(tmp_path):
    short_clips(tmp_path / "motions", 3)
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node",
            "2",
            "--master_port",
            "29517",
            "-m",
            "scale_render",
            "render-batch",
            "--motions",
            str(tmp_path / "motions"),
            "--out",
            str(tmp_path / "videos"),
            *OPTIONS,
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert sorted(v.stem for v in (tmp_path / "videos").glob("*.mp4")) == ["piece_0", "piece_1", "piece_2"]
    assert "rank 0 of 2): rendered 2" in result.stdout and "rank 1 of 2): rendered 1" in result.stdout


def test_a_bad_file_does_not_stop_the_batch_and_empty_outputs_are_redone(tmp_path, capsys, monkeypatch):
    import scale_render.render as render

    clips = short_clips(tmp_path / "motions", 3)
    (tmp_path / "videos").mkdir()
    (tmp_path / "videos" / "piece_2.mp4").write_bytes(b"")  # a 0-byte leftover is not a finished video
    real = render.render_motion

    def flaky(config, **kwargs):  # an unexpected failure on the first file only
        if Path(config.motion).name == clips[0].name:
            raise OSError(5, "Input/output error")
        return real(config, **kwargs)

    monkeypatch.setattr(render, "render_motion", flaky)
    assert (
        main(["render-batch", "--motions", str(tmp_path / "motions"), "--out", str(tmp_path / "videos"), *OPTIONS]) == 1
    )
    out = capsys.readouterr().out
    assert "failed piece_0.npz: OSError" in out and "rendered 2" in out
    assert "piece_0.npz  failed        OSError: [Errno 5] Input/output error" in out
    assert render.finished_video(tmp_path / "videos" / "piece_2.mp4")
    assert not (tmp_path / "videos" / "piece_0.mp4").exists()
