"""The neural renderer on SCALE's output: training pairs, ``train-renderer`` and ``eval-renderer``.

A pair is (the RGB-D projection of SCALE's prediction for a frame, the projection of that
frame's dense ground truth from the same camera). Training cameras circle the body at random
azimuths outside four ±15° bands around the diagonals (45°, 135°, 225°, 315°); evaluation uses
exactly those diagonals on held-out sequences, so it measures unseen poses and unseen angles.

The input is SCALE's points at one pixel each (holes included: that is what the network learns
to fill), with a random share of them dropped during training; the target splats the ground
truth with a radius from its own point spacing so it is closed. Data without colours
(``color_source="normals"``) uses camera-space normals as colours on both sides.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from scale_render.errors import InputError
from smplpix.camera import Camera, frame_bounds, normal_colors
from smplpix.pairs import ImagePairs
from smplpix.raster import RasterOutput, supersampled_splat

EVAL_AZIMUTHS = (45.0, 135.0, 225.0, 315.0)
"""Camera azimuths (degrees) of the evaluation; training keeps 15° away from them."""
HELD_OUT_BAND = 15.0
BASE_SIZE = 256
"""Image size of the input convention: at size S, SCALE's points are splatted S/256 pixels wide,
so any size sees the picture the renderer was trained on, scaled."""


def input_point_size(size: int, density: float = 1.0) -> float:
    """Splat size in pixels of SCALE's points in the renderer's input at image side ``size``,
    with ``density`` times the model's points per patch (points spread over the same surface:
    4× the points, half the width)."""
    return size / BASE_SIZE / math.sqrt(density)


def native_density(size: int) -> float:
    """Points per patch, as a multiple of the model's M, that make an image of side ``size``
    look to the network like a 256² one: the points scale with the image area (adaptive
    upsampling), the splats stay one pixel wide, so the network paints natively at any size."""
    return max(1.0, (size / BASE_SIZE) ** 2)


@dataclass
class PairConfig:
    """How renderer pairs are made (saved as ``pairs.json`` in the renderer run).

    Attributes:
        scale_runs, datas: SCALE run folders and the packed dataset of each (paired; one
            renderer learns from all of them). size: image side in pixels.
        views: cameras per training frame. frame_step: use every this many-th training frame
            (consecutive frames look alike: larger pairs cost less to make).
        per_patch: SCALE points per patch (0: the model's M times ``density``).
        density: the model's M times this (0: :func:`native_density` of ``size``, which is 1 up to 256²).
        input_dropout: largest share of SCALE points dropped from a training input (uniform in [0, it]).
        target_radius: ground-truth splat radius as a multiple of its median point spacing.
        target_supersample: the ground truth is splatted this many times larger and averaged
            down (:func:`smplpix.raster.supersampled_splat`; 1: one point's colour per pixel).
        color_source: ``rgb`` or ``normals`` (camera-space normals as colours).
        seed: cameras and dropout. raster: auto, gl or cpu.
    """

    scale_runs: list[str] = dataclasses.field(default_factory=list)
    datas: list[str] = dataclasses.field(default_factory=list)
    size: int = 256
    views: int = 2
    frame_step: int = 1
    per_patch: int = 0
    density: float = 0.0
    input_dropout: float = 0.3
    target_radius: float = 1.0
    target_supersample: int = 2
    color_source: str = "rgb"
    seed: int = 0
    raster: str = "auto"

    def __post_init__(self) -> None:
        if len(self.scale_runs) != len(self.datas) or not self.scale_runs:
            raise InputError(
                "--scale-run/--data",
                f"expected one dataset per SCALE run, got {len(self.scale_runs)} "
                f"run(s) and {len(self.datas)} dataset(s)",
            )
        if self.size % 16:
            raise InputError("--size", f"expected a multiple of 16 (the network halves it 4 times), got {self.size}")
        if self.frame_step < 1:
            raise InputError("--frame-step", f"expected a positive integer, got {self.frame_step}")
        if not 1 <= self.target_supersample <= 4:
            raise InputError("--target-supersample", f"expected 1 to 4, got {self.target_supersample}")
        if self.color_source not in ("rgb", "normals"):
            raise InputError("--color-source", f"expected rgb or normals, got '{self.color_source}'")

    @property
    def points_density(self) -> float:
        """SCALE's points per patch as a multiple of the model's M (``density``, else native)."""
        return self.density or native_density(self.size)


def load_pair_config(run: str | Path, missing: str = "not a renderer run (no pairs.json)") -> PairConfig:
    """The :class:`PairConfig` a renderer run was made with (its ``pairs.json``)."""
    path = Path(run) / "pairs.json"
    if not path.exists():
        raise InputError(run, missing)
    return PairConfig(**json.loads(path.read_text()))


def training_azimuth(generator: torch.Generator) -> float:
    """A uniform azimuth in [0°, 360°) outside the held-out bands around :data:`EVAL_AZIMUTHS`."""
    while True:
        azimuth = 360.0 * float(torch.rand((), generator=generator))
        if all(abs((azimuth - a + 180) % 360 - 180) > HELD_OUT_BAND for a in EVAL_AZIMUTHS):
            return azimuth


def frame_camera(
    vertices: torch.Tensor, size: int, azimuth: float, elevation: float = 10.0, margin: float = 1.0
) -> Camera:
    """A camera on the body's bounding box (V×3 world vertices), padded 8 cm for the clothing."""
    pad = torch.tensor([0.08, 0.08, 0.08])
    return frame_bounds(
        vertices.min(0).values - pad,
        vertices.max(0).values + pad,
        size,
        size,
        azimuth_degrees=azimuth,
        elevation_degrees=elevation,
        margin=margin,
    )


def median_spacing(points: np.ndarray) -> float:
    """Median distance from a point to its nearest neighbour (m)."""
    from scipy.spatial import cKDTree

    distances, _ = cKDTree(points).query(points, k=2)
    return float(np.median(distances[:, 1]))


class PairMaker:
    """Projects SCALE's prediction and the ground truth of packed frames for the renderer.

    Args:
        config: :class:`PairConfig`. scale_run: one of its SCALE runs.
        rasteriser: from :func:`smplpix.raster_select.make_rasteriser`.
        data: the packed dataset the frames come from: a multi-outfit SCALE run dresses them in
            that dataset's outfit (its meta.json ``outfit``).
    """

    def __init__(self, config: PairConfig, scale_run: str, rasteriser, body=None, data: str | Path | None = None):
        from scale_render.scale_run import load_scale_run

        self.config = config
        self.scale_run = load_scale_run(scale_run, body)
        if self.scale_run.outfits and data is not None:
            from scale_render.data.packed import read_meta

            outfit = read_meta(data).get("outfit")
            if outfit not in self.scale_run.outfits:
                raise InputError(
                    data,
                    f"outfit '{outfit}' is not one of {self.scale_run.path}'s ({', '.join(self.scale_run.outfits)})",
                )
            self.scale_run = self.scale_run.with_outfit(outfit)
        self.body = self.scale_run.body
        self.rasteriser = rasteriser

    def colours(self, colors: torch.Tensor | None, normals: torch.Tensor | None, camera: Camera) -> torch.Tensor:
        if self.config.color_source == "normals":
            if normals is None:
                raise InputError(self.scale_run.path, "color_source 'normals' needs a model with the normal head")
            return normal_colors(normals, camera)
        if colors is None:
            raise InputError(self.scale_run.path, "this SCALE model predicts no colours: use color_source 'normals'")
        return colors

    def frame(
        self,
        sample,
        azimuths: tuple[float, ...] | None,
        generator: torch.Generator | None,
        extra_point_sizes: tuple[float, ...] = (),
        oracle: bool = False,
        cameras: list[Camera] | None = None,
        target_supersample: int | None = None,
    ) -> list[dict[str, RasterOutput]]:
        """The projections of one packed frame: per camera ``input``, ``target`` and ``splat_<size>``.

        With ``azimuths`` None, ``views`` training cameras are drawn from ``generator``, which also
        draws the input dropout; with given azimuths (framed by :func:`frame_camera`) nothing is dropped.
        ``cameras`` (given) replace both. With ``oracle``, also ``oracle_input``: the ground-truth
        points, subsampled to SCALE's number of points, splatted like the input (what a perfect
        SCALE would give the network).
        """
        c = self.config
        model_m = self.scale_run.patch_points
        per_patch = c.per_patch or max(1, round(model_m * c.points_density))
        point_size = input_point_size(c.size, per_patch / model_m)
        dressed = self.scale_run.dress(sample.pose[None], sample.trans[None], per_patch=per_patch)
        points = dressed.points[0]
        normals = None if dressed.normals is None else dressed.normals[0]
        colors = None if dressed.colors is None else dressed.colors[0]
        gt_points = torch.as_tensor(sample.points, dtype=torch.float32)
        gt_normals = torch.as_tensor(sample.normals, dtype=torch.float32)
        gt_colors = torch.as_tensor(sample.colors, dtype=torch.float32)
        radius = c.target_radius * median_spacing(sample.points)
        vertices = dressed.vertices[0]
        if cameras is None and azimuths is not None:
            cameras = [frame_camera(vertices, c.size, a) for a in azimuths]
        elif cameras is None:
            cameras = [
                frame_camera(
                    vertices,
                    c.size,
                    training_azimuth(generator),
                    elevation=float(-5 + 30 * torch.rand((), generator=generator)),
                    margin=float(0.95 + 0.25 * torch.rand((), generator=generator)),
                )
                for _ in range(c.views)
            ]
        result = []
        for camera in cameras:
            keep = slice(None)
            if generator is not None and c.input_dropout > 0:
                share = c.input_dropout * float(torch.rand((), generator=generator))
                keep = torch.rand(points.shape[0], generator=generator) >= share
            pred_colours = self.colours(colors, normals, camera)
            images = {
                "input": self.rasteriser.rasterise(points[keep], pred_colours[keep], camera, point_size),
                "target": supersampled_splat(
                    self.rasteriser,
                    gt_points,
                    self.colours(gt_colors, gt_normals, camera),
                    camera,
                    radius,
                    target_supersample or c.target_supersample,
                ),
            }
            for size in extra_point_sizes:
                images[f"splat_{size:g}"] = self.rasteriser.rasterise(points, pred_colours, camera, size)
            if oracle:
                subset = torch.randperm(gt_points.shape[0], generator=torch.Generator().manual_seed(0))[
                    : points.shape[0]
                ]
                images["oracle_input"] = self.rasteriser.rasterise(
                    gt_points[subset], self.colours(gt_colors, gt_normals, camera)[subset], camera, point_size
                )
            result.append(images)
        return result


def matching_scale_run(config: PairConfig, data: str) -> str:
    """The run's SCALE model for a dataset: the only one, or the one named after the dataset's outfit."""
    from scale_render.data.packed import read_meta

    if len(config.scale_runs) == 1:
        return config.scale_runs[0]
    outfit = read_meta(data).get("outfit", "")
    for run, known in zip(config.scale_runs, config.datas):
        if Path(run).name == outfit or Path(known).name == outfit:
            return run
    raise InputError(
        data,
        f"outfit '{outfit}' matches none of the renderer run's SCALE models "
        f"({', '.join(Path(r).name for r in config.scale_runs)}): pass --scale-run",
    )


def make_pairs(config: PairConfig, split: str = "train", progress: bool = True) -> ImagePairs:
    """Training pairs for every frame of a split (``views`` random cameras each)."""
    from scale_render.data.packed import list_samples, read_sample
    from smplpix.raster_select import make_rasteriser
    from smplpix.runs import progress_bar

    generator = torch.Generator().manual_seed(config.seed)
    inputs, targets = [], []
    with make_rasteriser(config.raster) as rasteriser:
        for scale_run, data in zip(config.scale_runs, config.datas):
            paths = list_samples(data, split)[:: config.frame_step]
            if not paths:
                raise InputError(data, f"no {split} frames")
            maker = PairMaker(config, scale_run, rasteriser, data=data)
            for path in progress_bar(
                paths, desc=f"renderer pairs ({Path(data).name}, {split})", unit="frame", disable=not progress
            ):
                for images in maker.frame(read_sample(path), None, generator):
                    inputs.append(images["input"])
                    targets.append(images["target"])
    return ImagePairs.from_rasters(inputs, targets)


# ---------------------------------------------------------------------------------------------
# train-renderer / eval-renderer
# ---------------------------------------------------------------------------------------------


def train_renderer_run(
    pair_config: PairConfig | None,
    out: str | Path,
    overrides: dict | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after_steps: int | None = None,
) -> dict:
    """Make (or reuse) the run's training pairs, then train the renderer in ``out``."""
    from smplpix.config import ConfigError, renderer_config_from_dict
    from smplpix.runs import atomic_write_text, resumed_settings
    from smplpix.train import train_renderer

    out = Path(out)
    pairs_json = out / "pairs.json"
    if resume:
        pair_config = load_pair_config(out, "not a renderer run to resume (no pairs.json)")
    elif pair_config is None:
        raise InputError("train-renderer", "--scale-run and --data are needed to start a run")
    pairs_file = out / "pairs_train.safetensors"
    if not pairs_file.exists():
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(pairs_json, json.dumps(dataclasses.asdict(pair_config), indent=2))
        make_pairs(pair_config, "train", progress).save(pairs_file)
    try:
        config = (
            renderer_config_from_dict({**(overrides or {}), "pairs": str(pairs_file), "out": str(out)})
            if not resume
            else renderer_config_from_dict(resumed_settings(out, overrides or {}))
        )
    except (ConfigError, TypeError) as err:
        raise InputError("renderer config", str(err)) from None
    try:
        return train_renderer(config, resume=resume, progress=progress, stop_after_steps=stop_after_steps)
    except ConfigError as err:
        raise InputError("renderer config", str(err)) from None


METHODS = ("network", "oracle", "raw_splat", "large_splat", "pull_push")
LARGE_SPLAT = 3.0
"""Point size in pixels of the "larger splat" baseline (at 256²; scaled with the image size)."""


def evaluate_renderer(
    run: str | Path,
    datas: list[str] | None = None,
    scale_runs: list[str] | None = None,
    split: str = "test",
    max_frames: int | None = None,
    progress: bool = True,
    strip: str | Path | None = None,
    bf16: bool = False,
    temporal_frames: int = 12,
    size: int | None = None,
    target_supersample: int = 2,
) -> dict:
    """PSNR and SSIM (whole image and inside the body mask) of the network and the three baselines.

    Frames of ``split`` (held-out sequences) of every dataset of the run (or of ``datas``, with
    the run's SCALE models or ``scale_runs``) seen from :data:`EVAL_AZIMUTHS`. Returns the
    ``eval-renderer`` JSON: ``{"methods": {name: {psnr, ssim, psnr_masked, ssim_masked}}, "frames", "views"}``.
    With ``strip`` it also writes a picture strip (input splat, pull-push, network, ground truth);
    with ``bf16`` it adds ``network_bf16``, the network under bfloat16 autocast. ``oracle`` is the
    network fed ground-truth points at SCALE's density; ``temporal`` is :func:`temporal_flicker`.
    The ground truth is splatted ``target_supersample`` times larger and averaged down
    (:func:`smplpix.raster.supersampled_splat`): the colour each pixel sees, not one point's.
    """
    from smplpix.hardware import use_bf16

    bf16 = use_bf16(bf16)
    from scale_render.data.packed import list_samples, read_sample
    from scale_render.scale_run import resolve_scale_run
    from smplpix.metrics import psnr, ssim
    from smplpix.raster_select import make_rasteriser
    from smplpix.runs import progress_bar
    from smplpix.train import load_renderer
    from smplpix.unet import paint

    run = Path(run)
    pair_config = load_pair_config(run)
    if datas:
        runs = scale_runs or [matching_scale_run(pair_config, data) for data in datas]
        pair_config = dataclasses.replace(pair_config, datas=list(datas), scale_runs=list(runs))
    pair_config = dataclasses.replace(
        pair_config, scale_runs=[str(resolve_scale_run(r)) for r in pair_config.scale_runs]
    )
    if size and size != pair_config.size:  # natively at another size: the points scale with the image area
        pair_config = dataclasses.replace(pair_config, size=size, density=0.0, per_patch=0)
    network, config = load_renderer(run)
    sources = []
    for scale_run, data in zip(pair_config.scale_runs, pair_config.datas):
        paths = list_samples(data, split)
        if not paths:
            raise InputError(data, f"no {split} frames")
        if max_frames:
            paths = paths[:: max(1, len(paths) // max_frames)][:max_frames]
        sources.append((scale_run, data, paths))
    large = LARGE_SPLAT * input_point_size(pair_config.size, pair_config.points_density)
    methods = METHODS + (("network_bf16",) if bf16 else ())
    sums = {m: {"psnr": 0.0, "ssim": 0.0, "psnr_masked": 0.0, "ssim_masked": 0.0} for m in methods}
    count = 0
    strip_images = []
    frames = [(scale_run, data, path) for scale_run, data, paths in sources for path in paths]
    makers: dict[tuple[str, str], PairMaker] = {}  # per run and dataset: a multi-outfit run dresses each in its outfit
    with make_rasteriser(pair_config.raster) as rasteriser, torch.no_grad():
        for i, (scale_run, data, path) in enumerate(
            progress_bar(frames, desc="eval renderer", unit="frame", disable=not progress)
        ):
            if (scale_run, data) not in makers:
                body = next(iter(makers.values())).body if makers else None
                makers[scale_run, data] = PairMaker(pair_config, scale_run, rasteriser, body=body, data=data)
            maker = makers[scale_run, data]
            sample = read_sample(path)
            views = maker.frame(
                sample,
                EVAL_AZIMUTHS,
                None,
                extra_point_sizes=(large,),
                oracle=True,
                target_supersample=target_supersample,
            )
            stack = {k: torch.stack([v[k].rgb for v in views]).permute(0, 3, 1, 2) for k in views[0]}
            masks = {k: torch.stack([v[k].mask for v in views]) for k in views[0]}
            depth = torch.stack([v["input"].depth for v in views])
            rgb_in = stack["input"].permute(0, 2, 3, 1)
            oracle_depth = torch.stack([v["oracle_input"].depth for v in views])
            outputs = {
                "network": paint(network, rgb_in, depth, masks["input"]),
                "oracle": paint(
                    network, stack["oracle_input"].permute(0, 2, 3, 1), oracle_depth, masks["oracle_input"]
                ),
                "raw_splat": stack["input"],
                "large_splat": stack[f"splat_{large:g}"],
                "pull_push": pull_push_baseline(stack["input"], masks["input"]),
            }
            if bf16:
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    outputs["network_bf16"] = paint(network, rgb_in, depth, masks["input"])
            target, body_mask = stack["target"], masks["target"]
            for name, image in outputs.items():
                for key, value in (
                    ("psnr", psnr(image, target)),
                    ("ssim", ssim(image, target)),
                    ("psnr_masked", psnr(image, target, body_mask)),
                    ("ssim_masked", ssim(image, target, body_mask)),
                ):
                    sums[name][key] += float(value.sum())
            count += len(views)
            if strip and any(i == start for start in np.cumsum([0] + [len(p) for _, _, p in sources[:-1]])):
                strip_images.append(
                    torch.cat([stack["input"][:2], outputs["pull_push"][:2], outputs["network"][:2], target[:2]], dim=3)
                )
        flicker = temporal_flicker(network, makers, pair_config, sources, split, temporal_frames, target_supersample)
    if strip and strip_images:
        save_strip(torch.cat(strip_images, dim=0), Path(strip))
    return {
        "methods": {m: {k: round(v / count, 4) for k, v in values.items()} for m, values in sums.items()},
        "temporal": flicker,
        "frames": len(frames),
        "views": len(EVAL_AZIMUTHS),
        "images": count,
        "split": split,
        "size": pair_config.size,
        "target_supersample": target_supersample,
        "run": str(run),
    }


def pull_push_baseline(rgb: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Pull-push hole filling of a splat, B×3×H×W and B×H×W → B×3×H×W. It fills the whole frame,
    so it is kept to the silhouette the network's output is kept to (2 % of the side)."""
    from smplpix.fill import pull_push
    from smplpix.unet import silhouette

    return pull_push(rgb, mask).clamp(0, 1) * silhouette(mask, max(1, round(0.02 * rgb.shape[-1])))


def temporal_flicker(
    network,
    makers: dict[tuple[str, str], "PairMaker"],
    pair_config: PairConfig,
    sources,
    split: str,
    frames: int,
    target_supersample: int = 1,
) -> dict:
    """Temporal stability on held-out sequences seen by a fixed camera: for each method, the mean
    absolute difference between consecutive frames (RGB in [0, 1], over the image) minus that of
    the ground truth's. 0: it changes as much as the scene does; above: it flickers.

    Uses the first ``frames`` consecutive frames of the first held-out sequence of every dataset.
    """
    from scale_render.data.packed import list_samples, read_sample
    from smplpix.unet import paint

    diffs: dict[str, list[float]] = {}
    for scale_run, data in zip(pair_config.scale_runs, pair_config.datas):
        maker = makers.get((scale_run, data))
        paths = list_samples(data, split)
        if maker is None or len(paths) < 2:
            continue
        sequence = read_sample(paths[0]).sequence
        clip = [read_sample(p) for p in paths[:frames]]
        clip = [sample for sample in clip if sample.sequence == sequence]
        camera = frame_camera(torch.as_tensor(clip[0].body_verts), pair_config.size, EVAL_AZIMUTHS[0])
        previous: dict[str, torch.Tensor] = {}
        for sample in clip:
            view = maker.frame(sample, None, None, cameras=[camera], target_supersample=target_supersample)[0]
            rgb, mask = view["input"].rgb[None], view["input"].mask[None]
            images = {
                "ground_truth": view["target"].rgb.permute(2, 0, 1)[None],
                "network": paint(network, rgb, view["input"].depth[None], mask),
                "raw_splat": rgb.permute(0, 3, 1, 2),
                "pull_push": pull_push_baseline(rgb.permute(0, 3, 1, 2), mask),
            }
            for name, image in images.items():
                if name in previous:
                    diffs.setdefault(name, []).append(float((image - previous[name]).abs().mean()))
                previous[name] = image
    if not diffs:
        return {}
    mean = {name: sum(v) / len(v) for name, v in diffs.items()}
    return {
        "consecutive_diff": {k: round(v, 5) for k, v in mean.items()},
        "flicker_vs_ground_truth": {
            k: round(v - mean["ground_truth"], 5) for k, v in mean.items() if k != "ground_truth"
        },
        "pairs": len(diffs["ground_truth"]),
    }


def save_strip(rows: torch.Tensor, path: Path) -> None:
    """Rows B×3×H×W' (each a horizontal strip) stacked into one PNG, written atomically."""
    from smplpix.pairs import to_uint8
    from smplpix.runs import save_image

    save_image(to_uint8(torch.cat(list(rows), dim=1).permute(1, 2, 0)).numpy(), path)


def renderer_table(result: dict) -> str:
    """A markdown table of an ``eval-renderer`` result."""
    labels = {
        "network": "network (ours)",
        "network_bf16": "network (ours), bfloat16",
        "oracle": "network on ground-truth points (oracle: SCALE's density, no SCALE error)",
        "raw_splat": "raw point splat (1 px)",
        "large_splat": f"larger splat ({LARGE_SPLAT:g} px at 256²)",
        "pull_push": "pull-push hole filling",
    }
    lines = ["| method | PSNR (dB) ↑ | SSIM ↑ | PSNR in body mask ↑ | SSIM in body mask ↑ |", "|---|---|---|---|---|"]
    for name, m in result["methods"].items():
        lines.append(
            f"| {labels.get(name, name)} | {m['psnr']:.2f} | {m['ssim']:.4f} | {m['psnr_masked']:.2f} | "
            f"{m['ssim_masked']:.4f} |"
        )
    temporal = result.get("temporal") or {}
    if temporal:
        lines += [
            "",
            f"Temporal stability (fixed camera, {temporal['pairs']} pairs of consecutive held-out frames): "
            "mean |frame t − frame t−1| minus the ground truth's (0: no flicker)",
            "",
            "| method | consecutive difference | flicker vs ground truth |",
            "|---|---|---|",
        ]
        for name, value in temporal["consecutive_diff"].items():
            extra = temporal["flicker_vs_ground_truth"].get(name)
            lines.append(f"| {labels.get(name, name)} | {value:.4f} | {'–' if extra is None else f'{extra:+.4f}'} |")
    return "\n".join(lines)
