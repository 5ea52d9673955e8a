"""Cloth simulation: the XPBD solver against an independent reference, the geometric kernels, the
inside-the-body metric, and the skirt on the real Anny body walking through CMU 131_01."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from scale_render.geometry import face_normals, sample_surface
from scale_render.synth import cloth as C

MOTION = "131_01"
WALK = slice(126, 206)  # 80 frames at 30 fps of the clip's walk (the pelvis covers ~2 m)


# ----------------------------------------------------------------------------------------------
# Independent reference: the static equilibrium as an energy minimum
# ----------------------------------------------------------------------------------------------


def hanging_tube_scene(rings: int = 10, segments: int = 16, radius: float = 0.1, length: float = 0.3):
    """A cylinder of cloth pinned at its top ring. → (rest V×3 float64, faces F×3, pinned ids)."""
    angle = 2 * np.pi * np.arange(segments) / segments
    z = 1.0 - np.linspace(0, length, rings)
    rest = np.stack(
        [
            np.broadcast_to(radius * np.cos(angle), (rings, segments)),
            np.broadcast_to(radius * np.sin(angle), (rings, segments)),
            np.broadcast_to(z[:, None], (rings, segments)),
        ],
        -1,
    ).reshape(-1, 3)
    return rest, C.grid_faces(rings, segments, wrap=True), np.arange(segments)


def reference_equilibrium(
    rest: np.ndarray,
    faces: torch.Tensor,
    pinned: np.ndarray,
    mass: np.ndarray,
    stretch_compliance: float,
    bend_compliance: float,
) -> np.ndarray:
    """Where the cloth comes to rest, found without any simulation: the minimum of its potential
    energy Σ ½ C²/α (the same distance constraints, as springs of stiffness 1/α) + Σ m g z, by
    L-BFGS with the analytic gradient. Independent of the solver's time stepping, colouring,
    substeps and damping."""
    stretch = C.unique_edges(faces)[0].numpy()
    bend = C.bending_pairs(faces).numpy()
    pairs = np.concatenate([stretch, bend])
    rest_length = np.linalg.norm(rest[pairs[:, 1]] - rest[pairs[:, 0]], axis=1)
    stiffness = np.concatenate([np.full(len(stretch), 1 / stretch_compliance), np.full(len(bend), 1 / bend_compliance)])
    free = np.setdiff1d(np.arange(len(rest)), pinned)

    def energy(q):
        x = rest.copy()
        x[free] = q.reshape(-1, 3)
        d = x[pairs[:, 1]] - x[pairs[:, 0]]
        length = np.linalg.norm(d, axis=1)
        c = length - rest_length
        force = (stiffness * c / length)[:, None] * d
        grad = np.zeros_like(x)
        np.add.at(grad, pairs[:, 1], force)
        np.add.at(grad, pairs[:, 0], -force)
        grad[:, 2] += mass * C.GRAVITY
        return 0.5 * (stiffness * c * c).sum() + (mass * C.GRAVITY * x[:, 2]).sum(), grad[free].ravel()

    result = minimize(
        energy,
        rest[free].ravel(),
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": 20000, "ftol": 1e-15, "gtol": 1e-10},
    )
    assert result.success, result.message
    x = rest.copy()
    x[free] = result.x.reshape(-1, 3)
    return x


def test_hanging_tube_matches_energy_minimum():
    """Heavy, stretchy cloth so the equilibrium is far from the rest shape (the tube lengthens by
    ~2 cm and narrows); the solver at its default substeps must settle onto the same shape."""
    rest, faces, pinned = hanging_tube_scene()
    stretch_compliance, bend_compliance, density = 0.05, 0.5, 1.0
    rest_t = torch.tensor(rest, dtype=torch.float32)
    mass = (density * C.vertex_areas(rest_t, faces)).double().numpy()
    expected = reference_equilibrium(rest, faces, pinned, mass, stretch_compliance, bend_compliance)
    assert rest[:, 2].min() - expected[:, 2].min() > 0.015  # the scene is not trivial

    inv_mass = torch.tensor(1 / mass, dtype=torch.float32)
    inv_mass[pinned] = 0
    substeps = C.SUBSTEPS
    cloth = C.XPBDCloth(
        rest_t,
        faces,
        inv_mass,
        stretch_compliance=stretch_compliance,
        bend_compliance=bend_compliance,
        dt=1 / (30 * substeps),
        damping=4.0,
    )
    for _ in range(30 * 3 * substeps):
        cloth.substep(rest_t[pinned])
    x = cloth.x.double().numpy()
    assert cloth.v.norm(dim=1).max() < 1e-2  # at rest
    distance = np.linalg.norm(x - expected, axis=1)
    assert distance.mean() < 0.003, distance.mean()
    assert abs(x[:, 2].min() - expected[:, 2].min()) < 0.003
    elongation, expected_elongation = rest[:, 2].min() - x[:, 2].min(), rest[:, 2].min() - expected[:, 2].min()
    assert abs(elongation - expected_elongation) < 0.15 * expected_elongation


# ----------------------------------------------------------------------------------------------
# Kernels
# ----------------------------------------------------------------------------------------------


def test_colour_groups_touch_each_particle_once():
    faces = C.grid_faces(40, 64, wrap=True)
    pairs = torch.cat([C.unique_edges(faces)[0], C.bending_pairs(faces)])
    colour = C.colour_constraints(pairs, 40 * 64)
    assert (colour >= 0).all()
    for k in range(int(colour.max()) + 1):
        ends = pairs[colour == k].flatten()
        assert len(ends.unique()) == len(ends)
    assert int(colour.max()) + 1 <= 14  # particle degree is 12


def test_closest_point_on_triangles_matches_dense_samples():
    g = torch.Generator().manual_seed(0)
    tri = torch.randn(200, 3, 3, generator=g, dtype=torch.float64)
    p = torch.randn(200, 3, generator=g, dtype=torch.float64) * 1.5
    bary, region = C.closest_point_on_triangles(p, tri[:, 0], tri[:, 1], tri[:, 2])
    closest = (bary[..., None] * tri).sum(1)
    ticks = torch.linspace(0, 1, 201, dtype=torch.float64)
    u, v = torch.meshgrid(ticks, ticks, indexing="ij")
    keep = (u + v) <= 1
    w = torch.stack([1 - u[keep] - v[keep], u[keep], v[keep]], -1)  # M×3 dense barycentric grid
    samples = torch.einsum("mk,nkc->nmc", w, tri)
    dense = (samples - p[:, None]).norm(dim=-1).min(1).values
    exact = (closest - p).norm(dim=-1)
    assert (exact <= dense + 1e-12).all()
    assert (dense - exact).max() < 0.02  # the grid spacing bounds the samples' error
    assert (bary >= -1e-9).all() and torch.allclose(bary.sum(1), torch.ones(200, dtype=torch.float64))
    assert set(region.unique().tolist()) <= set(range(7))


@C.single_threaded
def winding_number(points: torch.Tensor, vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Generalised winding number (solid angles, Van Oosterom & Strackee), float64, N points."""
    tri = vertices.double()[faces]
    total = torch.zeros(len(points), dtype=torch.float64)
    for chunk in torch.split(torch.arange(len(points)), 32):
        r = tri[None] - points.double()[chunk, None, None]  # n×F×3×3
        a, b, c = r.unbind(2)
        la, lb, lc = a.norm(dim=-1), b.norm(dim=-1), c.norm(dim=-1)
        numerator = (a * torch.linalg.cross(b, c)).sum(-1)
        denominator = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
        total[chunk] = 2 * torch.atan2(numerator, denominator).sum(1) / (4 * math.pi)
    return total


@pytest.fixture(scope="module")
def standing(anny_body):
    return anny_body.pose(*C.standing_pose())


def test_inside_fraction_matches_winding_number(anny_body, standing):
    """The metric on points within 1 cm of the body surface, both sides, below the head (where
    cloth can be; in the head the eyeballs are shells nested in the skull, which a nearest-feature
    sign does not handle)."""
    vertices, faces = standing.vertices[0], anny_body.faces
    below_head = faces[anny_body.face_parts != C.BODY_PARTS.index("head")]
    g = torch.Generator().manual_seed(1)
    face_ids, bary = sample_surface(vertices, below_head, 800, generator=g)
    on = (bary[..., None] * vertices[below_head[face_ids]]).sum(1)
    offset = (torch.rand(800, generator=g) * 2 - 1) * 0.01
    points = on + face_normals(vertices, below_head)[face_ids] * offset[:, None]
    points = points[offset.abs() > 5e-4]  # a sample exactly on the surface is neither
    inside = C.BodySurface(faces, len(vertices)).update(vertices).query(points).signed_distance < 0
    truth = winding_number(points, vertices, faces) > 0.5
    assert (inside == truth).float().mean() >= 0.995
    assert abs(C.inside_body_fraction(points, vertices, faces) - float(truth.float().mean())) < 0.005


# ----------------------------------------------------------------------------------------------
# Garment construction and simple scenes
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def skirt(anny_body):
    return C.skirt(anny_body)


def test_skirt_rest_shape(anny_body, standing, skirt):
    vertices, faces, uv = skirt.rest_positions[skirt.render_index], skirt.render_faces, skirt.material_uv
    assert C.inside_body_fraction(vertices, standing.vertices[0], anny_body.faces) == 0.0
    pins = skirt.pin_targets(standing.vertices[0], anny_body.faces)
    assert (pins - skirt.rest_positions[: skirt.segments]).norm(dim=1).max() < 1e-5
    # Faces point away from the tube's axis, material coordinates grow around and down.
    centre = vertices.view(skirt.rings, -1, 3).mean(1)  # R×3
    face_centre = vertices[faces].mean(1)
    ring = faces[:, 0] // (skirt.segments + 1)
    outward = face_centre - centre[ring]
    outward[:, 2] = 0
    assert ((face_normals(vertices, faces) * outward).sum(1) > 0).all()
    grid = uv.view(skirt.rings, skirt.segments + 1, 2)
    assert (grid[:, 1:, 0] > grid[:, :-1, 0]).all() and (grid[1:, :, 1] > grid[:-1, :, 1]).all()
    hem_drop = float(skirt.rest_positions[:, 2].max() - skirt.rest_positions[:, 2].min())
    assert abs(hem_drop - 0.55) < 1e-4


def test_stretch_bounded_hanging_on_standing_body(anny_body, skirt):
    sim = C.ClothSim(anny_body, skirt)
    poses, trans = C.standing_pose()
    sim.reset(poses[0], trans[0], settle_frames=40, transition_frames=0)
    strain = sim.cloth.edge_strain()
    assert strain.abs().max() < 0.10, strain.abs().max()
    assert strain.abs().mean() < 0.01
    assert sim.cloth.v.norm(dim=1).max() < 0.5


def capsule_gap(
    x: torch.Tensor, a: torch.Tensor, b: torch.Tensor, radius_a: torch.Tensor, radius_b: torch.Tensor
) -> torch.Tensor:
    """Distance of each point outside each tapered capsule (negative inside). → N×C."""
    t, closest = C.capsule_closest(x, a, b)
    return (x[:, None] - closest).norm(dim=-1) - torch.lerp(radius_a, radius_b, t)


def test_tube_around_leg_capsule_never_inside(interpolate: bool = True):
    """A tube falls onto a tilted leg capsule that pokes through it; then a second capsule kicks
    into its side at 2.7 m/s, 9 cm per frame, twice its radius: without the capsules
    interpolated across substeps it would jump over the cloth and leave it behind."""
    rest, faces, pinned = hanging_tube_scene(rings=16, segments=24, radius=0.12, length=0.5)
    rest_t = torch.tensor(rest, dtype=torch.float32)
    inv_mass = 1 / (0.2 * C.vertex_areas(rest_t, faces))
    inv_mass[pinned] = 0
    substeps = 16
    cloth = C.XPBDCloth(rest_t, faces, inv_mass, bend_compliance=0.5, dt=1 / (30 * substeps))
    radius_a, radius_b = torch.tensor([0.06, 0.04]), torch.tensor([0.045, 0.04])
    leg = (torch.tensor([0.04, 0.0, 0.95]), torch.tensor([0.16, 0.02, 0.40]))

    def capsules(frame):
        kick = torch.tensor([-0.3 + 0.09 * min(max(frame - 30, 0), 3), -0.03, 0.75])  # stops at x = −0.03
        return torch.stack([leg[0], kick]), torch.stack([leg[1], kick - torch.tensor([0.0, 0.0, 0.25])])

    previous = capsules(0)
    movable = torch.nonzero(inv_mass > 0).flatten()
    pairs = (movable.repeat_interleave(2), torch.arange(2).repeat(len(movable)))  # no broad phase needed here
    worst = math.inf
    for frame in range(1, 50):
        a, b = capsules(frame)
        for k in range(1, substeps + 1):
            s = k / substeps if interpolate else 1.0
            now = (torch.lerp(previous[0], a, s), torch.lerp(previous[1], b, s))
            cloth.substep(
                rest_t[pinned], lambda x, now=now: C.project_capsules(x, *pairs, *now, radius_a, radius_b, 0.004)
            )
        previous = (a, b)
        worst = min(worst, float(capsule_gap(cloth.x, a, b, radius_a, radius_b).min()))
        assert not torch.isnan(cloth.x).any()
    assert worst > -1e-4, worst  # no frame ends with cloth inside a capsule
    # In the kick's path the tube's wall went ahead of it (it moved > 10 cm), none was left behind.
    x = cloth.x[movable]
    path = ((x[:, 1] + 0.03).abs() < 0.04) & (x[:, 2] > 0.5) & (x[:, 2] < 0.75)
    assert path.sum() > 10
    assert (x[path, 0] > a[1, 0]).all(), x[path, 0].min()


# ----------------------------------------------------------------------------------------------
# The skirt on Anny walking (one simulation, several checks)
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def walk(anny_body, cmu_clips, skirt):
    from scale_render.motion import load_motion

    motion = load_motion(cmu_clips[MOTION]).resample(30)
    poses, trans = motion.poses[WALK], motion.trans[WALK]
    posed = anny_body.pose_numpy(poses, trans)
    sim = C.ClothSim(anny_body, skirt, fps=30)
    sim.reset(torch.as_tensor(poses[0]), torch.as_tensor(trans[0]))
    frames, strains, speeds = [sim.vertices], [sim.cloth.edge_strain()], [float(sim.cloth.v.norm(dim=1).max())]
    for f in range(1, len(poses)):
        frames.append(sim.step(posed, f))
        strains.append(sim.cloth.edge_strain())
        speeds.append(float(sim.cloth.v.norm(dim=1).max()))
    return {
        "posed": posed,
        "vertices": torch.stack(frames),
        "strain": torch.stack(strains),
        "speed": speeds,
        "faces": skirt.render_faces,
        "tube": skirt,
    }


def test_walk_is_stable(walk):
    assert not torch.isnan(walk["vertices"]).any()
    assert max(walk["speed"]) < 20.0  # m/s: bounded (the legs move at up to ~4 m/s)
    assert np.median(walk["speed"]) < 6.0
    strain = walk["strain"]
    assert strain.abs().mean() < 0.06
    assert strain.quantile(0.95, dim=1).max() < 0.25


def test_walk_skirt_stays_out_of_the_body(anny_body, walk):
    """Sampled skirt points inside the body: at most 0.5 %, and at most 0.2 % inside the trunk and
    legs (the rest is where a hand or forearm rests on the hip and leaves no room for cloth)."""
    g = torch.Generator().manual_seed(0)
    arms = torch.tensor([C.BODY_PARTS.index(p) for p in C.ONE_SIDED_PARTS])
    surface = C.BodySurface(anny_body.faces, anny_body.num_vertices)
    inside, inside_trunk_legs = [], []
    for f in range(0, len(walk["vertices"]), 4):
        v = walk["vertices"][f]
        face_ids, bary = sample_surface(v, walk["faces"], 5000, generator=g)
        points = (bary[..., None] * v[walk["faces"][face_ids]]).sum(1)
        hits = surface.update(walk["posed"].vertices[f]).query(points)
        trunk_legs = ~torch.isin(anny_body.face_parts[hits.face], arms)
        inside.append(float((hits.signed_distance < 0).float().mean()))
        inside_trunk_legs.append(float(((hits.signed_distance < 0) & trunk_legs).float().mean()))
        if f == 0:
            assert C.inside_body_fraction(points, walk["posed"].vertices[f], anny_body.faces) == inside[0]
    assert np.mean(inside) <= 0.005, inside
    assert np.mean(inside_trunk_legs) <= 0.002, inside_trunk_legs
    assert max(inside) <= 0.03, inside


def test_walk_hem_lags_the_hips(walk):
    """The hem's horizontal velocity follows the pelvis's with a delay: their correlation peaks
    at a positive lag, where a garment glued to the pelvis would peak at 0."""
    tube = walk["tube"]
    hem = walk["vertices"].view(len(walk["vertices"]), tube.rings, tube.segments + 1, 3)[:, -1, :-1]
    pelvis = walk["posed"].joints[:, 0, :2].double().numpy()
    centre = hem.mean(1)[:, :2].double().numpy()
    v_pelvis, v_hem = np.gradient(pelvis, axis=0), np.gradient(centre, axis=0)

    def correlation(lag):
        a, b = v_pelvis[: len(v_pelvis) - lag], v_hem[lag:]
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))

    scores = [correlation(lag) for lag in range(0, 13)]
    best = int(np.argmax(scores))
    assert 1 <= best <= 12, scores
    assert scores[best] > scores[0] + 0.01
    assert scores[best] > 0.6  # and it does follow the hips


def test_walk_hem_moves_with_the_legs(walk):
    """Legs apart stretch the hem along the line between the knees; legs together let it hang round."""
    tube, joints = walk["tube"], walk["posed"].joints
    hem = walk["vertices"].view(len(walk["vertices"]), tube.rings, tube.segments + 1, 3)[:, -1, :-1, :2]
    knees = (joints[:, 4] - joints[:, 5])[:, :2]
    separation = knees.norm(dim=1)
    direction = knees / separation[:, None]
    along = torch.einsum("fsc,fc->fs", hem, direction)
    extent = along.max(1).values - along.min(1).values
    apart, together = int(separation.argmax()), int(separation.argmin())
    assert separation[apart] - separation[together] > 0.2  # the clip does spread the legs
    assert extent[apart] > extent[together] + 0.05
    assert np.corrcoef(separation.numpy(), extent.numpy())[0, 1] > 0.3


def test_deterministic(anny_body, skirt, cmu_clips):
    from scale_render.motion import load_motion

    motion = load_motion(cmu_clips[MOTION]).resample(30)
    runs = []
    for _ in range(2):
        frames = C.simulate_sequence(
            anny_body, skirt, motion.poses[130:136], motion.trans[130:136], 30, settle_frames=3, transition_frames=3
        )
        runs.append(torch.stack([v for v, _, _ in frames]))
    assert torch.equal(runs[0], runs[1])
    vertices, faces, uv = next(
        iter(
            C.simulate_sequence(
                anny_body, skirt, motion.poses[130:131], motion.trans[130:131], 30, settle_frames=0, transition_frames=1
            )
        )
    )
    assert vertices.shape == (skirt.rings * (skirt.segments + 1), 3) and uv.shape == (len(vertices), 2)
    assert faces.max() < len(vertices)
