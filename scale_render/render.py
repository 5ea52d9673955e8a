"""``scale-render render``: a motion file → an H.264 video of the clothed body.

The pipeline is a composition of plain stages, each timed: pose the body, dress it with SCALE
(:func:`scale_render.infer.dress`), colour the points for the mode, rasterise them (GL or CPU),
optionally run the neural renderer, encode. Frames stream one at a time, so memory does not
grow with the clip. The video is written to a temporary file beside the output and renamed
when complete: an interrupted render leaves nothing at the output path.

Camera: a turntable around the body (``turntable`` seconds per turn) or a fixed front view,
aimed at the pelvis, smoothed over the clip so walking clips stay in frame. Feet are put on the
floor: the clip is shifted so that the lowest body point over (a sample of) its frames is at z = 0.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from scale_render.assets import MODELS
from scale_render.errors import InputError, check_output
from scale_render.render_config import DEFAULT_OUTFIT, SPLAT_MODES, RenderConfig
from smplpix.errors import UserError

SHIPPED_RENDERER = MODELS / "renderer"
BODY_SPLAT_RADIUS = 0.007
"""Splat radius (m) of the dense surface samples drawn for the body and mesh modes."""
FRAMED_HALF_HEIGHT = 1.1
"""Half the height (m) the camera shows around the body's middle."""
STAGES = ("body", "scale", "raster", "network", "encode")
POINTS_SPLAT_SPACINGS = 4.0
"""Splat radius of the points modes, in median nearest-neighbour spacings of SCALE's points: at
2 the gaps between patches stay open and the background shows through the garment, at 6 the
print blurs (looked at on the demo clip at 384²)."""


def points_splat_radius(points: np.ndarray) -> float:
    """The splat radius (m) that draws SCALE's points (N×3, m) as a closed surface
    (:data:`POINTS_SPLAT_SPACINGS`)."""
    from scale_render.neural import median_spacing

    return POINTS_SPLAT_SPACINGS * median_spacing(points)


def scale_run_for(outfit: str | None, scale_run: str | None) -> Path:
    """The SCALE run folder to use: ``scale_run``, else the shipped model that dresses in
    ``outfit`` (None: :data:`~scale_render.render_config.DEFAULT_OUTFIT`): its own model, or the
    multi-outfit model for a blend or an outfit only it holds."""
    from scale_render.assets import shipped_model_for
    from scale_render.outfit_choice import check_outfit_flag, parse_outfit_choice

    check_outfit_flag(outfit, scale_run)
    if scale_run:
        from scale_render.scale_run import resolve_scale_run

        return resolve_scale_run(scale_run, "--scale-run")
    shipped = shipped_model_for(parse_outfit_choice(outfit or DEFAULT_OUTFIT))
    if shipped is None:  # only the default can get here unchecked: no model shipped at all
        raise InputError("--outfit", f"no shipped model for '{outfit or DEFAULT_OUTFIT}'; give a --scale-run")
    return shipped


def renderer_run_for(renderer_run: str | None) -> Path:
    run = Path(renderer_run) if renderer_run else SHIPPED_RENDERER
    if not (run / "model.safetensors").exists() and not (run / "checkpoint.safetensors").exists():
        raise InputError(run, "no renderer weights here (train one with scale-render train-renderer)")
    return run


def ground_offset(body, poses: np.ndarray, trans: np.ndarray, samples: int = 64) -> float:
    """The height to add so that the lowest body point over ``samples`` spread frames is at z = 0."""
    pick = np.unique(np.linspace(0, len(poses) - 1, min(samples, len(poses))).round().astype(int))
    lowest = float(body.pose_numpy(poses[pick], trans[pick]).vertices[..., 2].min())
    return -lowest


def grounded_clip(body, poses: np.ndarray, trans: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """A clip's pelvis positions with its feet on the floor (:func:`ground_offset`), and the
    camera's aim points (:func:`smoothed_targets`): (trans F×3, aims F×3)."""
    trans = trans.copy()
    trans[:, 2] += ground_offset(body, poses, trans)
    return trans, smoothed_targets(trans, fps)


def smoothed_targets(trans: np.ndarray, fps: float, seconds: float = 1.0) -> np.ndarray:
    """Camera aim points F×3: the pelvis, box-filtered over ``seconds`` (so the camera does not shake)."""
    width = max(1, int(round(seconds * fps)))
    padded = np.pad(trans, ((width, width), (0, 0)), mode="edge")
    kernel = np.ones(2 * width + 1) / (2 * width + 1)
    return np.stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(3)], axis=-1)


def body_camera(aim: np.ndarray, size: int, azimuth: float, elevation: float, fov_y_degrees: float = 30.0):
    """A camera on a standing body at the aim point's x, y: a 2.2 m tall view, from ``azimuth``."""
    from smplpix.camera import orbit_camera

    center = torch.tensor([aim[0], aim[1], 0.92], dtype=torch.float32)
    distance = FRAMED_HALF_HEIGHT / math.tan(math.radians(fov_y_degrees) / 2)
    return orbit_camera(center, distance, size, size, azimuth, elevation, fov_y_degrees)


def load_render_network(config: RenderConfig):
    """The renderer network of a neural render (``renderer_run``, else the shipped one), channels-last."""
    from smplpix.train import load_renderer

    network, _ = load_renderer(renderer_run_for(config.renderer_run), config.device)
    return network.to(memory_format=torch.channels_last)


def point_colors(dressed) -> torch.Tensor:
    """The colours of one dressed body's points (N×3 in [0, 1]): its own, or grey for a SCALE
    model without colour."""
    points = dressed.points[0]
    return dressed.colors[0] if dressed.colors is not None else torch.full_like(points, 0.7)


class FramePainter:
    """Turns one posed, dressed frame into the image of each mode (H×W×3 float in [0, 1]).

    ``network``: the renderer network, already loaded (default: :func:`load_render_network`
    when the config asks for neural mode).
    """

    def __init__(self, config: RenderConfig, scale_run, rasteriser, timings: dict[str, float], network=None):
        from scale_render.infer import patch_palette

        self.config = config
        self.scale_run = scale_run
        self.body = scale_run.body
        self.rasteriser = rasteriser
        self.timings = timings
        self.palette = patch_palette(scale_run.num_patches)
        if "mesh" in config.modes:
            from scale_render.infer import require_open3d

            require_open3d("--mode mesh")
        self.network = network
        if self.network is None and "neural" in config.modes:
            self.network = load_render_network(config)
        from scale_render.neural import native_density

        self.neural_size = config.neural_size
        self.density = 1.0 if config.neural_size else native_density(config.size)
        self.per_patch = max(1, round(scale_run.patch_points * self.density))
        self.body_samples = None
        self.last_joints: torch.Tensor | None = None  # 24×3 of the last painted frame (the viewer picks them)
        self.point_radius: float | None = None  # from the first frame's point spacing, then fixed (no flicker)
        self.point_scale = 1.0  # the splat radius of the points modes, times point_radius
        self.background = (0.0, 0.0, 0.0)  # empty pixels of the splat modes

    def _time(self, stage: str, started: float) -> float:
        now = time.perf_counter()
        self.timings[stage] = self.timings.get(stage, 0.0) + now - started
        return now

    def pose_and_dress(self, pose: np.ndarray, trans: np.ndarray, dress: bool = True):
        """One frame posed (and, with ``dress``, dressed by SCALE): (posed body, dressed or None)."""
        started = time.perf_counter()
        posed = self.body.pose_numpy(pose[None], trans[None])
        self.last_joints = posed.joints[0]
        started = self._time("body", started)
        if not dress:
            return posed, None
        dressed = self.dress(posed)
        self._time("scale", started)
        if self.point_radius is None:
            self.point_radius = points_splat_radius(dressed.points[0].numpy())
        return posed, dressed

    def splat(self, mode: str, posed, dressed, camera) -> tuple[torch.Tensor, torch.Tensor, float]:
        """What a splat mode (:data:`SPLAT_MODES`) draws of a frame: (points N×3, colours N×3 in
        [0, 1], splat radius in m)."""
        if mode == "body":
            points, colors = self._body_points(posed.vertices[0], camera)
            return points, colors, BODY_SPLAT_RADIUS * self.point_scale
        points = dressed.points[0]
        if mode == "points":
            colors = point_colors(dressed)
        elif mode == "normals":
            if dressed.normals is None:
                raise InputError("--mode normals", "this SCALE model predicts no normals")
            colors = ((dressed.normals[0] @ camera.R.T) * torch.tensor([1.0, -1.0, -1.0]) + 1) / 2
        elif mode == "patches":
            colors = self.palette[dressed.patch_index]
        else:
            raise ValueError(f"{mode} is not a splat mode ({', '.join(SPLAT_MODES)})")
        return points, colors, self.point_radius * self.point_scale

    def paint(
        self, pose: np.ndarray, trans: np.ndarray, camera, modes: list[str] | None = None
    ) -> dict[str, torch.Tensor]:
        """The image of each of ``modes`` (default: the config's; any of them) of one frame."""
        from scale_render.neural import input_point_size
        from smplpix.unet import paint

        modes = modes or self.config.modes
        images: dict[str, torch.Tensor] = {}
        posed, dressed = self.pose_and_dress(pose, trans, dress=any(m != "body" for m in modes))
        started = time.perf_counter()
        for mode in modes:
            if mode in SPLAT_MODES:
                points, colors, radius = self.splat(mode, posed, dressed, camera)
                images[mode] = self.rasteriser.rasterise(
                    points, colors, camera, radius_m=radius, background=self.background
                ).rgb
                started = self._time("raster", started)
                continue
            points = dressed.points[0]
            colors = point_colors(dressed)
            if mode == "neural":
                # natively, the splat has the density the network was trained on at any size (its
                # receptive field is fixed in pixels); with neural_size it paints small and is upsampled
                work = (
                    camera.resized(self.neural_size, self.neural_size)
                    if self.neural_size and self.neural_size < camera.width
                    else camera
                )
                splat = self.rasteriser.rasterise(points, colors, work, input_point_size(work.width, self.density))
                started = self._time("raster", started)
                with (
                    torch.no_grad(),
                    torch.autocast(self.config.device.split(":")[0], dtype=torch.bfloat16, enabled=self.config.bf16),
                ):
                    out = paint(self.network, splat.rgb[None], splat.depth[None], splat.mask[None]).float()
                if work is not camera:
                    out = torch.nn.functional.interpolate(
                        out, size=(camera.height, camera.width), mode="bilinear", align_corners=False
                    )
                images[mode] = out[0].permute(1, 2, 0).clamp(0, 1).cpu()
                started = self._time("network", started)
            elif mode == "mesh":
                normals = dressed.normals[0] if dressed.normals is not None else None
                images[mode] = self._mesh_image(points, normals, colors, camera)
                started = self._time("raster", started)
        return images

    def dress(self, posed):
        """SCALE's points of one posed body (:class:`~scale_render.infer.DressedBodies`), at the
        painter's density. The viewer overrides it to answer frames it has seen from a cache."""
        return self.scale_run.dress_posed(posed, per_patch=self.per_patch, bf16=self.config.bf16)

    def _body_points(self, vertices: torch.Tensor, camera) -> tuple[torch.Tensor, torch.Tensor]:
        from scale_render.geometry import sample_surface
        from scale_render.viz import SKIN, shaded_surface_points

        faces = self.body.surface_faces
        if self.body_samples is None:  # the same surface samples every frame: no flicker
            self.body_samples = sample_surface(self.body.rest_vertices, faces, 60_000, torch.Generator().manual_seed(0))
        return shaded_surface_points(vertices, faces, self.body_samples, SKIN, camera)

    def _mesh_image(self, points, normals, colors, camera) -> torch.Tensor:
        from scale_render.geometry import sample_surface
        from scale_render.infer import poisson_mesh
        from scale_render.viz import shaded_surface_points

        if normals is None:
            raise InputError("--mode mesh", "this SCALE model predicts no normals; Poisson meshing needs them")
        mesh = poisson_mesh(points.numpy(), normals.numpy(), colors.numpy(), depth=7)
        vertices = torch.as_tensor(np.asarray(mesh.vertices), dtype=torch.float32)
        faces = torch.as_tensor(np.asarray(mesh.triangles), dtype=torch.long)
        vertex_colors = torch.as_tensor(np.asarray(mesh.vertex_colors), dtype=torch.float32)
        samples = sample_surface(vertices, faces, 150_000, torch.Generator().manual_seed(0))
        surface, shaded = shaded_surface_points(vertices, faces, samples, vertex_colors, camera)
        return self.rasteriser.rasterise(surface, shaded, camera, radius_m=BODY_SPLAT_RADIUS).rgb


def to_uint8(image: torch.Tensor) -> np.ndarray:
    """[0, 1] floats → a uint8 NumPy image (:func:`smplpix.pairs.to_uint8`, for PIL and video)."""
    from smplpix.pairs import to_uint8 as tensor_uint8

    return tensor_uint8(image).numpy()


def side_by_side(images: dict[str, torch.Tensor]) -> np.ndarray:
    """One frame (uint8) of the images of several modes, left to right, each labelled when more than one."""
    tiles = [to_uint8(image) for image in images.values()]
    if len(tiles) > 1:
        tiles = [label(tile, mode) for tile, mode in zip(tiles, images)]
    return np.concatenate(tiles, axis=1)


def label(image: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` in the top-left corner (for --grid), in letters that grow with the image.

    Pillow's built-in font has no superscripts: write "256 px", not "256²".
    """
    from PIL import Image, ImageDraw, ImageFont

    picture = Image.fromarray(image)
    font = ImageFont.load_default(size=max(10, image.shape[0] // 32))
    ImageDraw.Draw(picture).text((6, 4), text, fill=(235, 235, 235), font=font)
    return np.asarray(picture)


class VideoWriter:
    """H.264 MP4 through imageio-ffmpeg into a temporary file, renamed into place by :meth:`close`."""

    def __init__(self, path: Path, fps: float):
        import imageio.v2 as imageio

        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
        self.writer = imageio.get_writer(
            str(self.tmp),
            format="FFMPEG",
            mode="I",
            fps=fps,
            codec="libx264",
            quality=8,
            pixelformat="yuv420p",
            macro_block_size=16,
            ffmpeg_log_level="error",
        )

    def append(self, frame: np.ndarray) -> None:
        self.writer.append_data(frame)

    def close(self) -> None:
        self.writer.close()
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        try:
            self.writer.close()
        finally:
            self.tmp.unlink(missing_ok=True)


def load_render_scale_run(outfit: str | None, scale_run: str | None, device: str = "cpu"):
    """The SCALE model to render (``scale_run``, else the shipped ``outfit``), with its body;
    a multi-outfit ``scale_run`` dresses in ``outfit``, an outfit's name or a blend (None: its first)."""
    from scale_render.scale_run import load_scale_run

    run = load_scale_run(scale_run_for(outfit, scale_run), device=device)
    return run.with_outfit(outfit)


def render_motion(config: RenderConfig, progress: bool = True, scale_run=None, keep: int = 0) -> dict:
    """Render ``config.motion``; returns frames, seconds, fps and the time of each stage per frame.

    ``scale_run``: the loaded :class:`~scale_render.scale_run.ScaleRun` to share between calls
    (default: :func:`load_render_scale_run`). With ``keep`` = N, the result also holds N evenly
    spread frames (``kept``: (index, H×W×3 uint8)).
    """
    from scale_render.motion import load_motion
    from smplpix.raster_select import make_rasteriser
    from smplpix.runs import progress_bar, save_image

    for out in config.videos_out():
        check_output(out, "--out")
    if config.frames_dir:
        check_output(config.frames_dir, "--frames-dir", folder=True)
    from smplpix.hardware import use_bf16

    config = dataclasses.replace(config, bf16=use_bf16(config.bf16, config.device))
    motion = load_motion(config.motion, fps=config.fps)  # a bad file is refused before any model loads
    start, stop = config.frames or (0, motion.num_frames)
    if not (0 <= start < stop <= motion.num_frames):
        raise InputError(
            "--frames", f"expected START:END within 0:{motion.num_frames} (at {config.fps:g} fps), got {start}:{stop}"
        )
    # the renderer first: a damaged renderer run is refused before the SCALE model and body load
    network = load_render_network(config) if "neural" in config.modes else None
    scale_run = scale_run or load_render_scale_run(config.outfit, config.scale_run, config.device)
    body = scale_run.body
    poses = motion.poses[start:stop]
    trans, aims = grounded_clip(body, poses, motion.trans[start:stop], config.fps)
    timings: dict[str, float] = {s: 0.0 for s in STAGES}
    frames_dir = Path(config.frames_dir) if config.frames_dir else None
    outputs = config.outputs()
    writers: list[VideoWriter | None] = [None] * len(outputs)
    kept_at = set(np.linspace(0, stop - start - 1, keep).round().astype(int).tolist()) if keep else set()
    kept: list[tuple[int, np.ndarray]] = []
    began = time.perf_counter()
    try:
        writers = [VideoWriter(Path(out), config.fps) if out else None for _, out in outputs]
        with make_rasteriser(config.raster) as rasteriser:
            painter = FramePainter(config, scale_run, rasteriser, timings, network)
            bar = progress_bar(
                range(stop - start),
                desc=f"render {Path(config.motion).name}",
                unit="frame",
                disable=not progress,
            )
            for i in bar:
                azimuth = 360.0 * (i / config.fps) / config.turntable if config.turntable else 0.0
                camera = body_camera(aims[i], config.size, azimuth, config.elevation)
                images = painter.paint(poses[i], trans[i], camera)
                started = time.perf_counter()
                for index, ((modes, _), writer) in enumerate(zip(outputs, writers)):
                    frame = side_by_side({m: images[m] for m in modes})
                    if index == 0 and i in kept_at:
                        kept.append((start + i, frame))
                    if writer:
                        writer.append(frame)
                    if frames_dir:
                        suffix = f"_{modes[0]}" if len(outputs) > 1 else ""
                        save_image(frame, frames_dir / f"frame_{start + i:05d}{suffix}.png")
                timings["encode"] += time.perf_counter() - started
        for writer in writers:
            if writer:
                writer.close()
    except BaseException:
        for writer in writers:
            if writer:
                writer.abort()
        raise
    seconds = time.perf_counter() - began
    frames = stop - start
    return {
        "frames": frames,
        "seconds": round(seconds, 2),
        "fps": round(frames / seconds, 3),
        "outs": config.videos_out(),
        "stages_ms": {k: round(1000 * v / frames, 2) for k, v in timings.items()},
        "config": dataclasses.asdict(config),
        "kept": kept,
    }


def finished_video(path: Path, frames: int | None = None) -> bool:
    """Whether ``path`` holds a video a render finished: an MP4 (its ``ftyp`` box first) that
    decodes to ``frames`` frames (when given). The writer renames only complete files into
    place; an empty, foreign, damaged or shorter file there is redone."""
    try:
        with open(path, "rb") as f:
            head = f.read(12)
    except OSError:
        return False
    if len(head) < 8 or head[4:8] != b"ftyp":
        return False
    if frames is None:
        return True
    import imageio_ffmpeg

    try:
        decoded, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
    except (RuntimeError, OSError):  # ffmpeg could not decode it
        return False
    return decoded == frames


def clip_frames(config: RenderConfig) -> int:
    """How many frames rendering ``config`` makes (its motion at its fps, within its range)."""
    from scale_render.motion import load_motion

    total = load_motion(config.motion, fps=config.fps).num_frames
    start, stop = config.frames or (0, total)
    return max(0, min(stop, total) - start)


def render_batch(motions_dir: str | Path, out_dir: str | Path, base: RenderConfig, progress: bool = True) -> dict:
    """Render every motion file of a folder to ``out_dir/<name>.mp4``, skipping finished ones.

    Under ``torchrun`` (RANK / WORLD_SIZE in the environment) rank r takes the files whose
    position in the sorted list is r modulo the world size; no process group is needed.
    """
    from scale_render.motion.io import MOTION_SUFFIXES

    motions_dir, out_dir = Path(motions_dir), Path(out_dir)
    if not motions_dir.is_dir():
        raise InputError(motions_dir, "not a folder of motion files")
    files = sorted(p for p in motions_dir.iterdir() if p.suffix.lower() in MOTION_SUFFIXES)
    if not files:
        raise InputError(motions_dir, f"no motion files ({', '.join(MOTION_SUFFIXES)})")
    rank, world = int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))
    mine = files[rank::world]
    scale_run = load_render_scale_run(base.outfit, base.scale_run, base.device)  # once for the batch
    done, skipped, failed = [], [], {}
    for path in mine:
        target = out_dir / f"{path.stem}.mp4"
        config = dataclasses.replace(base, motion=str(path), out=str(target), frames_dir=None)
        try:
            if target.exists() and finished_video(target, clip_frames(config)):
                skipped.append(path.name)
                continue
            render_motion(config, progress=progress, scale_run=scale_run)
        except Exception as err:  # one bad file, whatever is wrong with it, does not stop the batch
            reason = str(err) if isinstance(err, UserError) else f"{type(err).__name__}: {err}"
            print(f"render-batch: failed {path.name}: {' '.join(reason.split())}", flush=True)
            failed[path.name] = " ".join(reason.split())
            continue
        done.append(path.name)
    return {"rank": rank, "world_size": world, "rendered": done, "skipped": skipped, "failed": failed}


def batch_table(result: dict) -> str:
    """The summary of :func:`render_batch`: one row per motion file (done, skipped, failed + why)."""
    rows = [(name, "rendered", "") for name in result["rendered"]]
    rows += [(name, "already done", "") for name in result["skipped"]]
    rows += [(name, "failed", reason) for name, reason in result["failed"].items()]
    width = max([len("file")] + [len(name) for name, _, _ in rows])
    lines = [f"{'file'.ljust(width)}  {'status':<12}  reason"]
    lines += [f"{name.ljust(width)}  {status:<12}  {reason}".rstrip() for name, status, reason in sorted(rows)]
    return "\n".join(lines)
