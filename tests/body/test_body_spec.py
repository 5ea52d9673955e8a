"""Datasets and runs record their body; loading a run rebuilds it and refuses another one."""

from __future__ import annotations

import json

import numpy as np
import pytest

from scale_render.body.smpl_body import SMPLBody
from scale_render.body.spec import BODY_FILE, BodySpec, check_same_body
from scale_render.errors import InputError
from tests.body.smpl_fixture import synthetic_smpl_arrays, write_smpl_npz
from tests.body.test_smpl_body import REST_JOINTS


def test_an_anny_spec_names_its_phenotype_and_compares_completed():
    neutral, tall = BodySpec(), BodySpec("anny", phenotype={"height": 0.8})
    assert neutral.describe() == "anny (neutral)" and tall.describe() == "anny (height 0.8)"
    assert neutral.same_body(BodySpec("anny", phenotype={"height": 0.5})) and not neutral.same_body(tall)
    assert BodySpec.from_dict(tall.to_dict(), "meta.json") == tall


def test_a_bad_record_is_one_line_naming_the_field():
    with pytest.raises(InputError, match="meta.json: body.kind: expected anny or smpl, got 'star'"):
        BodySpec.from_dict({"kind": "star"}, "meta.json")
    with pytest.raises(InputError, match="unknown field"):
        BodySpec.from_dict({"kind": "anny", "betas": [0]}, "meta.json")


def test_an_smpl_spec_holds_the_file_by_hash_and_refuses_another_file(tmp_path):
    path = write_smpl_npz(tmp_path / "m.npz", synthetic_smpl_arrays(REST_JOINTS))
    spec = BodySpec.of(SMPLBody(path))
    assert spec.kind == "smpl" and len(spec.smpl_sha256) == 64
    assert isinstance(spec.load("run"), SMPLBody)
    write_smpl_npz(path, synthetic_smpl_arrays(REST_JOINTS + np.array([0.0, 0.01, 0.0])))
    with pytest.raises(InputError, match="SHA-256 differs"):
        spec.load("run")
    with pytest.raises(InputError, match="made with the body smpl"):
        check_same_body(spec, SMPLBody(path), "run")


def test_an_smpl_layout_body_goes_through_train_and_render(tmp_path, cmu_clips):
    """The body is not hard-wired: a small generated SMPL-layout body, its dataset, a tiny run,
    then a rendered clip, each step taking the body from the record of the one before."""
    from scale_render.config import make_config
    from scale_render.scale_run import load_scale_run
    from scale_render.train import train
    from tests.model.fake_data import write_fake_dataset

    smpl_path = write_smpl_npz(tmp_path / "m.npz", synthetic_smpl_arrays(REST_JOINTS))
    smpl = SMPLBody(smpl_path)
    data = write_fake_dataset(tmp_path / "data", smpl, num_sequences=3, frames=2, points=500)
    train(
        make_config("tiny", {"data": str(data), "out": str(tmp_path / "run"), "epochs": 1, "batch_size": 2}),
        progress=False,
    )
    recorded = json.loads((tmp_path / "run" / BODY_FILE).read_text())
    assert recorded["kind"] == "smpl" and recorded["smpl_model"] == str(smpl_path)
    run = load_scale_run(tmp_path / "run")  # the body is rebuilt from the record, not assumed
    assert isinstance(run.body, SMPLBody) and run.body.rest_vertices.shape == smpl.rest_vertices.shape
    from scale_render.body.anny_body import AnnyBody

    with pytest.raises(InputError, match=r"made with the body smpl .* not anny \(neutral\)"):
        load_scale_run(tmp_path / "run", AnnyBody())
    from scale_render.render import render_motion
    from scale_render.render_config import RenderConfig

    clip = next(iter(cmu_clips.values()))
    result = render_motion(
        RenderConfig(
            motion=str(clip),
            out=str(tmp_path / "smpl.mp4"),
            scale_run=str(tmp_path / "run"),
            modes=["points"],
            size=64,
            frames=(0, 3),
            raster="cpu",
        ),
        progress=False,
        keep=1,
    )
    assert result["frames"] == 3 and (tmp_path / "smpl.mp4").stat().st_size > 0
    image = result["kept"][0][1]
    assert (image.reshape(-1, 3).max(1) > 0).mean() > 0.002  # the dressed points show
