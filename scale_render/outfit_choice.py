"""``--outfit NAME`` or ``--outfit A:0.5,B:0.5``: which outfit (or blend) of a multi-outfit SCALE
model to dress a body in, parsed without torch (the command line checks it before anything loads).

A blend's weights must be ≥ 0 and are normalised to sum 1; the model mixes the outfits' codes
and texture colours with them (:mod:`scale_render.model.outfits`).
"""

from __future__ import annotations

import math

from scale_render.errors import InputError

BLEND_SYNTAX = "NAME, or a blend NAME:WEIGHT,NAME:WEIGHT,... with weights ≥ 0 (e.g. blazerlong:0.5,shortlong:0.5)"


def is_blend(text: str) -> bool:
    """Whether ``text`` is written as a blend (it holds ':' or ','), not as one outfit's name."""
    return ":" in text or "," in text


def parse_outfit_choice(text: str, flag: str = "--outfit") -> dict[str, float]:
    """The outfits and weights ``text`` asks for, the weights summing to 1: 'NAME' → {NAME: 1};
    'A:1,B:3' → {A: 0.25, B: 0.75}. Bad syntax, a negative or non-finite weight, a name given
    twice or weights summing to 0: one :class:`InputError` naming ``flag``."""

    def refuse(why: str) -> InputError:
        return InputError(flag, f"expected {BLEND_SYNTAX}; got '{text}' ({why})")

    text = text.strip()
    if not text:
        raise refuse("empty")
    if not is_blend(text):
        return {text: 1.0}
    weights: dict[str, float] = {}
    for part in text.split(","):
        name, sep, value = (piece.strip() for piece in part.partition(":"))
        if not name or not sep:
            raise refuse(f"'{part.strip()}' is not NAME:WEIGHT")
        try:
            weight = float(value)
        except ValueError:
            raise refuse(f"the weight of '{name}' is not a number") from None
        if not math.isfinite(weight) or weight < 0:
            raise refuse(f"the weight of '{name}' must be a finite number ≥ 0")
        if name in weights:
            raise refuse(f"'{name}' is given twice")
        weights[name] = weight
    total = sum(weights.values())
    if total <= 0:
        raise refuse("the weights sum to 0")
    return {name: weight / total for name, weight in weights.items()}


def outfit_weights(text: str, outfits: list[str], flag: str = "--outfit") -> list[float]:
    """The weight of each of a multi-outfit model's ``outfits`` (in code order) that ``text`` asks for."""
    choice = parse_outfit_choice(text, flag)
    unknown = [name for name in choice if name not in outfits]
    if unknown:
        raise InputError(
            flag, f"'{unknown[0]}' is not an outfit of this model: expected one of {', '.join(outfits)} (or a blend)"
        )
    return [choice.get(name, 0.0) for name in outfits]


def chosen_weights(choice: str, outfits: list[str], source, flag: str = "--outfit") -> list[float] | None:
    """The weights ``choice`` gives a model of ``outfits`` (:func:`outfit_weights`); None for a
    single-outfit model (``source``), where a name is ignored, as before outfits existed
    (``--outfit`` then names a shipped model, which ``--scale-run`` overrides), and a blend refused."""
    if not outfits:
        if is_blend(choice):
            raise InputError(
                flag, f"a blend needs a multi-outfit SCALE run; {source} is a single-outfit model, got '{choice}'"
            )
        return None
    return outfit_weights(choice, outfits, flag)


def check_outfit_flag(outfit: str | None, scale_run: str | None, flag: str = "--outfit") -> None:
    """Refuse, before anything loads, an ``--outfit`` that cannot be right: bad blend syntax, or,
    without a ``--scale-run``, an outfit or blend that no shipped model dresses in
    (:func:`~scale_render.assets.shipped_model_for`)."""
    if outfit is None:
        return
    choice = parse_outfit_choice(outfit, flag)
    if scale_run:
        return
    from scale_render.assets import shipped_model_for, shipped_multi_outfits, shipped_outfits

    if shipped_model_for(choice) is None:
        multi = shipped_multi_outfits()
        known = f"shipped: {', '.join(shipped_outfits()) or 'none'}" + (
            f"; blends of {', '.join(multi)} (the multi-outfit model)" if multi else ""
        )
        what = "a blend of outfits no shipped model holds" if is_blend(outfit) else "no shipped model"
        raise InputError(flag, f"{what} for '{outfit}' ({known}); or give a multi-outfit --scale-run")
