"""``scale-render``: one sub-command per user job. Parsing and messages only; the work is elsewhere."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from scale_render.errors import InputError
from scale_render.render_config import FPS_RANGE, MAX_SIZE, MIN_SIZE, TURNTABLE_RANGE
from smplpix.runs.config import LOOP_LIMITS


def _add_body_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--body", default="anny", choices=["anny", "smpl"], help="body model (default: anny, embedded)")
    parser.add_argument("--smpl-model", metavar="PATH", help="your SMPL model file (.pkl or .npz) for --body smpl")
    parser.add_argument(
        "--phenotype",
        metavar="K=V,...",
        default="",
        help="Anny phenotype values in [0,1], e.g. gender=1,height=0.7 (default: all 0.5)",
    )


def _parse_phenotype(text: str) -> dict[str, float]:
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            values[key.strip()] = float(value)
        except ValueError:
            raise InputError("--phenotype", f"expected NAME=VALUE pairs separated by commas, got '{item}'") from None
    return values


def _load_body(args):
    from scale_render.body import load_body

    return load_body(args.body, args.smpl_model, _parse_phenotype(args.phenotype))


def cmd_body_info(args) -> int:
    from scale_render.uv.info import body_info_text

    body = _load_body(args)
    print(body_info_text(body, args.uv_res, args.atlas))
    return 0


def cmd_motion_info(args) -> int:
    from scale_render.motion import describe_motion, load_motion

    print(describe_motion(load_motion(args.file, fps=args.fps)))
    return 0


def cmd_preview(args) -> int:
    from scale_render.motion import load_motion
    from scale_render.viz import motion_contact_sheet
    from smplpix.runs import save_image

    motion = load_motion(args.motion, fps=None)
    body = _load_body(args)
    sheet = motion_contact_sheet(body, motion, num_frames=args.frames)
    save_image(sheet, Path(args.out))
    print(f"wrote {args.out}")
    return 0


def cmd_demo(args) -> int:
    import time

    from scale_render.assets import DEFAULT_MOTION
    from scale_render.render import load_render_scale_run, render_motion
    from scale_render.render_config import DEFAULT_OUTFIT, RenderConfig
    from scale_render.viz import contact_sheet
    from smplpix.runs import save_image

    began = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frames = _frame_range(args.frames)
    common = dict(motion=str(DEFAULT_MOTION), outfit=DEFAULT_OUTFIT, frames=frames, raster=args.raster)
    scale_run = load_render_scale_run(DEFAULT_OUTFIT, None)
    print(
        f"demo: the shipped '{DEFAULT_OUTFIT}' SCALE model and neural renderer on {DEFAULT_MOTION.name} "
        "(CMU 131_01, start walk stop)"
    )
    videos = [out / "neural_turntable.mp4", out / "points.mp4"]
    result = render_motion(  # one SCALE pass per frame feeds both videos
        RenderConfig(outs=[str(v) for v in videos], modes=["neural", "points"], size=args.size, **common),
        scale_run=scale_run,
        keep=8,
    )
    sheet = contact_sheet(
        [image for _, image in result["kept"]],
        [f"frame {i}" for i, _ in result["kept"]],
        columns=4,
        title=f"scale-render demo: {DEFAULT_MOTION.name}, neural renderer",
    )
    save_image(sheet, out / "contact_sheet.png")
    stages = ", ".join(f"{k} {v:.0f}" for k, v in result["stages_ms"].items())
    print(
        f"demo: wrote {videos[0]} and {videos[1]} ({result['frames']} frames each, {result['fps']} frames/s; "
        f"ms per frame: {stages}) and {out / 'contact_sheet.png'} in {time.perf_counter() - began:.0f} s"
    )
    return 0


def cmd_synth(args) -> int:
    from scale_render.synth.config import SynthConfig
    from scale_render.synth.dataset import generate

    config = SynthConfig(
        outfit=args.outfit,
        out=args.out,
        motions=args.motion or [],
        procedural=args.procedural,
        points=args.points,
        uv_res=args.uv_res,
        frames_per_seq=args.frames_per_seq,
        fps=args.fps,
        seed=args.seed,
        scanner=not args.all_surfaces,
    )
    summary = generate(config)
    print(
        f"synth: {summary['written']} new frames, {summary['total']} in all, in {config.out}"
        + (f" ({summary['frames_per_second']} frames/s)" if summary.get("frames_per_second") else "")
    )
    return 0


def cmd_show_data(args) -> int:
    from scale_render.data.show import data_contact_sheet
    from smplpix.runs import save_image

    save_image(data_contact_sheet(args.data, args.frames), Path(args.out))
    print(f"wrote {args.out}")
    return 0


def cmd_prepare(args) -> int:
    from scale_render.data.prepare import prepare_scans

    summary = prepare_scans(
        args.scans,
        args.poses,
        args.out,
        uv_res=args.uv_res,
        num_points=args.points,
        seed=args.seed,
        test_fraction=args.test_fraction,
        progress=not args.quiet,
    )
    print(
        f"prepared {args.out}: {summary['frames']['train']} train / {summary['frames']['test']} test frames "
        f"in {len(summary['sequences'])} sequence(s); {summary['written']} written, {summary['skipped']} already "
        f"there, {summary['moved']} moved between splits, {len(summary['warnings'])} warning(s)"
    )
    return 0


def _config_overrides(args, keys: tuple[str, ...]) -> dict:
    """Values of ``--config FILE`` (JSON), then the command-line options among ``keys`` that were given."""
    import json

    overrides: dict = {}
    if args.config:
        try:
            overrides = json.loads(Path(args.config).read_text())
        except FileNotFoundError:
            raise InputError(args.config, "config file not found") from None
        except json.JSONDecodeError as err:
            raise InputError(args.config, f"not valid JSON ({err})") from None
    overrides.update({key: getattr(args, key) for key in keys if getattr(args, key) is not None})
    return overrides


def _write_json(path: str | None, result: dict) -> None:
    """``--json``: the result, written atomically (when a path was given)."""
    import json

    from smplpix.runs import atomic_write_text

    if path:
        atomic_write_text(Path(path), json.dumps(result, indent=2))


def cmd_train(args) -> int:
    from scale_render.config import data_folders, make_config
    from scale_render.train import train
    from smplpix.runs import LOOP_FLAGS

    overrides = _config_overrides(args, ("data", "out", "init_from", "eval_data", *LOOP_FLAGS))
    if args.color:
        overrides["model"] = {**overrides.get("model", {}), "color": args.color}
    if args.outfit_codes and not args.resume:  # one dataset, yet codes: a base for fit-outfit
        from scale_render.data.packed import read_meta
        from scale_render.train import run_outfits

        datas = data_folders(overrides.get("data", []))
        overrides["model"] = {
            **overrides.get("model", {}),
            "outfits": run_outfits(datas, [read_meta(d) for d in datas]),
        }
    if args.resume:  # the run's config.json, not the preset: only what a resume may change is applied
        from scale_render.config import config_from_dict, upgrade_config_dict
        from smplpix.runs import resumed_settings

        if args.preset:
            print(f"train: --resume keeps the run's settings; --preset {args.preset} is not used", flush=True)
        given = {k: v for k, v in overrides.items() if k != "out"}
        config = config_from_dict(resumed_settings(Path(args.out), given, upgrade_config_dict))
    else:
        config = make_config(args.preset or "paper", overrides)
    summary = train(config, resume=args.resume)
    print(f"train: finished at step {summary.get('step')}; run in {config.out}")
    return 0


def cmd_eval(args) -> int:
    from scale_render.evaluate import evaluate_run

    result = evaluate_run(
        args.run,
        args.data,
        args.split,
        args.seeds,
        device=args.device,
        bf16=args.bf16,
        outfit=args.outfit,
        adaptive=args.adaptive,
    )
    spread = ", spread by patch area" if args.adaptive else ""
    frames = f"{result['frames']} {args.split} frames × {result['seeds']} seeds"
    print(f"{frames}, {result['points_per_frame']} points each{spread}")
    print(f"Chamfer-L2   {result['chamfer_l2_1e4']:.3f} ×1e-4 m²")
    if "normal_diff_1e1" in result:
        print(f"normal diff  {result['normal_diff_1e1']:.3f} ×1e-1")
    if "color_l1" in result:
        print(f"colour L1    {result['color_l1']:.4f}")
    _write_json(args.json, result)
    return 0


def cmd_fit_outfit(args) -> int:
    from scale_render.train import fit_outfit_config, train
    from smplpix.runs import LOOP_FLAGS

    overrides = {k: getattr(args, k) for k in ("eval_data", *LOOP_FLAGS) if getattr(args, k) is not None}
    if args.resume:  # the fit's own config.json: only what a resume may change is applied
        from scale_render.config import config_from_dict
        from smplpix.runs import resumed_settings

        config = config_from_dict(resumed_settings(Path(args.out), overrides))
    else:
        if not (args.run and args.data and args.name):
            raise InputError("fit-outfit", "--run, --data and --name are needed to start a fit")
        config = fit_outfit_config(args.run, args.data, args.name, args.out, overrides)
    summary = train(config, resume=args.resume)
    print(
        f"fit-outfit: '{config.fit_outfit}' fitted to {config.data[0]}, finished at step {summary.get('step')}; "
        f"run in {config.out} (outfits: {', '.join(config.model.outfits)})"
    )
    return 0


def cmd_train_renderer(args) -> int:
    from scale_render.neural import PairConfig, train_renderer_run
    from smplpix.runs import LOOP_FLAGS

    overrides = _config_overrides(args, ("crop", *LOOP_FLAGS))
    if args.init_from:
        from scale_render.render import renderer_run_for

        overrides["init_from"] = str(renderer_run_for(None if args.init_from == "shipped" else args.init_from))
    if args.smplpix_size:
        overrides["network"] = {
            **overrides.get("network", {}),
            "width": 32,
            "levels": 5,
            "max_width": 512,
            "prefill": False,
        }
    pair_config = None
    if not args.resume:
        if not (args.scale_run and args.data):
            raise InputError("train-renderer", "--scale-run and --data are needed to start a run")
        pair_config = PairConfig(
            scale_runs=args.scale_run,
            datas=args.data,
            size=args.size,
            views=args.views,
            frame_step=args.frame_step,
            color_source=args.color_source,
            raster=args.raster,
        )
    summary = train_renderer_run(pair_config, args.out, overrides, resume=args.resume)
    print(f"train-renderer: finished at step {summary.get('step')}; run in {args.out}")
    return 0


def cmd_eval_renderer(args) -> int:
    from scale_render.neural import evaluate_renderer, renderer_table

    result = evaluate_renderer(
        args.run,
        args.data,
        args.scale_run,
        args.split,
        max_frames=args.max_frames,
        strip=args.strip,
        bf16=args.bf16,
        size=args.size,
        target_supersample=args.target_supersample,
    )
    print(f"{result['frames']} {args.split} frames × {result['views']} held-out views at {result['size']}²")
    print(renderer_table(result))
    _write_json(args.json, result)
    return 0


def _render_config(args, motion: str, outs: list[str] | None):
    """The render of ``motion`` the flags ask for: ``--grid`` (or one mode) into one video, else
    one video per ``--mode``."""
    from scale_render.render_config import RenderConfig

    if args.grid and len(args.mode) > 1:
        raise InputError("--grid", "give the modes of a grid with --grid alone (not with several --mode)")
    modes = args.grid or args.mode
    one_video = args.grid or len(modes) == 1
    if one_video and outs and len(outs) > 1:
        raise InputError("--out", f"expected one video for {' '.join(modes)}, got {len(outs)}")
    return RenderConfig(
        motion=motion,
        out=outs[0] if one_video and outs else None,
        outs=None if one_video else outs or [],
        outfit=args.outfit,
        scale_run=args.scale_run,
        renderer_run=args.renderer_run,
        modes=modes,
        size=args.size,
        fps=args.fps,
        turntable=0.0 if args.camera == "fixed" else args.turntable,
        frames=_frame_range(getattr(args, "frames", None)),
        raster=args.raster,
        frames_dir=getattr(args, "frames_dir", None),
        device=args.device,
        bf16=args.bf16,
        neural_size=args.neural_size,
    )


def cmd_render_batch(args) -> int:
    from scale_render.render import batch_table, render_batch

    if len(args.mode) > 1:
        raise InputError("--mode", "render-batch writes one video per motion: give one mode, or several with --grid")
    base = _render_config(args, motion="", outs=[str(Path(args.out) / "placeholder.mp4")])
    result = render_batch(args.motions, args.out, base)
    print(batch_table(result))
    print(
        f"render-batch (rank {result['rank']} of {result['world_size']}): rendered {len(result['rendered'])}, "
        f"already done {len(result['skipped'])}, failed {len(result['failed'])} → {args.out}"
    )
    return 1 if result["failed"] else 0


def cmd_render(args) -> int:
    from scale_render.render import render_motion

    config = _render_config(args, args.motion, args.out)
    result = render_motion(config)
    where = " ".join(config.videos_out()) or config.frames_dir
    stages = ", ".join(f"{k} {v:.0f}" for k, v in result["stages_ms"].items())
    print(f"render: {result['frames']} frames in {result['seconds']} s ({result['fps']} fps) → {where}")
    print(f"  ms per frame: {stages}")
    return 0


def _frame_range(text: str | None) -> tuple[int, int] | None:
    if not text:
        return None
    start, sep, stop = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return int(start or 0), int(stop)
    except ValueError:
        raise InputError("--frames", f"expected START:END (e.g. 0:30), got '{text}'") from None


def cmd_infer(args) -> int:
    from scale_render.infer import infer_motion

    summary = infer_motion(
        args.run,
        args.motion,
        args.out,
        per_patch=args.per_patch,
        points=args.points,
        adaptive=args.adaptive,
        patch_colors=args.patch_colors,
        mesh=args.mesh,
        frames=_frame_range(args.frames),
        fps=args.fps,
        outfit=args.outfit,
    )
    print(f"infer: {summary['frames']} frames of {summary['points_per_frame']} points in {summary['out']}")
    return 0


def cmd_bench(args) -> int:
    if args.threads is not None and args.threads < 0:
        raise InputError("--threads", f"expected 0 (all cores) or a positive count, got {args.threads}")
    if args.what == "render":
        return _bench_render(args)
    if args.what == "pipeline":
        return _bench_pipeline(args)
    from scale_render.bench import bench_scale

    result = bench_scale(threads=args.threads)
    print(
        f"SCALE inference (paper size, {result['points']} points, decoder kernel: {result['decoder_kernel']}): "
        f"{result['ms_per_frame']} ms/frame fp32, "
        + (f"{result['bf16_ms_per_frame']} ms bf16" if result["bf16_ms_per_frame"] else f"bf16 {result['bf16']}")
    )
    print(
        f"  {result['gflop_per_frame']} GFLOP/frame, matmul {result['matmul_gflops']} GFLOP/s measured now, "
        f"floor {result['floor_ms']} ms, ratio {result['ratio_to_floor']}"
    )
    print(
        f"  official SCALE network in this run: {result['reference_ms_per_frame']} ms/frame → "
        f"{result['speedup_vs_reference']:.2f}× faster; "
        "against the 181 ms reported for the official code (docs/bench.md): "
        f"{181.0 / result['ms_per_frame']:.2f}×"
    )
    print(
        f"training step, batch {result['train_batch']}: {result['train_step_ms']} ms "
        f"(forward {result['train_forward_ms']}, "
        f"loss {result['train_loss_ms']} of which nearest neighbours {result['train_nn_ms']} = "
        f"{100 * result['nn_share']:.1f} % of the step, backward and update {result['train_backward_ms']})"
    )
    print(
        f"  official network's forward + backward in this run: {result['reference_train_step_ms']} ms → "
        f"{result['train_speedup_vs_reference']:.2f}× faster per sample; "
        "against the 4,100 ms reported for it (docs/bench.md): "
        f"{4100 / result['train_step_ms']:.2f}×"
    )
    _write_json(args.json, result)
    return 0


def _bench_pipeline(args) -> int:
    from scale_render.bench import bench_pipeline

    result = bench_pipeline(threads=args.threads)
    for key, target in result["targets"].items():
        print(f"{key}: {result[key]} (target ≥ {target})")
    print(f"points_fps_256: {result['points_fps_256']}")
    peer = result["peer"]
    print(
        f"neural frame at 512²: ours {1000 / result['neural_fps_512']:.0f} ms; the research code's networks in this "
        f"run {peer['ms_per_frame']:.0f} ms (official SCALE {peer['scale_ms']:.0f} + SMPLpix-size UNet "
        f"{peer['unet_ms']:.0f} + shared stages {peer['shared_ms']:.0f}) → {result['speedup_512_vs_peer']}× faster; "
        f"painted at 256² and enlarged (--neural-size 256) {1000 / result['neural_fps_512_fast']:.0f} ms → "
        f"{result['speedup_512_fast_vs_peer']}× faster"
    )
    for name, run in result["runs"].items():
        print(f"  {name}: " + ", ".join(f"{k} {v:.0f}" for k, v in run["stages_ms"].items()) + " ms per frame")
    _write_json(args.json, result)
    return 0


def _bench_render(args) -> int:
    from scale_render.bench import bench_render

    result = bench_render(threads=args.threads, renderer_run=args.renderer_run)
    for kind, figures in result["raster"].items():
        print(
            f"raster {kind}: "
            + ", ".join(f"{k[3:]} {v} ms" if k.startswith("ms_") else f"{k}: {v}" for k, v in figures.items())
        )
    n, ref = result["network"], result["network"]["smplpix_size"]
    print(
        f"network ({n['params_m']} M params): 256² {n['ms_256']} ms (bf16 {n['bf16_ms_256']}), 512² {n['ms_512']} ms "
        f"(bf16 {n['bf16_ms_512']}); {n['gflop_512']} GFLOP at 512², conv {n['conv_gflops']} GFLOP/s measured now, "
        f"ratio to floor {n['ratio_to_floor']}"
    )
    print(
        f"SMPLpix-size network ({ref['params_m']} M params) here: 256² {ref['ms_256']} ms, 512² {ref['ms_512']} ms; "
        f"ours is {ref['ms_512'] / n['ms_512']:.1f}× faster at 512², "
        f"{n['speedup_512_vs_official_smplpix']}× faster than the official SMPLpix's 1,100 ms"
    )
    _write_json(args.json, result)
    return 0


def _config_help(cls, indent: str = "  ") -> str:
    """The fields of a config dataclass with their defaults, for --help."""
    import dataclasses

    lines = []
    for f in dataclasses.fields(cls):
        default = (
            f.default
            if f.default is not dataclasses.MISSING
            else (f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        )
        if dataclasses.is_dataclass(default):
            lines.append(f"{indent}{f.name}:")
            lines.append(_config_help(type(default), indent + "  "))
        else:
            lines.append(f"{indent}{f.name} = {default!r}")
    return "\n".join(lines)


def _add_plugin_commands(sub) -> None:
    """Subcommands other packages register under the ``scale_render.commands`` entry point (the viewer's ``view``)."""
    from importlib.metadata import entry_points

    for entry in entry_points(group="scale_render.commands"):
        entry.load()(sub)


def _add_training_options(p) -> None:
    """The loop options both trainers take, one per :class:`~smplpix.runs.LoopConfig` field (each
    overrides the config value of the same name), plus ``--resume``."""
    import dataclasses
    import typing

    from smplpix.runs.config import LOOP_FLAGS, LR_SCHEDULES, LoopConfig

    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    kinds = typing.get_type_hints(LoopConfig)
    choices = {"device": ["cpu", "cuda"], "lr_schedule": list(LR_SCHEDULES)}
    for spec in dataclasses.fields(LoopConfig):
        if spec.name in LOOP_FLAGS:
            p.add_argument(
                "--" + spec.name.replace("_", "-"),
                type=kinds[spec.name],
                choices=choices.get(spec.name),
                help=spec.metadata["help"],
            )


def _add_render_options(p) -> None:
    from scale_render.render_config import DEFAULT_OUTFIT, MODES

    p.add_argument(
        "--outfit",
        help=f"shipped outfit to dress in (default: {DEFAULT_OUTFIT}): its own model, else the shipped multi-outfit "
        "model's; a blend A:0.5,B:0.5 of the multi-outfit model's outfits; with --scale-run, "
        "that run's outfit or blend (default: its first)",
    )
    p.add_argument(
        "--scale-run",
        help="a SCALE run folder instead of a shipped outfit (multi_outfit: the shipped multi-outfit model)",
    )
    p.add_argument("--renderer-run", help="a renderer run folder (default: the shipped renderer)")
    p.add_argument(
        "--mode",
        nargs="+",
        default=["neural"],
        choices=MODES,
        metavar="MODE",
        help=f"what to draw ({', '.join(MODES)}); several modes with one --out each share one SCALE pass",
    )
    p.add_argument("--grid", nargs="+", choices=MODES, metavar="MODE", help="several modes side by side in one video")
    p.add_argument("--size", type=int, default=512, help="image side in pixels")
    p.add_argument(
        "--neural-size",
        type=int,
        default=0,
        metavar="N",
        help="the fast path: the network paints at N² on SCALE's own points, then upsampled "
        "(0: natively at --size, on points upsampled with the image area)",
    )
    p.add_argument("--fps", type=float, default=30.0, help="video frame rate (the motion is resampled)")
    p.add_argument("--turntable", type=float, default=8.0, metavar="SECONDS_PER_TURN", help="camera orbit speed")
    p.add_argument("--camera", choices=["turntable", "fixed"], default="turntable", help="orbit, or a fixed front view")
    p.add_argument("--raster", default="auto", choices=["auto", "gl", "cpu"], help="point rasteriser")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument(
        "--bf16",
        action="store_true",
        help="run SCALE and the renderer network in bfloat16 (about 2× faster on CPUs with AMX or "
        "AVX-512 bf16; see docs/bench.md for its accuracy)",
    )


class Number:
    """An argparse type for a numeric flag: a finite ``kind`` (int or float) in [low, high],
    else one line naming the flag, the range and the value (before anything heavy loads)."""

    def __init__(self, kind: type, low: float, high: float):
        self.kind, self.low, self.high = kind, low, high
        self.__name__ = "an integer" if kind is int else "a number"  # argparse's "invalid <name> value"

    def __call__(self, text: str):
        import math

        try:
            value = self.kind(text)
        except ValueError:
            value = None
        if value is None or not (math.isfinite(value) and self.low <= value <= self.high):
            raise argparse.ArgumentTypeError(
                f"expected {self.__name__} from {self.low:g} to {self.high:g}, got {text!r}"
            )
        return value


# The range of every numeric flag, by its name; flags not named take the default of their kind.
NUMBER_RANGES: dict[str, tuple[float, float]] = {
    "size": (MIN_SIZE, MAX_SIZE),
    "neural_size": (0, MAX_SIZE),
    "fps": FPS_RANGE,
    "turntable": TURNTABLE_RANGE,
    "lr": (1e-12, 10),
    "warmup": (0, 0.99),
    "test_fraction": (0, 0.99),
    "views": (1, 64),
    "frame_step": (1, 10**6),
    "frames": (1, 10**6),
    "frames_per_seq": (1, 10**6),
    "max_frames": (1, 10**9),
    "seeds": (1, 1000),
    "points": (1, 10**8),
    "per_patch": (1, 10**6),
    "procedural": (0, 10**4),
    "crop": (16, 4096),
    "look_ahead": (0, 10**4),
    # the training loop's settings: the ranges a config file is held to
    **{name: (low, 10**9 if high is None else high) for name, (low, high) in LOOP_LIMITS.items()},
}
DEFAULT_RANGES = {int: (0, 10**9), float: (0, 1e9)}


class OneLineParser(argparse.ArgumentParser):
    """argparse with the project's error form: one line on stderr and exit code 2 (not the usage).
    ``epilog_factory``: a function that writes the epilog when help is shown (config tables
    import their modules, and torch, only then)."""

    def __init__(self, *args, epilog_factory=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.epilog_factory = epilog_factory

    def format_help(self) -> str:
        if self.epilog_factory is not None:
            self.epilog, self.epilog_factory = self.epilog_factory(), None
        return super().format_help()

    def error(self, message: str):
        print(f"scale-render: error: {self.prog.split(' ', 1)[-1]}: {message}", file=sys.stderr)
        raise SystemExit(2)


def bound_numeric_flags(parser: argparse.ArgumentParser) -> None:
    """Give every int or float flag of ``parser`` and its sub-commands a :class:`Number` type
    with its range from :data:`NUMBER_RANGES` (one place: a new flag cannot skip the check)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                bound_numeric_flags(child)
        elif action.type in (int, float):
            low, high = NUMBER_RANGES.get(action.dest, DEFAULT_RANGES[action.type])
            action.type = Number(action.type, low, high)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="scale-render", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("body-info", help="vertices, faces, bones and UV-map pixels of the body model")
    _add_body_options(p)
    p.add_argument("--uv-res", type=int, default=32, choices=[16, 32, 64, 128], help="UV positional map resolution R")
    p.add_argument(
        "--atlas",
        default="native",
        choices=["native", "balanced"],
        help="native UV layout, or charts rescaled by 3D/UV area and repacked",
    )
    p.set_defaults(func=cmd_body_info)

    p = sub.add_parser("motion-info", help="format, frames, fps, duration and joint mapping of a motion file")
    p.add_argument("file", help="BVH, AMASS .npz, SMPL .npz/.pkl or project .npz")
    p.add_argument("--fps", type=float, default=None, help="resample to this frame rate first")
    p.set_defaults(func=cmd_motion_info)

    p = sub.add_parser("preview", help="contact sheet of the posed, shaded body over a motion")
    p.add_argument("--motion", required=True, help="motion file")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--frames", type=int, default=8, help="number of frames on the sheet")
    _add_body_options(p)
    p.set_defaults(func=cmd_preview)

    from scale_render.synth.config import SynthConfig

    synth_default = SynthConfig(outfit="", out="")
    p = sub.add_parser(
        "synth",
        help="generate the built-in synthetic clothed humans (packed SCALE format)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--outfit",
        required=True,
        choices=["shortlong", "blazerlong", "skirt"],
        help="T-shirt + trousers, loose jacket + trousers, or a simulated skirt",
    )
    p.add_argument("--motion", nargs="+", metavar="FILE", help="motion files (clips are cut into sequences)")
    p.add_argument(
        "--procedural", type=int, default=synth_default.procedural, metavar="N", help="add N procedural motions"
    )
    p.add_argument("--out", required=True, help="dataset folder (train/, test/, meta.json); an existing one is resumed")
    p.add_argument("--points", type=int, default=synth_default.points, help="ground-truth points per frame")
    p.add_argument(
        "--uv-res", type=int, default=synth_default.uv_res, choices=[16, 32, 64, 128], help="positional map resolution"
    )
    p.add_argument("--frames-per-seq", type=int, default=synth_default.frames_per_seq, help="frames per sequence")
    p.add_argument("--fps", type=float, default=synth_default.fps, help="frame rate of the sequences")
    p.add_argument(
        "--seed", type=int, default=synth_default.seed, help="seed of everything random (and of the 70/30 split)"
    )
    p.add_argument(
        "--all-surfaces",
        action="store_true",
        help="sample every surface, also those no scanner sees (the legs under a skirt); "
        "by default only what a ring of cameras around the body sees is ground truth",
    )
    p.set_defaults(func=cmd_synth)

    from scale_render.config import PRESETS, TrainConfig

    p = sub.add_parser(
        "train",
        help="train SCALE on a packed dataset (torchrun for several processes)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="config (JSON keys of --config; the run saves it as config.json):\n"
        + _config_help(TrainConfig)
        + "\npresets: "
        + ", ".join(PRESETS),
    )
    p.add_argument(
        "--data",
        nargs="+",
        metavar="DATA",
        help="packed dataset folder(s) (train/ is used); several of one outfit add up to its frames, "
        "of several outfits make one model for them (outfit codes)",
    )
    p.add_argument("--out", required=True, help="run folder")
    p.add_argument("--config", help="JSON file of config values (see below)")
    p.add_argument(
        "--outfit-codes",
        action="store_true",
        help="give the model outfit codes even with one --data (a base for fit-outfit)",
    )
    p.add_argument("--preset", choices=list(PRESETS), help="starting values (default: paper; not with --resume)")
    p.add_argument(
        "--init-from",
        metavar="RUN_OR_OUTFIT",
        help="warm start from a run folder or a shipped outfit's weights (same names and shapes)",
    )
    p.add_argument("--eval-data", help="packed dataset whose test split is evaluated during training (eval_log.csv)")
    p.add_argument("--color", choices=["mlp", "fourier", "texture"], help="colour representation (model.color)")
    _add_training_options(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "fit-outfit",
        help="add an outfit to a multi-outfit SCALE run: fit only its code and texture, the network frozen",
        description="Add outfit NAME to the multi-outfit run RUN: its code and texture start at the mean of the "
        "others and are fitted to DATA, every other tensor frozen. The fit keeps RUN's settings but for 100 "
        "epochs, lr 0.01 and every loss term from the first step; the flags below override them.",
    )
    p.add_argument("--run", help="the multi-outfit SCALE run whose network is kept")
    p.add_argument("--data", help="packed dataset of the new outfit (train/ is used)")
    p.add_argument("--name", help="the new outfit's name (render --outfit NAME)")
    p.add_argument("--out", required=True, help="the new run folder (the run's outfits plus NAME)")
    p.add_argument("--eval-data", help="held-out data of the new outfit, evaluated during the fit (eval_log.csv)")
    _add_training_options(p)
    p.set_defaults(func=cmd_fit_outfit)

    p = sub.add_parser("eval", help="Chamfer, normal and colour errors of a SCALE run on held-out sequences")
    p.add_argument("--run", required=True, help="SCALE run folder")
    p.add_argument("--data", required=True, help="packed dataset folder")
    p.add_argument("--split", default="test", choices=["train", "test"])
    p.add_argument("--seeds", type=int, default=3, help="sampling rounds to average")
    p.add_argument(
        "--outfit",
        help="a multi-outfit run's outfit (or blend A:0.5,B:0.5) to evaluate (default: the dataset's meta.json outfit)",
    )
    p.add_argument("--bf16", action="store_true", help="run the network in bfloat16 (the fast inference path)")
    p.add_argument(
        "--adaptive",
        action="store_true",
        help="spread the K×M points over the patches in proportion to their area "
        "(default: M on every patch, as the paper)",
    )
    p.add_argument("--json", help="also write the numbers here")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("infer", help="dress a motion with a trained SCALE model: PLY points (and meshes) per frame")
    p.add_argument("--run", required=True, help="SCALE run folder")
    p.add_argument("--motion", required=True, help="motion file")
    p.add_argument("--out", required=True, help="output folder")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--points", type=int, help="points per frame in all")
    budget.add_argument("--per-patch", type=int, help="points per patch (default: the training M)")
    p.add_argument("--adaptive", action="store_true", help="spread --points over patches in proportion to their area")
    p.add_argument("--outfit", help="a multi-outfit run's outfit, or a blend A:0.5,B:0.5 (default: its first)")
    p.add_argument("--patch-colors", action="store_true", help="also write clouds coloured by patch")
    p.add_argument("--mesh", action="store_true", help="also write a Poisson mesh per frame (needs scale-render[mesh])")
    p.add_argument("--frames", help="START:END frame range")
    p.add_argument("--fps", type=float, help="resample the motion first")
    p.set_defaults(func=cmd_infer)

    p = sub.add_parser(
        "render",
        help="a motion file → an MP4 of the clothed body (neural, points, normals, ...)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--motion", required=True, help="motion file (BVH, AMASS .npz, SMPL params, ...)")
    p.add_argument(
        "--out", nargs="+", metavar="OUT", help="output .mp4 (written when complete); one per --mode for several"
    )
    _add_render_options(p)
    p.add_argument("--frames", help="START:END frame range (at --fps)")
    p.add_argument("--frames-dir", help="also write PNG frames here")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser(
        "render-batch",
        help="render every motion file of a folder (torchrun: ranks share the files)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--motions", required=True, help="folder of motion files")
    p.add_argument("--out", required=True, help="output folder (one <name>.mp4 per motion; finished ones are skipped)")
    _add_render_options(p)
    p.set_defaults(func=cmd_render_batch)

    def renderer_config_help() -> str:
        from smplpix.config import RendererTrainConfig

        return "config (JSON keys of --config; the run saves it as config.json):\n" + _config_help(RendererTrainConfig)

    p = sub.add_parser(
        "train-renderer",
        help="train the SMPLpix-style renderer on projections of a SCALE run",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog_factory=renderer_config_help,
    )
    p.add_argument("--scale-run", nargs="+", help="SCALE run folder(s) whose predictions are the inputs")
    p.add_argument("--data", nargs="+", help="packed dataset of each SCALE run (their train/ frames give the pairs)")
    p.add_argument("--out", required=True, help="renderer run folder")
    p.add_argument("--size", type=int, default=256, help="image side in pixels")
    p.add_argument("--views", type=int, default=2, help="random cameras per training frame")
    p.add_argument("--frame-step", type=int, default=1, help="use every N-th training frame for the pairs")
    p.add_argument(
        "--color-source",
        default="rgb",
        choices=["rgb", "normals"],
        help="colours to learn: the data's, or camera-space normals (for untextured scans)",
    )
    p.add_argument("--raster", default="auto", choices=["auto", "gl", "cpu"], help="point rasteriser")
    p.add_argument("--config", help="JSON file of config values (see below)")
    p.add_argument("--smplpix-size", action="store_true", help="the official SMPLpix network size (for comparison)")
    p.add_argument(
        "--init-from", metavar="RUN", help="warm start from a renderer run's weights ('shipped': the shipped renderer)"
    )
    p.add_argument("--crop", type=int, help="train on random crops of this side (512² pairs at the cost of 256² ones)")
    _add_training_options(p)
    p.set_defaults(func=cmd_train_renderer)

    p = sub.add_parser("eval-renderer", help="PSNR/SSIM of a renderer run against splat and pull-push baselines")
    p.add_argument("--run", required=True, help="renderer run folder")
    p.add_argument("--data", nargs="+", help="packed dataset(s) (default: the run's)")
    p.add_argument("--scale-run", nargs="+", help="SCALE run of each --data (default: the run's)")
    p.add_argument("--split", default="test", choices=["train", "test"])
    p.add_argument("--max-frames", type=int, help="evaluate at most this many frames (evenly spread)")
    p.add_argument("--strip", help="also write a picture strip PNG here")
    p.add_argument("--bf16", action="store_true", help="also evaluate the network under bfloat16")
    p.add_argument(
        "--size",
        type=int,
        help="image side (default: the training size); SCALE's points scale "
        "with the image area, so the network paints natively",
    )
    p.add_argument(
        "--target-supersample",
        type=int,
        default=2,
        choices=[1, 2, 3, 4],
        help="splat the ground truth this many times larger and average it down (1: one point per pixel)",
    )
    p.add_argument("--json", help="also write the numbers here")
    p.set_defaults(func=cmd_eval_renderer)

    p = sub.add_parser("bench", help="speed figures against this machine's FLOP floor")
    p.add_argument("what", choices=["scale", "render", "pipeline"], help="what to benchmark")
    p.add_argument("--renderer-run", help="bench render: time this renderer run's network (default: the default size)")
    p.add_argument("--json", help="also write the numbers here")
    p.add_argument("--threads", type=int, help="torch threads (default: all cores)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("show-data", help="contact sheet of a packed dataset's ground-truth points")
    p.add_argument("data", help="dataset folder")
    p.add_argument("--frames", type=int, default=8, help="frames on the sheet")
    p.add_argument("--out", required=True, help="output PNG")
    p.set_defaults(func=cmd_show_data)

    p = sub.add_parser(
        "prepare",
        help="pack your own scans (+ one pose per scan) for SCALE training",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--scans",
        required=True,
        help="folder of .ply/.obj meshes or oriented .ply point clouds, or of one sub-folder of them per sequence",
    )
    p.add_argument(
        "--poses",
        required=True,
        help="motion file with one frame per scan (scans sorted by name), or a folder of them named as the sub-folders",
    )
    p.add_argument("--out", required=True, help="dataset folder (train/, test/, meta.json); an existing one is resumed")
    p.add_argument("--uv-res", type=int, default=32, choices=[16, 32, 64, 128], help="positional map resolution")
    p.add_argument("--points", type=int, default=synth_default.points, help="points sampled per scan")
    p.add_argument("--seed", type=int, default=0, help="sampling and split seed")
    p.add_argument("--test-fraction", type=float, default=0.3, help="share of sequences held out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_prepare)

    _add_plugin_commands(sub)

    p = sub.add_parser(
        "demo",
        help="the demo on the embedded defaults: a neural turntable video, a points video, a contact sheet",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", default="out/demo", help="output folder")
    p.add_argument("--size", type=int, default=384, help="video size in pixels")
    p.add_argument("--frames", help="START:END frame range at 30 fps (default: the whole clip)")
    p.add_argument("--raster", default="auto", choices=["auto", "gl", "cpu"], help="point rasteriser")
    p.set_defaults(func=cmd_demo)
    bound_numeric_flags(parser)
    return parser


def _terminate_like_interrupt() -> None:
    """SIGTERM (``timeout``, ``kill``, schedulers) and SIGHUP (a closed terminal) unwind like
    Ctrl-C, so the same clean-up runs: no partial video, checkpoint or temporary file is left behind."""
    import signal
    import threading

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        for name in ("SIGTERM", "SIGHUP"):
            if hasattr(signal, name):
                signal.signal(getattr(signal, name), interrupt)


def main(argv: list[str] | None = None) -> int:
    _terminate_like_interrupt()
    try:  # from the first moment: a Ctrl-C while the parser's imports load is one line too
        from smplpix.errors import UserError

        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exit_:  # --help (0) or a bad flag (2, said in one line)
            return int(exit_.code or 0)
        if args.command != "motion-info":  # torch's import is the cost; motion-info needs none
            from smplpix.runs import keep_freed_memory

            keep_freed_memory()  # every command allocates large activations: keep freed memory mapped
    except KeyboardInterrupt:
        print("scale-render: interrupted", file=sys.stderr)
        return 130
    try:
        return args.func(args)
    except UserError as err:  # anything the user can cause: one line, exit 2
        print(f"scale-render: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("scale-render: interrupted", file=sys.stderr)
        return 130
