"""docs/scanner.png: what the virtual scanner keeps and drops of each built-in outfit (standing pose).

    .venv/bin/python scripts/plot_scanner.py [--out docs/scanner.png]

Prints, per outfit and piece, the share of an area-uniform sample that no view of the scanner sees.
"""

from __future__ import annotations

import argparse

import matplotlib
import torch

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from scale_render.body import load_body  # noqa: E402
from scale_render.synth.outfit import sample_pieces, standing_pose  # noqa: E402
from scale_render.synth.outfits import OUTFITS, make_outfit  # noqa: E402
from scale_render.synth.scanner import scene_mesh, visible_from_scanner  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/scanner.png")
    args = parser.parse_args()
    body = load_body("anny")
    fig, axes = plt.subplots(len(OUTFITS), 4, figsize=(12, 4.2 * len(OUTFITS)))
    for row, name in enumerate(OUTFITS):
        outfit = make_outfit(name, body)
        poses, trans = standing_pose(2)
        outfit.start_sequence(poses, trans, 30.0)
        pieces = outfit.dress(body.pose(poses[:1], trans[:1]), 0)
        points, normals, colours, owner = sample_pieces(pieces, 80_000, torch.Generator().manual_seed(0))
        seen = visible_from_scanner(points, normals, *scene_mesh(pieces))
        shares = ", ".join(
            f"{p.name} {100 * (1 - seen[owner == i].float().mean()):.1f} %" for i, p in enumerate(pieces)
        )
        print(f"{name}: hidden {shares}")
        for col, (keep, what) in enumerate([(seen, "kept"), (seen, "kept"), (~seen, "dropped"), (~seen, "dropped")]):
            ax = axes[row, col]
            x = 0 if col % 2 == 0 else 1  # front (x, z) or side (y, z)
            depth = points[keep, 1 - x] * (1 if x == 0 else -1)
            order = torch.argsort(depth, descending=True)  # far points first, near ones drawn over them
            ax.scatter(points[keep, x][order], points[keep, 2][order], c=colours[keep][order].numpy(), s=0.4)
            ax.set_aspect("equal")
            ax.set_axis_off()
            ax.set_title(f"{name}: {what} ({'front' if x == 0 else 'side'})")
    fig.tight_layout()
    fig.savefig(args.out, dpi=70)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
