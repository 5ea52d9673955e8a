"""The command line: real output on good input, one clear line and exit 2 on a user's mistake."""

import subprocess
import sys

import pytest

from scale_render.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "scale_render", *args], capture_output=True, text=True, timeout=300)


def test_body_info_prints_k(anny_body, capsys):
    assert main(["body-info", "--uv-res", "32"]) == 0
    out = capsys.readouterr().out
    assert "K             615 valid pixels" in out


def test_motion_info_prints_the_true_frame_count_and_fps(cmu_clips):
    result = run_cli("motion-info", str(cmu_clips["131_01"]))
    assert result.returncode == 0, result.stderr
    assert "994" in result.stdout and "120" in result.stdout


@pytest.mark.parametrize("content", [b"HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0", b"\x00\x01garbage"])
def test_a_corrupt_motion_file_gives_one_line_and_exit_2(tmp_path, content):
    path = tmp_path / "broken.bvh"
    path.write_bytes(content)
    result = run_cli("motion-info", str(path))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "broken.bvh" in lines[0] and "Traceback" not in result.stderr


def test_bad_phenotype_and_missing_smpl_file_are_user_errors(capsys):
    assert main(["body-info", "--phenotype", "height=2"]) == 2
    assert "--phenotype" in capsys.readouterr().err
    assert main(["body-info", "--body", "smpl", "--smpl-model", "/nonexistent/SMPL.pkl"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "SMPL.pkl" in err[0]


def test_a_value_holding_a_newline_is_quoted_on_one_line(capsys):
    assert main(["body-info", "--phenotype", "height\nweight"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--phenotype" in err[0] and "height\\nweight" in err[0]


def test_preview_writes_a_contact_sheet(anny_body, cmu_clips, tmp_path):
    out = tmp_path / "sheet.png"
    assert main(["preview", "--motion", str(cmu_clips["02_04"]), "--out", str(out), "--frames", "4"]) == 0
    from PIL import Image

    image = Image.open(out)
    assert image.size[0] == 4 * 240
    assert not list(tmp_path.glob(".*.tmp"))


def test_help_and_motion_info_do_not_import_torch(tmp_path):
    """The parser, every sub-command's --help and motion-info stay light: torch loads only for real work."""
    import subprocess
    import sys

    import numpy as np

    from tests.clips import clip_path

    npz = tmp_path / "amass.npz"
    rng = np.random.default_rng(0)
    np.savez(npz, poses=0.3 * rng.standard_normal((40, 156)), trans=np.zeros((40, 3)), mocap_framerate=np.array(60.0))
    code = (
        "import sys, contextlib, io\n"
        "from scale_render.cli import main\n"
        "for argv in (['--help'], ['train', '--help'], ['render', '--help'], ['view', '--help']):\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        assert main(argv) == 0, argv\n"
        "assert 'torch' not in sys.modules, 'the CLI imported torch for --help'\n"
        f"for clip in ({str(clip_path('02_04.bvh'))!r}, {str(npz)!r}):\n"
        "    with contextlib.redirect_stdout(io.StringIO()):\n"
        "        assert main(['motion-info', clip, '--fps', '30']) == 0\n"
        "assert 'torch' not in sys.modules, 'motion-info imported torch'\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
