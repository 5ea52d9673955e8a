"""A trained SCALE model as one object: :class:`ScaleRun` (network, UV layout, body, config)
and :func:`load_scale_run` (a run folder or a shipped outfit's name).

Everything that dresses a body with a trained model (render, eval, infer, the renderer's pairs,
the viewer) goes through it instead of threading the layout, the body's faces and the frame mode
by hand, and none of them imports the trainer.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scale_render.config import TrainConfig, config_from_dict
from scale_render.errors import InputError
from scale_render.model.scale import ScaleModel


def build_model(config: TrainConfig, body) -> tuple[ScaleModel, "object"]:
    """A fresh model of ``config`` on ``body``'s UV layout, initialised from ``config.seed``."""
    from scale_render.uv.info import body_uv_layout

    layout = body_uv_layout(body, config.model.uv_res, config.model.atlas)
    torch.manual_seed(config.seed)
    return ScaleModel(config.model, layout), layout


@dataclass
class ScaleRun:
    """A trained model with what it needs to dress its body.

    Attributes:
        path: the run folder. model: the network, in eval mode. config: the run's
        :class:`~scale_render.config.TrainConfig`. layout: its UV layout (K patches).
        body: the body model it was trained on (``body.json``, else the neutral Anny).
        outfit_weights: the blend of :attr:`outfits` bodies are dressed in (O weights summing
            to 1; :meth:`with_outfit`); None: the first outfit (a single-outfit model's only one).
    """

    path: Path
    model: ScaleModel
    config: TrainConfig
    layout: object
    body: object
    outfit_weights: list[float] | None = None

    @property
    def outfits(self) -> list[str]:
        """The outfits of a multi-outfit model, in code order; [] for a single-outfit model."""
        return list(self.config.model.outfits)

    def with_outfit(self, choice: str | None, flag: str = "--outfit") -> "ScaleRun":
        """This run dressing in ``choice``: an outfit's name or a blend 'A:0.5,B:0.5'
        (:mod:`scale_render.outfit_choice`); None: the first outfit. The network is shared.
        A single-outfit model takes no blend; an outfit's name is ignored there, as before
        outfits existed (``--outfit`` then names a shipped model, which ``--scale-run`` overrides)."""
        from scale_render.outfit_choice import chosen_weights

        weights = None if choice is None else chosen_weights(choice, self.outfits, self.path, flag)
        return dataclasses.replace(self, outfit_weights=weights)

    def outfit_weights_tensor(self, batch: int, device=None) -> torch.Tensor | None:
        """:attr:`outfit_weights` for ``batch`` bodies: B×O, or None (the first outfit)."""
        if self.outfit_weights is None:
            return None
        return torch.tensor(self.outfit_weights, dtype=torch.float32, device=device)[None].expand(batch, -1)

    @property
    def patch_points(self) -> int:
        """M, the points per patch the model was trained with."""
        return self.config.model.patch_points

    @property
    def num_patches(self) -> int:
        return self.model.num_patches

    def dress(
        self,
        poses: torch.Tensor | np.ndarray,
        trans: torch.Tensor | np.ndarray,
        per_patch: int | None = None,
        points: int | None = None,
        adaptive: bool = False,
        seed: int = 0,
    ):
        """Pose the body (poses B×24×3 axis-angle, trans B×3) and decode the clothed points:
        :class:`~scale_render.infer.DressedBodies` in world coordinates."""
        return self.dress_posed(self.body.pose_numpy(poses, trans), per_patch, points, adaptive, seed)

    def dress_posed(
        self,
        posed,
        per_patch: int | None = None,
        points: int | None = None,
        adaptive: bool = False,
        seed: int = 0,
        bf16: bool = False,
    ):
        """:meth:`dress` for bodies already posed (a :class:`~scale_render.body.PosedBody`);
        ``bf16`` runs the network under bfloat16 autocast."""
        from scale_render.infer import dress_posed

        return dress_posed(
            self.model,
            self.layout,
            self.body.faces,
            posed,
            per_patch,
            points,
            adaptive,
            seed,
            self.config.model.frame_mode,
            bf16,
            self.outfit_weights_tensor(posed.vertices.shape[0], posed.vertices.device),
        )


def resolve_scale_run(name: str | Path, flag: str = "--scale-run") -> Path:
    """A run folder as given, else the shipped model of that outfit name (also as recorded in a
    renderer's pairs.json: ``scale_render/assets/models/<outfit>``, relative to the repository)."""
    from scale_render.assets import shipped_outfits, shipped_scale_model

    path = Path(name)
    if path.is_dir():
        return path
    shipped = shipped_scale_model(path.name)
    if shipped is None:
        raise InputError(
            flag,
            f"'{name}' is neither a SCALE run folder nor a shipped outfit "
            f"({', '.join(shipped_outfits()) or 'none shipped'})",
        )
    return shipped


def load_scale_run(run: str | Path, body=None, device: str = "cpu") -> ScaleRun:
    """Load a trained run (final weights, else the last checkpoint) onto ``device``.

    ``run``: a run folder or a shipped outfit's name. ``body``: an already loaded body to share
    (it must be the one the run was trained on); default: the run's recorded body, built.
    """
    from scale_render.body.spec import check_same_body, run_body
    from smplpix.runs import check_weights_readable, load_config_dict, load_weights

    path = resolve_scale_run(run)
    try:
        config = config_from_dict(load_config_dict(path))
    except FileNotFoundError:
        raise InputError(path, "not a SCALE run folder (no config.json)") from None
    check_weights_readable(path)  # a damaged file is refused before the body is built for it
    recorded = run_body(path)
    if body is None:
        body = recorded.load(path)
    else:
        check_same_body(recorded, body, path)
    model, layout = build_model(config, body)
    load_weights(path, model, device)
    return ScaleRun(path=path, model=model.to(device).eval(), config=config, layout=layout, body=body)


def data_outfit_weights(
    outfits: list[str], meta: dict, source: str | Path, choice: str | None = None
) -> list[float] | None:
    """The outfit weights frames of a dataset are decoded with by a model of ``outfits``: those of
    ``choice`` (an outfit or a blend) when given, else of the dataset's own outfit (its meta.json
    ``outfit``), which must be among them; None for a single-outfit model."""
    from scale_render.outfit_choice import chosen_weights, outfit_weights

    if choice is not None:
        return chosen_weights(choice, outfits, "this run")
    if not outfits:
        return None
    name = meta.get("outfit", "")
    if name not in outfits:
        raise InputError(
            source,
            f"its outfit '{name}' (meta.json) is not among the model's outfits ({', '.join(outfits)}): "
            "name the outfit to decode it in (eval --outfit)",
        )
    return outfit_weights(name, outfits)
