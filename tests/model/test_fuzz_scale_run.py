"""A SCALE run folder with a mutated config.json: loading gives the model or one UserError
(a line naming what is wrong), never another exception (the renderer's twin:
tests/smplpix/test_fuzz_run_folder.py)."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from scale_render.scale_run import load_scale_run
from smplpix.errors import UserError
from tests.smplpix.test_fuzz_run_folder import JSON_VALUES

SHIPPED = Path(__file__).resolve().parents[2] / "scale_render" / "assets" / "models" / "shortlong"
MODEL_FIELDS = [
    "uv_res",
    "patch_points",
    "unet_width",
    "feature_dim",
    "mlp_width",
    "encoder",
    "color",
    "color_texels",
    "color_octaves",
    "frame_mode",
    "decoder_norm",
    "outfits",
    "code_dim",
    "vert_offset",
]


def load_or_refuse(run: Path, body) -> None:
    try:
        scale_run = load_scale_run(run, body=body)
    except UserError as err:
        assert "\n" not in str(err).strip()
        return
    assert scale_run.config.model.patch_points >= 1 and scale_run.patch_points >= 1


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(field=st.sampled_from(MODEL_FIELDS), value=st.integers(-4, 8) | st.integers(-4, 300) | JSON_VALUES)
@example(field="feature_dim", value=-3)  # reached torch before ScaleModelConfig checked sizes
@example(field="patch_points", value=0)  # loaded a model of no points
def test_a_mutated_model_config_is_loaded_or_refused_in_one_line(anny_body, field, value):
    with tempfile.TemporaryDirectory() as folder:
        run = Path(folder) / "r"
        shutil.copytree(SHIPPED, run)
        config = json.loads((run / "config.json").read_text())
        config["model"][field] = value
        (run / "config.json").write_text(json.dumps(config))
        load_or_refuse(run, anny_body)
