"""``scale-render bench scale``: SCALE's speed against the FLOP floor of this machine.

Prints inference ms per frame at paper size (native 32² atlas, M = 16, decoder width 256, UNet
width 32), the FLOPs of one frame, the fp32 matmul rate measured in the same run at the
decoder's shape and the ratio of the measured time to the floor (FLOPs / rate); the bf16 path
with its Chamfer difference to fp32; and a training step split into forward, backward and
nearest-neighbour search.
"""

from __future__ import annotations

import time
from contextlib import nullcontext

import torch
from torch import nn


def count_flops(run) -> float:
    """FLOPs (2 per multiply-add) of the matrix products and convolutions torch runs during ``run()``."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        run()
    return float(counter.get_total_flops())


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    return ordered[len(ordered) // 2]


def median_ms(fn, repeats: int = 7, warmup: int = 2) -> float:
    """Median milliseconds of ``repeats`` back-to-back calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - start))
    return _median(times)


def relative_spread(values: list[float]) -> float:
    """The interquartile range of ``values`` over their median (0: all equal)."""
    ordered = sorted(values)
    n = len(ordered)
    low, high = ordered[n // 4], ordered[(3 * n) // 4 if n > 1 else 0]
    middle = _median(ordered)
    return (high - low) / middle if middle else 0.0


def interleaved_rounds(
    measures: dict, min_rounds: int = 5, max_rounds: int = 15, budget_s: float = 60.0, settled: float = 0.05
) -> dict[str, list[float]]:
    """Call every measure (``name -> () -> value``) once per round, round after round.

    Rounds stop after ``max_rounds``, or once there are ``min_rounds`` and either the first
    measure's :func:`relative_spread` is below ``settled`` or ``budget_s`` seconds have passed: a
    quiet machine needs few rounds, a noisy one gets more but never runs away.
    """
    values: dict[str, list[float]] = {name: [] for name in measures}
    first = next(iter(measures))
    began = time.perf_counter()
    for done in range(1, max_rounds + 1):
        for name, measure in measures.items():
            values[name].append(measure())
        if done >= min_rounds and (relative_spread(values[first]) < settled or time.perf_counter() - began > budget_s):
            break
    return values


def bench_scale(
    threads: int | None = None, batch: int = 4, gt_points: int = 40000, rounds: int = 15, train_rounds: int = 5
) -> dict:
    """Inference and training speed of SCALE at paper size, against the FLOP floor and against the
    official network's computation (:mod:`scale_render.reference_scale`) timed in the same run.

    This CPU's speed drifts by ±30 % within seconds, so every figure is measured in interleaved
    rounds (three frames of ours, three times a frame's FLOPs of the decoder's matrix product,
    a frame of the reference, three bf16 frames where bf16 is native; then again), each the
    median of its calls, and ratios are medians of per-round ratios. Rounds go on up to
    ``rounds``, fewer when our time has settled (:func:`interleaved_rounds`); the JSON's
    ``spread`` gives each figure's relative interquartile range over the rounds.
    """
    from scale_render.body import load_body
    from scale_render.geometry import interpolate, sample_surface
    from scale_render.model.config import LossWeights, ScaleModelConfig
    from scale_render.model.decoder_kernel import kernel_name
    from scale_render.model.losses import nearest_indices, scale_losses
    from scale_render.model.scale import ScaleModel, body_inputs
    from scale_render.reference_scale import ReferenceScale
    from scale_render.uv.info import body_uv_layout
    from scale_render.uv.posmap import normalise_by_root

    if threads:
        torch.set_num_threads(threads)
    body = load_body("anny")
    layout = body_uv_layout(body, 32, "native")
    torch.manual_seed(0)
    model = ScaleModel(ScaleModelConfig(), layout).eval()
    reference = ReferenceScale().eval()
    poses = 0.2 * torch.randn(batch, 24, 3)
    posed = body.pose(poses, torch.zeros(batch, 3))
    inputs = body_inputs(posed.vertices, body.faces, layout, posed.root_rotation, posed.root_position)
    one = type(inputs)(inputs.posmap[:1], inputs.body_points[:1], inputs.frames[:1])
    reference_one = reference.example_inputs(1)
    points = model.num_patches * model.config.patch_points

    def infer(dtype=None):
        with torch.no_grad(), torch.autocast("cpu", dtype=dtype) if dtype else nullcontext():
            return model(one)

    def infer_reference():
        with torch.no_grad():
            return reference(*reference_one)

    with torch.enable_grad():  # the unfolded layers (same matmul FLOPs as the folded inference path)
        flops = count_flops(lambda: model(one))
    # One frame of each, back to back, many times: this CPU's speed changes within seconds, so
    # each ratio is taken between measurements a few hundred milliseconds apart.
    a, b = torch.randn(points, model.config.mlp_width), torch.randn(model.config.mlp_width, model.config.mlp_width)
    product_flops = 2.0 * a.shape[0] * a.shape[1] * b.shape[1]
    products = max(1, round(flops / product_flops))  # about one frame's FLOPs of the decoder's product

    def matmuls():
        for _ in range(products):
            a @ b

    from smplpix.hardware import machine_info, native_bf16

    bf16 = native_bf16()  # emulated bf16 is ~28× slower than fp32 on AVX2: not worth timing
    for fn in (infer, *((lambda: infer(torch.bfloat16),) if bf16 else ()), infer_reference, matmuls):  # warm-up
        fn()
    # three calls each (one of the slow reference); the first warms the caches after the other work
    measures = {
        "ours": lambda: median_ms(infer, repeats=3, warmup=0),
        "rate": lambda: products * product_flops / median_ms(matmuls, repeats=3, warmup=0) / 1e6,
        "reference": lambda: median_ms(infer_reference, repeats=1, warmup=0),
    }
    if bf16:
        measures["bf16"] = lambda: median_ms(lambda: infer(torch.bfloat16), repeats=3, warmup=0)
    per_round = interleaved_rounds(measures, max_rounds=rounds)
    ms, rate = _median(per_round["ours"]), _median(per_round["rate"])
    ratio = _median([t / (flops / (r * 1e9) * 1000) for t, r in zip(per_round["ours"], per_round["rate"])])
    speedup = _median([ref / t for ref, t in zip(per_round["reference"], per_round["ours"])])
    # bf16 accuracy is measured where it means something, on trained models and held-out
    # data: ``scale-render eval --bf16`` (see docs/bench.md)

    # a training step at batch size `batch`, against the reference network's forward + backward.
    # Untrained, the residual head puts points about 1 m off the body, where each neighbour query
    # walks most of the KD-tree (4× slower); after the first epoch they lie within centimetres,
    # as they do here with that head's last layer scaled down.
    with torch.no_grad():
        model.decoder.residual.l8.weight.mul_(0.01)
        model.decoder.residual.l8.bias.mul_(0.01)
    model.train()
    reference.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    # a scan-like ground truth: points uniform over each posed body's surface, 1 cm out
    generator = torch.Generator().manual_seed(0)
    surface = normalise_by_root(posed.vertices, posed.root_rotation, posed.root_position)
    gt_p = torch.stack(
        [interpolate(v, body.faces, *sample_surface(v, body.faces, gt_points, generator)) for v in surface]
    )
    gt_p = gt_p + 0.01 * torch.nn.functional.normalize(torch.randn_like(gt_p), dim=-1)
    gt_n = torch.nn.functional.normalize(torch.randn_like(gt_p), dim=-1)
    gt_c = torch.rand_like(gt_p)
    reference_batch = reference.example_inputs(batch)

    from scale_render.model import losses

    search_ms = [0.0]

    def timed_nearest(queries, targets, *args, **kwargs):
        start = time.perf_counter()
        result = nearest_indices(queries, targets, *args, **kwargs)
        search_ms[0] += 1000 * (time.perf_counter() - start)
        return result

    def train_step() -> dict[str, float]:
        """One step as ``train`` runs it; the loss's own neighbour searches are timed in place."""
        search_ms[0] = 0.0
        losses.nearest_indices = timed_nearest
        try:
            start = time.perf_counter()
            out = model(inputs).flat()
            t_forward = time.perf_counter()
            terms = scale_losses(
                out.points, out.normals, out.colors, out.residuals, gt_p, gt_n, gt_c, LossWeights(normal=0.1, color=0.1)
            )
            t_loss = time.perf_counter()
            optimizer.zero_grad()
            terms["total"].backward()
            optimizer.step()
            t_end = time.perf_counter()
        finally:
            losses.nearest_indices = nearest_indices
        return {
            "forward": 1000 * (t_forward - start),
            "loss": 1000 * (t_loss - t_forward),
            "nn": search_ms[0],
            "backward": 1000 * (t_end - t_loss),
            "step": 1000 * (t_end - start),
        }

    def reference_step() -> float:
        start = time.perf_counter()
        residuals, normals = reference(*reference_batch)
        (residuals.square().mean() + normals.square().mean()).backward()
        return 1000 * (time.perf_counter() - start)

    train_step()  # warm-up
    reference_step()
    steps, reference_steps = [], []
    for _ in range(train_rounds):
        steps.append(train_step())
        reference_steps.append(reference_step())
    mean = {k: _median([s[k] for s in steps]) for k in ("forward", "loss", "nn", "backward")}
    step_ms = _median([s["step"] for s in steps])
    train_speedup = _median([ref / s["step"] for ref, s in zip(reference_steps, steps)])
    return {
        "ms_per_frame": round(ms, 2),
        "points": points,
        "gflop_per_frame": round(flops / 1e9, 3),
        "matmul_gflops": round(rate, 1),
        "floor_ms": round(flops / (rate * 1e9) * 1000, 2),
        "ratio_to_floor": round(ratio, 3),
        "decoder_kernel": kernel_name(),
        "bf16_ms_per_frame": round(_median(per_round["bf16"]), 2) if bf16 else None,
        "bf16": "native" if bf16 else "not native on this CPU",
        "machine": machine_info(),
        "reference_ms_per_frame": round(_median(per_round["reference"]), 2),
        "speedup_vs_reference": round(speedup, 3),
        "train_step_ms": round(step_ms, 1),
        "train_batch": batch,
        "train_forward_ms": round(mean["forward"], 1),
        "train_loss_ms": round(mean["loss"], 1),
        "train_backward_ms": round(mean["backward"], 1),
        "train_nn_ms": round(mean["nn"], 1),
        "nn_share": round(mean["nn"] / step_ms, 3),
        "reference_train_step_ms": round(_median(reference_steps), 1),
        "train_speedup_vs_reference": round(train_speedup, 3),
        "rounds": len(per_round["ours"]),
        "train_rounds": train_rounds,
        "spread": {
            **{k: round(relative_spread(v), 3) for k, v in per_round.items()},
            "train_step": round(relative_spread([s["step"] for s in steps]), 3),
            "reference_train_step": round(relative_spread(reference_steps), 3),
        },
        "per_round": {k: [round(v, 2) for v in vs] for k, vs in per_round.items()},
        "threads": torch.get_num_threads(),
        "reference": {
            "official_scale_ms_per_frame": 181.0,
            "official_train_batch4_s": 4.1,
            "network": "scale_render.reference_scale.ReferenceScale (official layers, 16,384 points, "
            "UNet width 32; training: forward + backward of the network, no loss search)",
        },
    }


def conv_gflops(channels: int = 64, size: int = 128) -> float:
    """Measured GFLOP/s of a 3×3 convolution, channels→channels at size² (channels-last, fp32)."""
    conv = nn.Conv2d(channels, channels, 3, padding=1).eval().to(memory_format=torch.channels_last)
    x = torch.rand(1, channels, size, size).to(memory_format=torch.channels_last)
    with torch.no_grad():
        ms = median_ms(lambda: conv(x), repeats=9)
    return 2.0 * size * size * channels * channels * 9 / (ms / 1000) / 1e9


def _standing_cloud(num_points: int):
    """Points and colours on the posed default body standing, and a camera framing it."""
    from scale_render.body import load_body
    from scale_render.geometry import interpolate, sample_surface

    body = load_body("anny")
    posed = body.pose(torch.zeros(1, 24, 3), torch.tensor([[0.0, 0.0, 0.95]]))
    vertices = posed.vertices[0]
    faces = body.surface_faces
    points = interpolate(
        vertices, faces, *sample_surface(vertices, faces, num_points, torch.Generator().manual_seed(0))
    )
    colors = (points - points.min(0).values) / (points.max(0).values - points.min(0).values)
    return points, colors, vertices


def bench_render(threads: int | None = None, renderer_run: str | None = None) -> dict:
    """Rasteriser backends and the renderer network, in ms per frame (see ``scale-render bench render``)."""
    from scale_render.neural import frame_camera
    from smplpix.config import RendererConfig
    from smplpix.hardware import machine_info, native_bf16
    from smplpix.raster_select import RasteriserUnavailable, make_rasteriser
    from smplpix.unet import RendererUNet

    if threads:
        torch.set_num_threads(threads)
    raster: dict = {}
    clouds = {n: _standing_cloud(n) for n in (13_000, 100_000)}
    for kind in ("gl", "cpu"):
        try:
            rasteriser = make_rasteriser(kind)
        except RasteriserUnavailable as err:
            raster[kind] = {"unavailable": str(err)}
            continue
        with rasteriser:
            figures = {}
            for size in (256, 512):
                for n, (points, colors, vertices) in clouds.items():
                    camera = frame_camera(vertices, size, 20.0)
                    figures[f"ms_{size}_{n // 1000}k"] = round(
                        median_ms(lambda: rasteriser.rasterise(points, colors, camera, 1.0), repeats=7),  # noqa: B023 (run at once)
                        2,
                    )
            raster[kind] = figures
    network: dict = {}
    rate = conv_gflops()
    for name, config in (("network", RendererConfig()), ("smplpix_size", RendererConfig.smplpix())):
        model = RendererUNet(config).eval().to(memory_format=torch.channels_last)
        if name == "network" and renderer_run:
            from smplpix.train import load_renderer

            model, _ = load_renderer(renderer_run)
            model = model.to(memory_format=torch.channels_last)
            config = model.config
        figures = {"params_m": round(sum(p.numel() for p in model.parameters()) / 1e6, 3)}
        for size in (256, 512):
            x = torch.rand(1, config.in_channels, size, size).to(memory_format=torch.channels_last)
            with torch.no_grad():

                def forward(model=model, x=x):
                    return model(x)

                flops = count_flops(forward)
                figures[f"ms_{size}"] = round(median_ms(forward, repeats=5), 1)
                if native_bf16():
                    with torch.autocast("cpu", dtype=torch.bfloat16):
                        figures[f"bf16_ms_{size}"] = round(median_ms(forward, repeats=5), 1)
                else:
                    figures[f"bf16_ms_{size}"] = None
            figures[f"gflop_{size}"] = round(flops / 1e9, 3)
        figures["ratio_to_floor"] = round(figures["ms_512"] / (figures["gflop_512"] / rate * 1000), 3)
        network[name] = figures
    result = {
        "raster": raster,
        "network": {**network.pop("network"), "smplpix_size": network["smplpix_size"], "conv_gflops": round(rate, 1)},
        "threads": torch.get_num_threads(),
        "bf16": "native" if native_bf16() else "not native on this CPU",
        "machine": machine_info(),
        "reference": {"official_smplpix_ms_256": 210.0, "official_smplpix_ms_512": 1100.0},
    }
    result["network"]["speedup_512_vs_official_smplpix"] = round(1100.0 / result["network"]["ms_512"], 2)
    return result


def bench_pipeline(frames: int = 24, threads: int | None = None, raster: str = "auto") -> dict:
    """End-to-end ``render`` frames per second (points and neural modes at 256² and 512²) with
    each stage's ms per frame, on the default clip, encoding to a temporary MP4."""
    import tempfile
    from pathlib import Path

    from scale_render.assets import DEFAULT_MOTION
    from scale_render.render import load_render_scale_run, render_motion
    from scale_render.render_config import RenderConfig

    if threads:
        torch.set_num_threads(threads)
    scale_run = None
    result: dict = {"frames": frames, "threads": torch.get_num_threads(), "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        # (name, mode, size, neural_size): the last is the fast path, painted at 256² and enlarged to 512²
        runs = [(f"{m}_{s}", m, s, 0) for m in ("points", "neural") for s in (256, 512)]
        for name, mode, size, neural_size in [*runs, ("neural_512_fast", "neural", 512, 256)]:
            # a short warm-up clip first: model loading and GL/oneDNN set-up are not per-frame costs
            config = RenderConfig(
                motion=str(DEFAULT_MOTION),
                out=str(Path(tmp) / f"{name}.mp4"),
                modes=[mode],
                size=size,
                frames=(0, 2),
                raster=raster,
                neural_size=neural_size,
            )
            scale_run = scale_run or load_render_scale_run(config.outfit, config.scale_run)
            render_motion(config, progress=False, scale_run=scale_run)
            config.frames = (100, 100 + frames)
            run = render_motion(config, progress=False, scale_run=scale_run)
            run.pop("kept")
            run.pop("config")
            result["runs"][name] = run
            result[name.replace("_", "_fps_", 1)] = run["fps"]
    result["stages_ms"] = result["runs"]["neural_256"]["stages_ms"]
    result["peer"] = peer_frame_ms(result["runs"]["neural_512"]["stages_ms"])
    for key, fps in (("speedup_512_vs_peer", "neural_fps_512"), ("speedup_512_fast_vs_peer", "neural_fps_512_fast")):
        result[key] = round(result["peer"]["ms_per_frame"] / (1000 / result[fps]), 2)
    result["targets"] = {"points_fps_512": 8.0, "neural_fps_256": 3.0, "neural_fps_512": 1.0}
    from smplpix.hardware import machine_info

    result["machine"] = machine_info()
    return result


def peer_frame_ms(our_stages_ms: dict[str, float], size: int = 512, repeats: int = 5) -> dict:
    """A neural frame of the research code, timed here: the official SCALE network
    (:class:`~scale_render.reference_scale.ReferenceScale`, one frame) and an SMPLpix-size UNet at
    ``size``², plus the stages any pipeline shares with ours (posing, rasterising, encoding:
    ours, from ``our_stages_ms``). The peer's two networks are timed in interleaved rounds."""
    from scale_render.reference_scale import ReferenceScale
    from smplpix.config import RendererConfig
    from smplpix.unet import RendererUNet

    torch.manual_seed(0)
    scale = ReferenceScale().eval()
    scale_inputs = scale.example_inputs(1)
    unet = RendererUNet(RendererConfig.smplpix()).eval().to(memory_format=torch.channels_last)
    image = torch.rand(1, unet.config.in_channels, size, size).to(memory_format=torch.channels_last)
    with torch.no_grad():
        rounds = interleaved_rounds(
            {
                "scale": lambda: median_ms(lambda: scale(*scale_inputs), repeats=1, warmup=1),
                "unet": lambda: median_ms(lambda: unet(image), repeats=1, warmup=1),
            },
            min_rounds=3,
            max_rounds=repeats,
        )
    shared = {k: our_stages_ms[k] for k in ("body", "raster", "encode")}
    scale_ms, unet_ms = _median(rounds["scale"]), _median(rounds["unet"])
    return {
        "what": f"official SCALE network (one frame) + SMPLpix-size UNet at {size}², plus our body, raster and "
        "encode stages",
        "scale_ms": round(scale_ms, 1),
        "unet_ms": round(unet_ms, 1),
        "shared_ms": round(sum(shared.values()), 1),
        "ms_per_frame": round(scale_ms + unet_ms + sum(shared.values()), 1),
        "spread": {k: round(relative_spread(v), 3) for k, v in rounds.items()},
    }
