"""``scale-render synth``: the built-in synthetic clothed humans, written in the packed format.

Motions (real clips and procedural ones) are resampled to the requested fps and cut into
sequences of ``frames_per_seq`` frames; each sequence is dressed by the outfit (simulated cloth
settles at its start), sampled uniformly by area over the surface a scanner would see
(:mod:`scale_render.synth.scanner`: not the legs under a skirt), and written one
``.npz`` per frame into ``train/`` or ``test/`` (a seeded 70/30 split by sequence).

Deterministic for a seed: every sequence draws from its own generator seeded by (seed, sequence
index), so an interrupted run that resumes produces exactly the files a clean run would. Resume
works per sequence: finished sequences are skipped, a partial one is recomputed and only its
missing frames are written.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from scale_render.data.packed import Sample, read_meta, sample_name, split_sequences, write_meta, write_sample
from scale_render.errors import InputError
from scale_render.synth.config import SynthConfig

GENERATOR_VERSION = 2
"""2: only what a scanner sees is ground truth (:mod:`scale_render.synth.scanner`); 1 sampled every surface."""


@dataclass
class SequenceSpec:
    """One sequence to generate: its name, where it comes from and its frames (canonical)."""

    name: str
    source: str
    poses: np.ndarray
    trans: np.ndarray


def plan_sequences(config: SynthConfig) -> list[SequenceSpec]:
    """All sequences of a run, in a fixed order: clips cut into pieces, then procedural motions."""
    from scale_render.motion import load_motion
    from scale_render.motion.procedural import procedural_motions

    if config.frames_per_seq < 1:
        raise InputError("--frames-per-seq", f"expected a positive number of frames, got {config.frames_per_seq}")
    if not config.motions and config.procedural < 1:
        raise InputError("synth", "no motions: give --motion FILE... and/or --procedural N")
    sequences: list[SequenceSpec] = []
    length = config.frames_per_seq
    for path in config.motions:
        motion = load_motion(path, fps=config.fps)
        stem = Path(path).stem
        pieces = max(1, motion.num_frames // length)
        for piece in range(pieces):
            start = piece * length
            stop = min(start + length, motion.num_frames)
            sequences.append(
                SequenceSpec(f"{stem}_{piece:03d}", str(path), motion.poses[start:stop], motion.trans[start:stop])
            )
    for i, motion in enumerate(procedural_motions(config.procedural, length, config.fps, config.seed)):
        kind = motion.source.split(":")[1] if ":" in motion.source else "proc"
        sequences.append(SequenceSpec(f"proc{i:03d}_{kind}", motion.source, motion.poses, motion.trans))
    names = [s.name for s in sequences]
    if len(set(names)) != len(names):
        raise InputError("--motion", "two motion files share a name; rename one")
    return sequences


def sequence_generator(seed: int, index: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(np.random.SeedSequence([seed, index]).generate_state(1)[0]))


def refuse_other_generator(out: Path, meta: dict) -> None:
    """A folder begun by another generator version or with other settings is not resumed: its
    frames would not match the ones this run writes."""
    path = out / "meta.json"
    if not path.exists():
        return
    old = read_meta(out)
    if old.get("generator_version") != meta["generator_version"]:
        raise InputError(
            path,
            f"generator_version is {old.get('generator_version')}, this synth writes {meta['generator_version']}: "
            "expected a new --out folder",
        )
    old_config = {**meta["config"], **old.get("config", {})}
    changed = sorted(k for k, v in meta["config"].items() if k != "out" and old_config[k] != v)
    if changed:
        raise InputError(path, f"config differs in {', '.join(changed)}: expected the same settings or a new --out")


def generate(config: SynthConfig, progress: bool = True, stop_after: int | None = None) -> dict:
    """Generate (or finish) the dataset described by ``config``.

    Args:
        stop_after: stop once this many new frames are written (tests use it to interrupt a run).
    Returns:
        A summary: frames written now, frames in all, seconds, frames per second.
    """
    from scale_render.body import load_body
    from scale_render.body.spec import BodySpec
    from scale_render.synth.outfit import sample_pieces
    from scale_render.synth.outfits import make_outfit
    from scale_render.synth.scanner import scanned_points
    from scale_render.uv.info import body_uv_layout, normalised_posmap
    from smplpix.runs import progress_bar

    out = Path(config.out)
    sequences = plan_sequences(config)
    split = split_sequences([s.name for s in sequences], config.test_fraction, config.seed)
    body = load_body("anny")
    layout = body_uv_layout(body, config.uv_res)
    outfit = make_outfit(config.outfit, body)
    meta = {
        "body_model": "anny",
        "body": BodySpec.of(body).to_dict(),
        "uv_res": config.uv_res,
        "outfit": config.outfit,
        "split_seed": config.seed,
        "generator_version": GENERATOR_VERSION,
        "config": asdict(config),
        "num_pixels": layout.num_pixels,
        "sequences": {
            s.name: {"split": split[s.name], "frames": int(s.poses.shape[0]), "source": s.source} for s in sequences
        },
    }
    refuse_other_generator(out, meta)
    write_meta(out, {**meta, "complete": False})

    def path_of(seq: SequenceSpec, frame: int) -> Path:
        return out / split[seq.name] / f"{sample_name(seq.name, frame)}.npz"

    total = sum(s.poses.shape[0] for s in sequences)
    done = sum(path_of(s, f).exists() for s in sequences for f in range(s.poses.shape[0]))
    written = 0
    started = time.perf_counter()
    bar = progress_bar(total=total, initial=done, unit="frame", desc=f"synth {config.outfit}", disable=not progress)
    for index, seq in enumerate(sequences):
        num_frames = seq.poses.shape[0]
        if all(path_of(seq, f).exists() for f in range(num_frames)):
            continue
        generator = sequence_generator(config.seed, index)
        poses = torch.from_numpy(seq.poses)
        trans = torch.from_numpy(seq.trans)
        with torch.no_grad():
            outfit.start_sequence(poses, trans, config.fps)
            for frame in range(num_frames):
                posed = body.pose(poses[frame : frame + 1], trans[frame : frame + 1])
                pieces = outfit.dress(posed, frame)
                # sampled even when the frame exists, so the generator stays where a clean run has it
                if config.scanner:
                    points, normals, colors, _ = scanned_points(pieces, config.points, generator)
                else:
                    points, normals, colors, _ = sample_pieces(pieces, config.points, generator)
                path = path_of(seq, frame)
                if path.exists():
                    continue
                write_sample(
                    path,
                    Sample(
                        posmap=normalised_posmap(body, layout, posed)[0].numpy(),
                        body_verts=posed.vertices[0].numpy(),
                        points=points.numpy(),
                        normals=normals.numpy(),
                        colors=colors.numpy(),
                        pose=seq.poses[frame],
                        trans=seq.trans[frame],
                        outfit=config.outfit,
                        sequence=seq.name,
                        frame=frame,
                    ),
                )
                written += 1
                bar.update(1)
                if stop_after is not None and written >= stop_after:
                    bar.close()
                    return {"written": written, "total": total, "complete": False}
    bar.close()
    seconds = time.perf_counter() - started
    summary = {
        "written": written,
        "total": total,
        "seconds": round(seconds, 2),
        "frames_per_second": round(written / seconds, 3) if written else None,
        "complete": True,
    }
    write_meta(out, {**meta, "complete": True, "last_run": summary})
    return summary
