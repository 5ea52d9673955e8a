"""``scale-render show-data``: a contact sheet of ground-truth points, in colour and normal-coloured."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image

from scale_render.data.packed import SPLITS, read_meta, read_sample
from scale_render.errors import InputError
from scale_render.viz import contact_sheet
from smplpix.camera import frame_bounds, normal_colors
from smplpix.pairs import to_uint8
from smplpix.raster import rasterise_points


def render_points_view(
    points: torch.Tensor,
    colors: torch.Tensor | None = None,
    size=(240, 320),
    azimuth_degrees: float = 0.0,
    point_size: float = 2.0,
    normals: torch.Tensor | None = None,
) -> np.ndarray:
    """Points framed by their bounding box from one side, coloured by ``colors`` or, given
    ``normals``, by their camera-space normals. Returns H×W×3 uint8 on white."""
    camera = frame_bounds(
        points.min(0).values,
        points.max(0).values,
        size[0],
        size[1],
        azimuth_degrees=azimuth_degrees,
        elevation_degrees=8.0,
        margin=1.05,
    )
    if normals is not None:
        colors = normal_colors(normals, camera, viewer_frame=True)
    out = rasterise_points(points, colors, camera, point_size=point_size, background=(1.0, 1.0, 1.0))
    return to_uint8(out.rgb).numpy()


def data_contact_sheet(root: str | Path, num_frames: int = 8, azimuth_degrees: float = 20.0) -> Image.Image:
    """Evenly spaced frames of a packed dataset (both splits): colour row over normal row."""
    root = Path(root)
    meta = read_meta(root)
    paths = sorted(p for split in SPLITS for p in (root / split).glob("*.npz"))
    if not paths:
        raise InputError(root, "no .npz frames in train/ or test/")
    chosen = [paths[i] for i in np.linspace(0, len(paths) - 1, min(num_frames, len(paths))).round().astype(int)]
    images, labels = [], []
    samples = [read_sample(p) for p in chosen]
    for sample in samples:
        images.append(
            render_points_view(
                torch.from_numpy(sample.points), torch.from_numpy(sample.colors), azimuth_degrees=azimuth_degrees
            )
        )
        labels.append(f"{sample.name}")
    for sample in samples:
        images.append(
            render_points_view(
                torch.from_numpy(sample.points),
                normals=torch.from_numpy(sample.normals),
                azimuth_degrees=azimuth_degrees,
            )
        )
        labels.append(f"{sample.name} normals")
    columns = len(samples)
    title = (
        f"{root.name}: outfit {meta.get('outfit', '?')}, {samples[0].points.shape[0]} points per frame, "
        f"{len(paths)} frames"
    )
    return contact_sheet(images, labels, columns=columns, title=title)
