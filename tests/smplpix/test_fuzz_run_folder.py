"""Run folders with a mutated config.json or mutated weights: loading gives the model or one
UserError (a line naming the file), never another exception."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from smplpix.config import renderer_config_from_dict
from smplpix.errors import UserError
from smplpix.pairs import ImagePairs
from smplpix.train import load_renderer, train_renderer
from tests.smplpix.test_renderer_train import sphere_pair

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**12), 10**12) | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


@pytest.fixture(scope="module")
def renderer_run(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("run")
    ImagePairs.concat([sphere_pair(seed=s) for s in range(2)]).save(folder / "pairs.safetensors")
    config = renderer_config_from_dict(
        {
            "pairs": str(folder / "pairs.safetensors"),
            "out": str(folder / "r"),
            "epochs": 1,
            "batch_size": 2,
            "network": {"width": 4, "levels": 3, "max_width": 8},
            "checkpoint_minutes": 0.0,
        }
    )
    train_renderer(config, progress=False)
    return folder / "r"


def load_or_refuse(run: Path) -> None:
    try:
        network, _ = load_renderer(run)
    except UserError as err:
        assert "\n" not in str(err).strip()
        return
    with torch.no_grad():
        x = torch.rand(1, network.config.in_channels, 32, 32)
        assert network(x).shape[-2:] == (32, 32)


@settings(max_examples=80, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    path=st.lists(
        st.sampled_from(
            [
                "network",
                "loss",
                "width",
                "levels",
                "max_width",
                "lr",
                "epochs",
                "crop",
                "unshuffle",
                "prefill",
                "l1",
                "extra",
            ]
        ),
        min_size=1,
        max_size=2,
    ),
    value=JSON_VALUES,
)
@example(path=["network"], value={"\n0": None})  # an unknown key holding a newline (found by this test)
@example(path=["network", "width"], value=-1)  # a negative width reached torch (found by this test)
def test_a_mutated_config_is_loaded_or_refused_in_one_line(renderer_run, path, value):
    with tempfile.TemporaryDirectory() as folder:
        run = Path(folder) / "r"
        shutil.copytree(renderer_run, run)
        config = json.loads((run / "config.json").read_text())
        node = config
        for key in path[:-1]:
            node = node.setdefault(key, {}) if isinstance(node.get(key, {}), dict) else node
        node[path[-1]] = value
        (run / "config.json").write_text(json.dumps(config))
        load_or_refuse(run)


@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_mutated_weights_are_loaded_or_refused_in_one_line(renderer_run, data):
    with tempfile.TemporaryDirectory() as folder:
        run = Path(folder) / "r"
        shutil.copytree(renderer_run, run)
        weights = run / "model.safetensors"
        raw = bytearray(weights.read_bytes())
        header = int.from_bytes(raw[:8], "little") + 8  # mutations inside the JSON header are the dangerous ones
        for _ in range(data.draw(st.integers(1, 6))):
            at = data.draw(st.integers(0, header + 16))
            raw[at] = data.draw(st.integers(0, 255))
        if data.draw(st.booleans()):
            raw = raw[: data.draw(st.integers(0, len(raw)))]
        weights.write_bytes(bytes(raw))
        load_or_refuse(run)
