"""Body models: the one :class:`BodyModel` interface, Anny (default) and a user-supplied SMPL."""

from scale_render.body.base import BODY_PARTS, BodyModel, PosedBody

__all__ = ["BODY_PARTS", "BodyModel", "PosedBody", "load_body"]


def load_body(
    name: str = "anny", smpl_model: str | None = None, phenotype: dict[str, float] | None = None
) -> BodyModel:
    """The body model by name: ``"anny"`` (embedded) or ``"smpl"`` (needs ``smpl_model``, a user file)."""
    from scale_render.errors import InputError

    if name == "anny":
        from scale_render.body.anny_body import AnnyBody

        return AnnyBody(phenotype)
    if name == "smpl":
        if not smpl_model:
            raise InputError("--body smpl", "needs --smpl-model PATH (your SMPL_*.pkl or .npz; it is not shipped)")
        from scale_render.body.smpl_body import SMPLBody

        return SMPLBody(smpl_model)
    raise InputError("--body", f"unknown body model '{name}': expected anny or smpl")
