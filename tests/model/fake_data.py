"""A tiny packed dataset for trainer tests: the posed body inflated 2 cm along its normals,
coloured by height, at random poses (no outfit code involved; ``outfit``, ``inflate`` and
``color`` make other garments for the multi-outfit tests)."""

from __future__ import annotations

from pathlib import Path

import torch

from scale_render.body.spec import BodySpec
from scale_render.data.packed import Sample, split_sequences, write_meta, write_sample
from scale_render.geometry import face_normals, sample_surface
from scale_render.uv.info import body_uv_layout, normalised_posmap


def write_fake_dataset(
    root: Path,
    body,
    num_sequences: int = 4,
    frames: int = 3,
    points: int = 3000,
    uv_res: int = 16,
    seed: int = 0,
    stripe_period: float = 0.0,
    outfit: str = "inflated",
    inflate: float = 0.02,
    color: tuple[float, float, float] | None = None,
) -> Path:
    """``stripe_period`` > 0: a printed garment instead, black and white bands of that height
    (metres) on the body at rest, carried along as it moves. ``outfit``: the name in meta.json;
    ``inflate``: metres along the normals; ``color``: one flat RGB colour instead of the height
    gradient. The poses depend on ``seed`` alone: two sets of one seed show the same poses."""
    generator = torch.Generator().manual_seed(seed)
    layout = body_uv_layout(body, uv_res)
    names = [f"seq{i}" for i in range(num_sequences)]
    split = split_sequences(names, 0.3, seed)
    faces = body.surface_faces
    rest = body.pose(torch.zeros(1, 24, 3), torch.zeros(1, 3)).vertices[0]
    for name in names:
        poses = 0.25 * torch.randn(frames, 24, 3, generator=generator)
        poses[:, 0] = torch.tensor([1.5708, 0.0, 0.0]) + 0.2 * torch.randn(frames, 3, generator=generator)
        trans = torch.tensor([0.0, 0.0, 0.9]) + 0.1 * torch.randn(frames, 3, generator=generator)
        posed = body.pose(poses, trans)
        for f in range(frames):
            vertices = posed.vertices[f]
            face_ids, bary = sample_surface(vertices, faces, points, generator)
            normals = face_normals(vertices, faces)[face_ids]
            surface = (bary[..., None] * vertices[faces[face_ids]]).sum(1) + inflate * normals
            colors = torch.stack(
                [(surface[:, 2] - trans[f, 2] + 1) / 2, torch.full((points,), 0.3), torch.full((points,), 0.6)], -1
            ).clamp(0, 1)
            if color is not None:
                colors = torch.tensor(color).expand(points, 3).contiguous()
            if stripe_period > 0:
                height = (bary[..., None] * rest[faces[face_ids]]).sum(1)[:, 1]  # y is up at rest
                colors = (torch.floor(height / stripe_period) % 2)[:, None].expand(-1, 3).contiguous()
            write_sample(
                root / split[name] / f"{name}_{f:05d}.npz",
                Sample(
                    posmap=normalised_posmap(
                        body,
                        layout,
                        type(posed)(
                            posed.vertices[f : f + 1],
                            posed.joints[f : f + 1],
                            posed.root_rotation[f : f + 1],
                            posed.root_position[f : f + 1],
                        ),
                    )[0].numpy(),
                    body_verts=vertices.numpy(),
                    points=surface.numpy(),
                    normals=normals.numpy(),
                    colors=colors.numpy(),
                    pose=poses[f].numpy(),
                    trans=trans[f].numpy(),
                    outfit=outfit,
                    sequence=name,
                    frame=f,
                ),
            )
    write_meta(root, {"outfit": outfit, "uv_res": uv_res, "body_model": body.name, "body": BodySpec.of(body).to_dict()})
    return root
