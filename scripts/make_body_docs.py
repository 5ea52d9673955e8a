"""Regenerate the body-layer pictures and tables under docs/.

    .venv/bin/python scripts/make_body_docs.py

Writes docs/motion_131_01.png, docs/motion_02_04.png (8 frames of each real CMU clip on the
posed, shaded Anny body) and docs/uv_atlas.md (pixels per body part, native vs balanced atlas).
"""

from pathlib import Path

from scale_render.assets import ASSETS
from scale_render.body import load_body
from scale_render.motion import load_motion
from scale_render.uv.info import part_table
from scale_render.viz import motion_contact_sheet

DOCS = Path(__file__).resolve().parents[1] / "docs"


def main() -> None:
    DOCS.mkdir(exist_ok=True)
    body = load_body("anny")
    for clip in ("131_01", "02_04"):
        motion = load_motion(ASSETS / "motion" / f"{clip}.bvh")
        motion_contact_sheet(body, motion).save(DOCS / f"motion_{clip}.png")
    table = part_table(body, (32, 64))
    (DOCS / "uv_atlas.md").write_text(
        "# Anny's UV map: native layout vs area-balanced atlas\n\n"
        "Valid pixels (= SCALE patches) per body part, internal faces excluded. `native` is Anny's own UV\n"
        "layout; `balanced` cuts the charts along body-part borders, rescales each piece by\n"
        "sqrt(3D area / UV area) and repacks them (shelf packing), so pixels follow surface area.\n"
        "The balanced atlas spends fewer pixels in all (bounding-box packing wastes space), but the\n"
        "limbs gain: forearms and shins get about twice the native pixels while the head drops to its\n"
        "area share.\n\n"
        "Regenerate: `.venv/bin/python scripts/make_body_docs.py`; one resolution on the command line:\n"
        "`.venv/bin/scale-render body-info --uv-res 32 --atlas balanced`.\n\n" + table + "\n"
    )
    print(table)


if __name__ == "__main__":
    main()
