"""Anny (PyPI ``anny``, Apache-2.0 code, CC0 assets): the default, embedded body model.

Building ``anny.Anny()`` costs about a minute, 1.5 GB of RAM and a 790 MB cache of its own, but
only its compact model data (~27 MB in float32) is needed to make rest shapes for any phenotype.
So the first use builds that data once, in a child process whose anny cache is a temporary folder
deleted afterwards, and keeps it under ``$SCALE_RENDER_CACHE/anny/``. Later loads take about a
second. Posing is the project's own LBS (``lbs.py``), driven through ``retarget.py``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; builds are not serialised there
    fcntl = None

from scale_render.body.base import BODY_PARTS, BodyModel, PosedBody
from scale_render.body.lbs import pose_skeleton
from scale_render.body.retarget import (
    SMPL_JOINT_ON_ANNY,
    SMPL_REST_TO_ANNY_AXES,
    anny_global_rotations,
    driving_joints,
    smpl_world_rotations,
    tpose_alignment,
)
from scale_render.cache import cache_dir
from scale_render.errors import InputError
from scale_render.motion.skeleton import SMPL_JOINTS
from smplpix.runs import atomic_write

ANNY_DATA_VERSION = 1
PHENOTYPE_LABELS = ("gender", "age", "muscle", "weight", "height", "proportions")
"""Anny's phenotype parameters, each in [0, 1]; 0.5 everywhere is the neutral body."""

INTERNAL_SEGMENTS = (
    "eye_back.L",
    "eye_front.L",
    "eye_back.R",
    "eye_front.R",
    "eye_cavity.L",
    "eye_cavity.R",
    "mouth_cavity",
    "tongue",
)
"""Anny's UV segmentation labels of faces inside the head."""

_BONE_PART_PREFIXES = (
    (("neck", "head", "eye"), "head"),
    (("clavicle", "shoulder01"), "shoulder"),
    (("upperarm",), "upperarm"),
    (("lowerarm",), "forearm"),
    (("wrist", "finger", "metacarpal"), "hand"),
    (("pelvis", "upperleg"), "thigh"),
    (("lowerleg",), "shin"),
    (("foot", "toe"), "foot"),
)


def bone_part(bone_name: str) -> str:
    """The coarse body part (:data:`BODY_PARTS`) a bone belongs to."""
    base, _, side = bone_name.partition(".")
    for prefixes, part in _BONE_PART_PREFIXES:
        if base.startswith(prefixes):
            return part if part == "head" else f"{part}.{side}"
    return "torso"


def build_anny_model_data(out_dir: Path) -> None:
    """Build the compact Anny data with the ``anny`` package into ``out_dir``.

    Writes the model data (for rest shapes of any phenotype), the rig the project poses (mesh,
    UVs, internal faces, skinning) and the neutral rest shape. Runs in the current process: call
    it through :func:`ensure_anny_model_data`, which runs it in a child process so the 1.5 GB
    build frees its memory and anny's own cache is deleted.
    """
    import dataclasses

    import anny
    import anny.paths
    from anny.face_segmentation import get_face_segmentation_mask
    from safetensors.torch import save_file

    torch.set_num_threads(max(1, os.cpu_count() or 1))
    with tempfile.TemporaryDirectory(prefix="anny_cache_", dir=out_dir) as anny_cache:
        anny.paths.set_anny_cache_path(anny_cache)
        model = anny.Anny(skinning_method="lbs")
        data = model.to_model_data()
        internal = get_face_segmentation_mask(model, INTERNAL_SEGMENTS)
        data32 = dataclasses.replace(
            data,
            **{
                f.name: getattr(data, f.name).float()
                for f in dataclasses.fields(data)
                if isinstance(getattr(data, f.name), torch.Tensor) and getattr(data, f.name).is_floating_point()
            },
        )
        # inside the temporary cache: anny's model builders make their cache folder on every call,
        # so once it is deleted they would make it again and leave it behind
        neutral_rest = _rest_shape(data32, parse_phenotype(None))
    rig = {
        "faces": data32.faces.long(),
        "uvs": data32.texture_coordinates,
        "face_uv_indices": data32.face_texture_coordinate_indices.long(),
        "internal_face_mask": internal.bool(),
        "vertex_bone_indices": data32.vertex_bone_indices.long(),
        "vertex_bone_weights": data32.vertex_bone_weights,
    }
    rig_meta = {
        "bone_names": json.dumps(list(model.bone_labels)),
        "bone_parents": json.dumps([int(p) for p in model.bone_parents]),
    }
    paths = _cache_files(out_dir)
    atomic_write(paths["model_data"], lambda tmp: data32.save_safetensors(tmp))
    atomic_write(
        paths["rig"], lambda tmp: save_file({k: v.contiguous() for k, v in rig.items()}, tmp, metadata=rig_meta)
    )
    _save_rest(neutral_rest, rest_cache_path(parse_phenotype(None)))


def _cache_files(root: Path) -> dict[str, Path]:
    return {
        "model_data": root / f"anny_model_data_v{ANNY_DATA_VERSION}.safetensors",
        "rig": root / f"anny_rig_v{ANNY_DATA_VERSION}.safetensors",
    }


def rest_cache_path(phenotype: dict[str, float]) -> Path:
    key = "_".join(f"{phenotype[k]:.4f}" for k in PHENOTYPE_LABELS)
    return anny_cache_dir() / f"rest_v{ANNY_DATA_VERSION}_{key}.safetensors"


def _rest_shape(model_data, phenotype: dict[str, float]) -> dict[str, torch.Tensor]:
    """Rest vertices V×3 and bone heads J×3 of one phenotype, computed by anny."""
    import anny

    model = anny.Anny.from_model_data(model_data, skinning_method="lbs", bone_orientation="cached")
    with torch.no_grad():
        rest = model(phenotype_kwargs={k: torch.tensor([v]) for k, v in phenotype.items()})
    return {
        "rest_vertices": rest["rest_vertices"][0].float().contiguous(),
        "rest_joints": rest["rest_bone_heads"][0].float().contiguous(),
    }


def _save_rest(rest: dict[str, torch.Tensor], path: Path) -> None:
    from safetensors.torch import save_file

    atomic_write(path, lambda tmp: save_file(rest, tmp))


def anny_cache_dir() -> Path:
    return cache_dir() / "anny"


def ensure_anny_model_data(quiet: bool = False) -> dict[str, Path]:
    """Paths of the compact Anny data, building it first (about a minute) when it is missing."""
    root = anny_cache_dir()
    paths = _cache_files(root)
    if all(p.exists() for p in paths.values()):
        return paths
    with anny_build_lock():  # (makes the cache folder)
        if all(p.exists() for p in paths.values()):  # another process built it while this one waited
            return paths
        remove_partial_builds()
        if not quiet:
            print(
                f"scale-render: building the Anny body model once into {root} "
                "(about a minute, 1.5 GB RAM; no network)...",
                file=sys.stderr,
                flush=True,
            )
        code = (
            "import sys, pathlib; from scale_render.body.anny_body import build_anny_model_data; "
            "build_anny_model_data(pathlib.Path(sys.argv[1]))"
        )
        result = subprocess.run([sys.executable, "-c", code, str(root)], capture_output=True, text=True)
        # again once the child has exited: whatever of anny's it left (a folder its builders made
        # again after the temporary one was deleted) goes now, not at some later build
        remove_partial_builds()
    if result.returncode != 0 or not all(p.exists() for p in paths.values()):
        raise RuntimeError(f"building the Anny model data failed:\n{result.stderr[-4000:]}")
    return paths


@contextlib.contextmanager
def anny_build_lock():
    """Hold the cache's build lock: one build at a time per cache, across processes (two test
    workers, a demo beside a test run); the others wait for it and then find the data built."""
    root = anny_cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    with open(root / "build.lock", "a") as lock:
        if fcntl is not None:
            fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_UN)


def remove_partial_builds() -> None:
    """Delete the anny caches of builds that were killed before they could delete their own (call
    with :func:`anny_build_lock` held, so no build in progress loses its folder)."""
    for stale in anny_cache_dir().glob("anny_cache_*"):
        shutil.rmtree(stale, ignore_errors=True)


def load_anny_rig() -> dict:
    """The posable rig: faces, UVs, internal-face mask, sparse skinning, bone names and parents."""
    from safetensors import safe_open

    path = ensure_anny_model_data()["rig"]
    with safe_open(str(path), framework="pt") as f:
        rig: dict = {k: f.get_tensor(k) for k in f.keys()}
        meta = f.metadata()
    rig["bone_names"] = json.loads(meta["bone_names"])
    rig["bone_parents"] = json.loads(meta["bone_parents"])
    return rig


def load_anny_rest(phenotype: dict[str, float]) -> dict[str, torch.Tensor]:
    """Rest shape of a phenotype: from the cache, or computed by anny (~2 s) and cached."""
    from safetensors.torch import load_file

    paths = ensure_anny_model_data()
    path = rest_cache_path(phenotype)
    if not path.exists():
        from anny.models.model_data import ModelData

        _save_rest(_rest_shape(ModelData.load_safetensors(paths["model_data"]), phenotype), path)
    return load_file(str(path))


def parse_phenotype(values: dict[str, float] | None) -> dict[str, float]:
    """Complete a phenotype with the neutral 0.5 and check names and ranges."""
    phenotype = {label: 0.5 for label in PHENOTYPE_LABELS}
    for key, value in (values or {}).items():
        if key not in phenotype:
            raise InputError("--phenotype", f"unknown phenotype '{key}': expected one of {', '.join(PHENOTYPE_LABELS)}")
        if not (0.0 <= float(value) <= 1.0):
            raise InputError("--phenotype", f"'{key}' must be in [0, 1], got {value}")
        phenotype[key] = float(value)
    return phenotype


class AnnyBody(BodyModel):
    """The Anny body at one phenotype, posed from the canonical SMPL pose.

    Args:
        phenotype: values in [0, 1] for any of :data:`PHENOTYPE_LABELS` (others stay 0.5).
    """

    name = "anny"

    def __init__(self, phenotype: dict[str, float] | None = None):
        self.phenotype = parse_phenotype(phenotype)
        rig = load_anny_rig()
        rest = load_anny_rest(self.phenotype)
        self.bone_names = rig["bone_names"]
        self.bone_parents = rig["bone_parents"]
        self.rest_vertices = rest["rest_vertices"]
        self.rest_joints = rest["rest_joints"]
        self.faces = rig["faces"]
        self.uvs = rig["uvs"]
        self.face_uv_indices = rig["face_uv_indices"]
        self.internal_face_mask = rig["internal_face_mask"]
        weights = torch.zeros(self.rest_vertices.shape[0], len(self.bone_names))
        weights.scatter_add_(1, rig["vertex_bone_indices"], rig["vertex_bone_weights"])
        self.skin_weights = weights / weights.sum(1, keepdim=True)
        self.face_parts = self._face_parts()
        self.drivers = driving_joints(self.bone_names, self.bone_parents)
        self.alignment = tpose_alignment(self.rest_joints, self.bone_names, self.bone_parents)
        self.joint_bones = torch.tensor([self.bone_names.index(SMPL_JOINT_ON_ANNY[j]) for j in SMPL_JOINTS])
        self.rest_frame_alignment = SMPL_REST_TO_ANNY_AXES.T @ self.alignment[0]

    def _face_parts(self) -> torch.Tensor:
        """Each face's body part: the part of the bone with the largest summed weight on its corners."""
        bone_parts = torch.tensor([BODY_PARTS.index(bone_part(b)) for b in self.bone_names])
        face_weights = self.skin_weights[self.faces].sum(1)  # F×J
        return bone_parts[face_weights.argmax(1)]

    def pose(self, poses: torch.Tensor, trans: torch.Tensor) -> PosedBody:
        world = smpl_world_rotations(poses)
        rotations = anny_global_rotations(world, self.drivers, self.alignment)
        vertices, joints = pose_skeleton(
            rotations, self.rest_joints, self.bone_parents, trans, self.rest_vertices, self.skin_weights
        )
        return PosedBody(
            vertices=vertices, joints=joints[:, self.joint_bones], root_rotation=rotations[:, 0], root_position=trans
        )

    def info(self) -> dict:
        return {"phenotype": json.dumps(self.phenotype)}


def remove_anny_cache() -> None:
    """Delete the built data (tests of the build use a private ``SCALE_RENDER_CACHE``)."""
    shutil.rmtree(anny_cache_dir(), ignore_errors=True)
