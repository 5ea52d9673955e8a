"""Simulated cloth for loose garments: a compact vectorised XPBD solver, hanging tubes, the inside test.

Why this solver (measurements in ``docs/cloth.md``): NVIDIA newton's VBD runs a
capsule-only skirt at ~0.35 s/frame on the CPU after a ~55 s compile and leaves ~1 % of particles
inside the legs. This XPBD runs the skirt against the real Anny mesh at ~0.09 s/frame with
nothing to compile, and since its collisions are projections rather than penalties, cloth
vertices end each frame outside the trunk and legs (bar a few in tight creases).

The pieces, bottom-up:

* **Topology** of a triangle mesh: unique edges (stretch constraints), pairs of vertices opposite
  each interior edge (bending constraints) and a graph colouring of all constraints, so that
  each colour group touches every particle at most once and is solved in one vectorised step.
* **XPBD** (Macklin et al. 2016, "small steps" variant of Macklin et al. 2019): predict with
  gravity and damping, project pins, distance constraints colour by colour (Gauss–Seidel between
  colours), tethers, collisions; velocities from the position change.
* **Body proxies**: tapered capsules along the SMPL bones with radii fitted to the rest mesh, and
  an exact closest-point/pseudo-normal query on the posed body mesh (:class:`BodySurface`) that
  pushes cloth out of the real surface at the end of every frame and decides
  :func:`inside_body_fraction`, the acceptance metric.
* **Garments**: :class:`HangingTube` (skirt, jacket hem) whose top ring is glued to the body by
  barycentric coordinates and whose rest shape drapes over the hips.
* **Driver**: :class:`ClothSim` / :func:`simulate_sequence` pre-roll from the standing pose,
  settle, then step through a motion with the kinematic body interpolated across substeps.
  Arms push cloth one way only (towards the trunk), once per frame, so they cannot hook it.

Bending is modelled with distance constraints between the two vertices opposite a shared edge
(not dihedral angles): it reuses the stretch kernel and colouring, has no singular gradients
near flat, and its rest lengths keep the tube's rest curvature. The price is that it also resists
in-plane compression a little, which for a garment that mostly hangs is harmless.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np
import torch
from scipy.spatial import ConvexHull, cKDTree

from scale_render.body.base import BODY_PARTS, BodyModel, PosedBody
from scale_render.geometry import face_areas, face_normals
from scale_render.motion.skeleton import JOINT_INDEX
from scale_render.synth.outfit import standing_pose

GRAVITY = 9.81
"""m/s², along −Z."""

SUBSTEPS = 32
"""Default XPBD substeps per frame (one constraint sweep each). docs/cloth.md: at 30 fps the skirt
costs 0.092 s/frame with a mean edge strain of 2.4 %; 16 substeps cost 0.069 s and strain 3.9 %."""


class torch_threads:
    """Context manager and decorator: run with ``n`` torch threads, then restore the previous count.

    Cloth tensors are small (thousands of rows), so intra-op threads only add synchronisation,
    and on a CPU shared with other work each parallel region can wait milliseconds for a core:
    measured on this machine, the colouring takes 0.3 s on one thread and 29 s on two while
    another process is busy. Everything here runs single-threaded.
    """

    def __init__(self, n: int | None = 1):
        self.n = n

    def __enter__(self):
        self.previous = torch.get_num_threads()
        if self.n:
            torch.set_num_threads(self.n)

    def __exit__(self, *exc):
        torch.set_num_threads(self.previous)

    def __call__(self, function):
        @functools.wraps(function)
        def wrapped(*args, **kwargs):
            with torch_threads(self.n):
                return function(*args, **kwargs)

        return wrapped


single_threaded = torch_threads(1)


# ----------------------------------------------------------------------------------------------
# Topology
# ----------------------------------------------------------------------------------------------


def grid_faces(rows: int, columns: int, wrap: bool) -> torch.Tensor:
    """Triangles of a rows × columns vertex grid (vertex ``r * columns + c``).

    Row r+1 lies below row r and columns advance counter-clockwise seen from above, so the
    triangles face outwards for a tube. ``wrap`` closes the last column onto the first.
    Returns: F×3 long, F = 2 (rows − 1)(columns − ¬wrap).
    """
    r, c = torch.meshgrid(torch.arange(rows - 1), torch.arange(columns if wrap else columns - 1), indexing="ij")
    c1 = (c + 1) % columns if wrap else c + 1
    top, bottom = r * columns, (r + 1) * columns
    a, b, d, e = top + c, bottom + c, top + c1, bottom + c1
    return torch.cat([torch.stack([a, b, d], -1).reshape(-1, 3), torch.stack([d, b, e], -1).reshape(-1, 3)])


def unique_edges(faces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Edges of a triangle mesh. faces: F×3 → (edges E×2 with i < j, face_edge F×3 edge ids of the
    corner pairs (0,1), (1,2), (2,0))."""
    corner_pairs = faces[:, [[0, 1], [1, 2], [2, 0]]].sort(-1).values.reshape(-1, 2)
    base = int(faces.max()) + 1
    keys, inverse = torch.unique(corner_pairs[:, 0] * base + corner_pairs[:, 1], return_inverse=True)  # sorted
    return torch.stack([keys // base, keys % base], 1), inverse.view(-1, 3)


def bending_pairs(faces: torch.Tensor) -> torch.Tensor:
    """For every edge shared by two triangles, the two vertices opposite it. F×3 → B×2."""
    _, face_edge = unique_edges(faces)
    opposite = faces[:, [2, 0, 1]]  # the corner not on edge k = (k, k+1)
    edge_ids, order = face_edge.flatten().sort(stable=True)
    opposite = opposite.flatten()[order]
    shared = edge_ids[1:] == edge_ids[:-1]
    return torch.stack([opposite[:-1][shared], opposite[1:][shared]], 1)


@single_threaded
def colour_constraints(pairs: torch.Tensor, num_particles: int) -> torch.Tensor:
    """Colour two-particle constraints so no colour touches a particle twice.

    Each colour is a maximal matching built in vectorised rounds (Luby-style): every particle votes
    for the highest-priority free constraint on it; constraints winning both votes join the colour.
    Earlier constraints have higher priority, which mimics a sequential greedy colouring: on the
    structured tube (particle degree 12) it needs 13 colours where random priorities need 16.

    Args:
        pairs: C×2 particle indices. num_particles: P.
    Returns:
        C long colour per constraint, 0..K−1 (largest groups first).
    """
    count = pairs.shape[0]
    priority = torch.arange(count - 1, -1, -1)
    colour = torch.full((count,), -1, dtype=torch.long)
    k = 0
    while (colour < 0).any():
        busy = torch.zeros(num_particles, dtype=torch.bool)
        while True:
            free = (colour < 0) & ~busy[pairs[:, 0]] & ~busy[pairs[:, 1]]
            if not free.any():
                break
            votes = torch.full((num_particles,), -1, dtype=torch.long)
            votes.scatter_reduce_(0, pairs[free].flatten(), priority[free].repeat_interleave(2), "amax")
            won = free & (votes[pairs[:, 0]] == priority) & (votes[pairs[:, 1]] == priority)
            colour[won] = k
            busy[pairs[won].flatten()] = True
        k += 1
    return colour


_COLOURINGS: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}


def cached_colouring(pairs: torch.Tensor, num_particles: int) -> torch.Tensor:
    """:func:`colour_constraints`, remembered per constraint set: every sequence of a garment
    has the same topology, and colouring it costs ~0.3 s (the greedy order needs ~700 rounds)."""
    key = (num_particles, pairs.shape[0], hash(pairs.numpy().tobytes()))
    known = _COLOURINGS.get(key)
    if known is None or not torch.equal(known[0], pairs):
        if len(_COLOURINGS) > 32:
            _COLOURINGS.clear()
        known = _COLOURINGS[key] = (pairs.clone(), colour_constraints(pairs, num_particles))
    return known[1]


def vertex_areas(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """A third of the area of the triangles around each vertex. V×3, F×3 → V."""
    share = (face_areas(vertices, faces) / 3).repeat_interleave(3)
    return torch.zeros(vertices.shape[0], dtype=vertices.dtype).index_add_(0, faces.flatten(), share)


# ----------------------------------------------------------------------------------------------
# XPBD
# ----------------------------------------------------------------------------------------------


def solve_distance_group(
    x: torch.Tensor,
    ij: torch.Tensor,
    weights: torch.Tensor,
    rest: torch.Tensor,
    alpha: torch.Tensor,
    inv_denominator: torch.Tensor,
    lam: torch.Tensor | None,
) -> None:
    """One XPBD projection of n independent distance constraints |x_j − x_i| = rest, in place.

    Δλ = (−C − α̃λ) / (w_i + w_j + α̃), Δx_j = w_j Δλ n, Δx_i = −w_i Δλ n, n = (x_j − x_i)/|·|.

    Args:
        x: P×3 positions (updated). ij: 2n particle indices (all i, then all j; no repeats).
        weights: 2×n×1 (−w_i, +w_j). rest: n. alpha: n, α̃ = compliance / h².
        inv_denominator: n, 1 / (w_i + w_j + α̃). lam: n accumulated multipliers (updated), or None
            when each substep runs one iteration (λ starts at 0 and is never read again).
    """
    ends = x[ij].view(2, -1, 3)
    d = ends[1] - ends[0]
    length = torch.linalg.vector_norm(d, dim=1).clamp_min(1e-12)
    if lam is None:
        dlam = (rest - length) * inv_denominator
    else:
        dlam = (rest - length - alpha * lam) * inv_denominator
        lam += dlam
    x.index_add_(0, ij, (weights * (d * (dlam / length)[:, None])).view(-1, 3))


def apply_tethers(x: torch.Tensor, particles: torch.Tensor, anchors: torch.Tensor, max_length: torch.Tensor) -> None:
    """Long-range attachments (Kim et al. 2012): pull particles back inside a sphere of radius
    ``max_length`` (their rest path length) around their pinned anchor. In place.

    They stop a long hanging garment from stretching under its own weight, which plain
    Gauss–Seidel over 40 rings fixes only slowly. x: P×3; particles, anchors: T; max_length: T.
    """
    origin = x[anchors]
    d = x[particles] - origin
    scale = (max_length / torch.linalg.vector_norm(d, dim=1).clamp_min(1e-12)).clamp(max=1.0)
    x[particles] = origin + d * scale[:, None]


def capsule_closest(points: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Closest points on segments. points: N×3, a, b: C×3 → (axis parameter t N×C in [0, 1],
    closest points N×C×3)."""
    ab = b - a
    t = (((points[:, None] - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0, 1)
    return t, a + t[..., None] * ab


def radial_direction(points: torch.Tensor, origin: torch.Tensor, up: torch.Tensor) -> torch.Tensor:
    """Unit directions away from the trunk's axis (the line through ``origin`` along unit ``up``),
    perpendicular to it. points: ...×3 → ...×3."""
    r = points - origin
    r = r - (r * up).sum(-1, keepdim=True) * up
    return r / torch.linalg.vector_norm(r, dim=-1, keepdim=True).clamp_min(1e-9)


def capsule_pairs(
    x: torch.Tensor, reach: torch.Tensor, a: torch.Tensor, b: torch.Tensor, radius: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Broad phase for one frame: the (particle, capsule) pairs that may touch during it.

    Args:
        x: P×3 positions at the frame start. reach: P how far each particle may get from there
            (its travel plus the capsules' travel plus margins). a, b: C×3 capsule axes at the
            frame start. radius: C the larger end radius.
    Returns:
        (particles K, capsules K) long.
    """
    _, closest = capsule_closest(x, a, b)
    gap = torch.linalg.vector_norm(x[:, None] - closest, dim=-1) - radius  # P×C
    return torch.nonzero(gap < reach[:, None], as_tuple=True)


def project_capsules(
    x: torch.Tensor,
    particles: torch.Tensor,
    capsules: torch.Tensor,
    a: torch.Tensor,
    b: torch.Tensor,
    radius_a: torch.Tensor,
    radius_b: torch.Tensor,
    margin: float,
) -> None:
    """Push particles out of tapered capsules (radius linear along the axis), in place.

    Only the broad-phase pairs are tested. Each particle leaves the capsule it is deepest in,
    along the direction from the axis (exact for a cylinder, within the taper's slope otherwise);
    overlaps are resolved over the following iterations and substeps.

    Args:
        x: P×3. particles, capsules: K pairs (movable particles only). a, b: C×3 axis ends.
        radius_a, radius_b: C. margin: cloth half-thickness kept between cloth and capsule.
    """
    if len(particles) == 0:
        return
    p, a, b = x[particles], a[capsules], b[capsules]
    t, closest = capsule_closest_pairs(p, a, b)
    offset = p - closest
    distance = torch.linalg.vector_norm(offset, dim=-1).clamp_min(1e-9)
    depth = torch.lerp(radius_a[capsules], radius_b[capsules], t) + margin - distance
    deepest = torch.full((x.shape[0],), -1.0).scatter_reduce_(0, particles, depth, "amax")
    push = torch.where((depth > 0) & (depth >= deepest[particles]), depth / distance, 0.0)
    x.index_add_(0, particles, offset * push[:, None])


def capsule_closest_pairs(points: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Closest points on segments, one segment per point. points, a, b: K×3 → (t K, closest K×3)."""
    ab = b - a
    t = (((points - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-12)).clamp(0, 1)
    return t, a + t[:, None] * ab


def project_planes(
    x: torch.Tensor, particles: torch.Tensor, points: torch.Tensor, normals: torch.Tensor, margin: float
) -> None:
    """One-sided contact planes: keep each listed particle ``margin`` in front of its plane, in
    place. x: P×3; particles: T (no repeats); points, normals: T×3 (unit)."""
    p = x[particles]
    depth = (margin - ((p - points) * normals).sum(1)).clamp_min(0)
    x[particles] = p + normals * depth[:, None]


def project_floor(x: torch.Tensor, height: float, margin: float) -> None:
    """Keep particles above the floor plane z = height, in place. x: P×3."""
    x[:, 2].clamp_(min=height + margin)


class XPBDCloth:
    """Particles with stretch and bending distance constraints, advanced by XPBD substeps.

    Args:
        positions: P×3 initial positions. faces: F×3 triangles (stretch on their edges, bending
            across their interior edges). inv_mass: P, 0 for pinned (kinematic) particles.
        rest_positions: P×3 the stress-free shape (rest lengths); default ``positions``.
        stretch_compliance, bend_compliance: XPBD compliance α (m/N); 0 is rigid.
        dt: substep length (s). iterations: constraint sweeps per substep (1 = "small steps").
        damping: velocity decay rate (1/s), a stand-in for air drag and internal friction.
        gravity: m/s² along −Z. tethers: optional (particles T, anchors T, max_length T).
    """

    @single_threaded
    def __init__(
        self,
        positions: torch.Tensor,
        faces: torch.Tensor,
        inv_mass: torch.Tensor,
        *,
        rest_positions: torch.Tensor | None = None,
        stretch_compliance: float = 0.0,
        bend_compliance: float = 1.0,
        dt: float = 1 / 600,
        iterations: int = 1,
        damping: float = 1.0,
        gravity: float = GRAVITY,
        tethers: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
    ):
        rest_positions = positions if rest_positions is None else rest_positions
        self.x = positions.float().clone()
        self.v = torch.zeros_like(self.x)
        self.inv_mass = inv_mass.float()
        self.pinned = torch.nonzero(self.inv_mass == 0).flatten()
        self.movable = (self.inv_mass > 0).float()[:, None]
        self.dt, self.iterations = dt, iterations
        self.velocity_decay = math.exp(-damping * dt)
        self.gravity_step = torch.tensor([0.0, 0.0, -gravity * dt]) * self.movable
        self.tethers = tethers

        stretch = unique_edges(faces)[0]
        bend = bending_pairs(faces)
        pairs = torch.cat([stretch, bend])
        compliance = torch.cat(
            [torch.full((len(stretch),), float(stretch_compliance)), torch.full((len(bend),), float(bend_compliance))]
        )
        self.stretch_edges = stretch
        self.stretch_rest = torch.linalg.vector_norm(
            rest_positions[stretch[:, 1]] - rest_positions[stretch[:, 0]], dim=1
        ).float()
        keep = (self.inv_mass[pairs] > 0).any(1)  # constraints between two pins do nothing
        pairs, compliance = pairs[keep], compliance[keep]
        colour = cached_colouring(pairs, self.x.shape[0])
        order = colour.argsort(stable=True)
        pairs, compliance, colour = pairs[order], compliance[order], colour[order]
        rest = torch.linalg.vector_norm(rest_positions[pairs[:, 1]] - rest_positions[pairs[:, 0]], dim=1).float()
        w = self.inv_mass[pairs]
        alpha = compliance / dt**2
        inv_denominator = 1.0 / (w.sum(1) + alpha).clamp_min(1e-12)
        self.num_colours = int(colour.max()) + 1
        self.num_constraints = int(pairs.shape[0])
        self.groups = []
        bounds = torch.searchsorted(colour, torch.arange(self.num_colours + 1))
        for start, end in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
            sl = slice(start, end)
            self.groups.append(
                (
                    torch.cat([pairs[sl, 0], pairs[sl, 1]]),
                    torch.stack([-w[sl, 0], w[sl, 1]])[..., None].contiguous(),
                    rest[sl].contiguous(),
                    alpha[sl].contiguous(),
                    inv_denominator[sl].contiguous(),
                    sl,
                )
            )

    @single_threaded
    def substep(
        self, pin_targets: torch.Tensor | None = None, collide: Callable[[torch.Tensor], None] | None = None
    ) -> None:
        """Advance by ``dt``.

        Args:
            pin_targets: len(pinned)×3 kinematic positions of the pinned particles at the end of
                the substep. collide: projects positions (P×3, in place) out of the colliders as
                they are at the end of the substep; called after each constraint sweep.
        """
        x_old = self.x.clone()
        self.v.mul_(self.velocity_decay).add_(self.gravity_step)
        self.x.add_(self.v, alpha=self.dt)
        if pin_targets is not None:
            self.x[self.pinned] = pin_targets
        lam = None if self.iterations == 1 else torch.zeros(self.num_constraints)
        for _ in range(self.iterations):
            for ij, weights, rest, alpha, inv_denominator, sl in self.groups:
                solve_distance_group(
                    self.x, ij, weights, rest, alpha, inv_denominator, None if lam is None else lam[sl]
                )
            if self.tethers is not None:
                apply_tethers(self.x, *self.tethers)
            if collide is not None:
                collide(self.x)
        torch.sub(self.x, x_old, out=self.v).div_(self.dt)

    def edge_strain(self) -> torch.Tensor:
        """Relative length change of every stretch edge, (|e| − rest) / rest. → E."""
        e = self.stretch_edges
        return torch.linalg.vector_norm(self.x[e[:, 1]] - self.x[e[:, 0]], dim=1) / self.stretch_rest - 1


# ----------------------------------------------------------------------------------------------
# Closed-mesh queries: closest point, signed distance, inside test
# ----------------------------------------------------------------------------------------------


def closest_point_on_triangles(
    p: torch.Tensor, a: torch.Tensor, b: torch.Tensor, c: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Closest points on triangles (Ericson, Real-Time Collision Detection §5.1.5).

    Args:
        p, a, b, c: ...×3 (broadcastable) query points and triangle corners.
    Returns:
        (barycentrics ...×3, region ... long: 0 interior, 1/2/3 edge ab/bc/ca, 4/5/6 corner a/b/c).
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2

    def ratio(num, den):
        return num / torch.where(den.abs() > 1e-20, den, torch.ones_like(den))

    # The closest point is a + v·ab + w·ac; start from the interior and let each region test
    # overwrite, in reverse of Ericson's order (A, B, AB, C, AC, BC, interior) so earlier wins.
    total = va + vb + vc
    v, w = ratio(vb, total), ratio(vc, total)
    region = torch.zeros(v.shape, dtype=torch.long)
    t_bc = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    t_ac, t_ab = ratio(d2, d2 - d6), ratio(d1, d1 - d3)
    zero, one = torch.zeros_like(v), torch.ones_like(v)
    cases = (
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), 2, 1 - t_bc, t_bc),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), 3, zero, t_ac),
        ((d6 >= 0) & (d5 <= d6), 6, zero, one),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1, t_ab, zero),
        ((d3 >= 0) & (d4 <= d3), 5, one, zero),
        ((d1 <= 0) & (d2 <= 0), 4, zero, zero),
    )
    for mask, code, v_case, w_case in cases:
        v = torch.where(mask, v_case, v)
        w = torch.where(mask, w_case, w)
        region = torch.where(mask, code, region)
    return torch.stack([1 - v - w, v, w], -1), region


def vertex_face_table(faces: torch.Tensor, num_vertices: int) -> torch.Tensor:
    """Faces around each vertex, padded with ``F`` (one past the last face). F×3 → V×K long."""
    flat = faces.flatten()
    vertex, order = flat.sort(stable=True)
    face = order // 3
    start = torch.searchsorted(vertex, torch.arange(num_vertices))
    rank = torch.arange(len(vertex)) - start[vertex]
    table = torch.full((num_vertices, int(rank.max()) + 1), faces.shape[0], dtype=torch.long)
    table[vertex, rank] = face
    return table


def corner_angles(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """Interior angle at each triangle corner. V×3, F×3 → F×3 radians."""
    corners = vertices[faces]
    u = corners[:, [1, 2, 0]] - corners
    w = corners[:, [2, 0, 1]] - corners
    cos = (u * w).sum(-1) / (u.norm(dim=-1) * w.norm(dim=-1)).clamp_min(1e-20)
    return torch.acos(cos.clamp(-1, 1))


@dataclass
class SurfaceHits:
    """Closest features on a mesh for N query points.

    Attributes:
        signed_distance: N, negative inside. closest: N×3 closest points. normal: N×3 unit
            pseudo-normals there. face: N triangle ids. barycentrics: N×3 of the closest point.
        region: N feature codes (see :func:`closest_point_on_triangles`).
    """

    signed_distance: torch.Tensor
    closest: torch.Tensor
    normal: torch.Tensor
    face: torch.Tensor
    barycentrics: torch.Tensor
    region: torch.Tensor

    def subset(self, mask: torch.Tensor) -> "SurfaceHits":
        return SurfaceHits(
            *(
                getattr(self, f)[mask]
                for f in ("signed_distance", "closest", "normal", "face", "barycentrics", "region")
            )
        )


class BodySurface:
    """Closest point and inside/outside on a closed, outward-oriented triangle mesh.

    The sign comes from the angle-weighted pseudo-normal of the closest feature (face, edge or
    corner; Bærentzen & Aanæs 2005), which is exact for closed manifold meshes, also at creases
    where a plain face or vertex normal test fails. Candidate triangles are those around the k
    nearest mesh vertices (scipy cKDTree), which contain the closest triangle on meshes with
    even triangle sizes such as Anny's.

    Args:
        faces: F×3 long, all of the mesh or a part of it (a part is open where it was cut; keep
            the cut away from the query points). num_vertices: V of the full vertex array.
        k: nearest vertices whose triangles are searched.
    """

    @single_threaded
    def __init__(self, faces: torch.Tensor, num_vertices: int, k: int = 4):
        self.faces = faces.long()
        self.k = k
        self.used = torch.unique(self.faces)  # the tree holds only vertices of these faces
        self.vertex_faces = vertex_face_table(self.faces, num_vertices)[self.used]
        self.face_edge = unique_edges(self.faces)[1]
        self.num_edges = int(self.face_edge.max()) + 1

    @single_threaded
    def update(self, vertices: torch.Tensor) -> "BodySurface":
        """Set the posed vertices (V×3, the full array) and the per-feature pseudo-normals; returns self."""
        self.vertices = vertices.float()
        corners = self.vertices[self.faces]
        normals = face_normals(self.vertices, self.faces)
        self.face_normal = torch.cat([normals, torch.zeros(1, 3)])  # row F: padding
        self.edge_normal = torch.zeros(self.num_edges, 3).index_add_(
            0, self.face_edge.flatten(), normals.repeat_interleave(3, 0)
        )
        weighted = corner_angles(self.vertices, self.faces)[..., None] * normals[:, None]
        self.vertex_normal = torch.zeros_like(self.vertices).index_add_(
            0, self.faces.flatten(), weighted.reshape(-1, 3)
        )
        self.tree = cKDTree(self.vertices[self.used].numpy())
        self.corners = torch.cat([corners, torch.full((1, 3, 3), 1e6)])  # far padding triangle
        # Per vertex, the longest edge of the triangles around it: a point of those triangles is
        # at most that far from the vertex.
        longest = torch.linalg.vector_norm(corners - corners.roll(1, 1), dim=-1).max(1).values
        self.reach = torch.zeros(len(self.vertices)).scatter_reduce_(
            0, self.faces.flatten(), longest.repeat_interleave(3), "amax"
        )[self.used]
        self.max_reach = float(self.reach.max())
        return self

    @single_threaded
    def query(self, points: torch.Tensor, within: float | None = None) -> "SurfaceHits":
        """Closest features of points. points: N×3 → :class:`SurfaceHits`.

        With ``within``, only points that may be closer than ``within`` to the surface get the
        exact test (their nearest vertex is within ``within`` plus the longest edge around the
        k nearest vertices); the others get signed distance +inf and no feature (face = F). So
        deep inside points are missed: only for points known to be near or outside.
        """
        points = points.float()
        n = len(points)
        bound = np.inf if within is None else within + self.max_reach
        distance, nearest = self.tree.query(points.numpy(), k=self.k, distance_upper_bound=bound)
        distance = torch.as_tensor(distance, dtype=torch.float32).reshape(n, self.k)
        nearest = torch.as_tensor(nearest, dtype=torch.long).reshape(n, self.k).clamp(max=len(self.used) - 1)
        if within is None:
            index = torch.arange(n)
        else:
            index = torch.nonzero(distance[:, 0] <= within + self.reach[nearest].max(1).values).flatten()
        signed = torch.full((n,), math.inf)
        closest, normal, bary = torch.zeros(n, 3), torch.zeros(n, 3), torch.zeros(n, 3)
        face = torch.full((n,), self.faces.shape[0], dtype=torch.long)
        region = torch.zeros(n, dtype=torch.long)
        if len(index):
            p = points[index]
            candidates = self.vertex_faces[nearest[index]].reshape(len(index), -1)  # m×M
            tri = self.corners[candidates]  # m×M×3×3
            b, r = closest_point_on_triangles(p[:, None], tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
            q = (b[..., None] * tri).sum(-2)
            best = ((q - p[:, None]) ** 2).sum(-1).argmin(1)
            rows = torch.arange(len(index))
            f, r, q, b = candidates[rows, best], r[rows, best], q[rows, best], b[rows, best]
            nrm = self.feature_normal(f, r)
            offset = p - q
            d = torch.linalg.vector_norm(offset, dim=1)
            signed[index] = torch.where((offset * nrm).sum(1) < 0, -d, d)
            closest[index], normal[index], face[index], bary[index], region[index] = q, nrm, f, b, r
        return SurfaceHits(signed, closest, normal, face, bary, region)

    def feature_normal(self, face: torch.Tensor, region: torch.Tensor) -> torch.Tensor:
        """Pseudo-normal of feature ``region`` (see :func:`closest_point_on_triangles`) of each face. → N×3 unit."""
        safe_face = face.clamp(max=self.faces.shape[0] - 1)
        edge = self.face_edge[safe_face, (region - 1).clamp(0, 2)]
        corner = self.faces[safe_face, (region - 4).clamp(0, 2)]
        normal = torch.where(
            (region == 0)[:, None],
            self.face_normal[face],
            torch.where((region <= 3)[:, None], self.edge_normal[edge], self.vertex_normal[corner]),
        )
        return normal / torch.linalg.vector_norm(normal, dim=1, keepdim=True).clamp_min(1e-12)


@single_threaded
def inside_body_fraction(points: torch.Tensor, body_vertices: torch.Tensor, body_faces: torch.Tensor) -> float:
    """Fraction of points strictly inside the closed body mesh (the cloth acceptance metric).

    points: N×3, body_vertices: V×3, body_faces: F×3 (closed and outward-oriented, e.g.
    ``body.faces``). The sign is that of the closest feature, so it is exact outside of nested
    or self-intersecting shells; Anny has those only in the head (eyeballs inside the skull),
    which no garment reaches. Checked against the generalised winding number in the tests.
    """
    surface = BodySurface(torch.as_tensor(body_faces), int(body_vertices.shape[0]))
    surface.update(torch.as_tensor(body_vertices))
    return float((surface.query(torch.as_tensor(points)).signed_distance < 0).float().mean())


# ----------------------------------------------------------------------------------------------
# Body collision proxies
# ----------------------------------------------------------------------------------------------

CAPSULE_BONES: tuple[tuple[str, str, str], ...] = (
    ("thigh.L", "left_hip", "left_knee"),
    ("thigh.R", "right_hip", "right_knee"),
    ("shin.L", "left_knee", "left_ankle"),
    ("shin.R", "right_knee", "right_ankle"),
    ("foot.L", "left_ankle", "left_foot"),
    ("foot.R", "right_ankle", "right_foot"),
)
"""Leg capsules: (body part, SMPL joint at one end, at the other). Arms have none (see :class:`ClothSim`)."""

TRUNK_SLABS: tuple[tuple[str, float], ...] = (("hips", 0.0), ("abdomen", 0.10))
"""Trunk capsules: (name, height of the fitted cross-section above the pelvis joint, m)."""


def vertex_parts(body: BodyModel) -> torch.Tensor:
    """The body part of each vertex (that of one of its faces). → V long."""
    parts = torch.zeros(body.num_vertices, dtype=torch.long)
    parts[body.faces.flatten()] = body.face_parts.repeat_interleave(3)
    return parts


@dataclass
class BodyCapsules:
    """Tapered capsules on one body: along the limb bones, and across the trunk.

    An axis end is ``joints[joint] + root_rotation @ offset``: limbs have zero offsets; the trunk
    capsules are horizontal segments carried by the pelvis, because the trunk's cross-section is
    a wide, flat stadium that no vertical capsule fits without poking out at the back.

    Attributes:
        names: C. joint_a, joint_b: C SMPL joint indices. offset_a, offset_b: C×3 in the
            model's rest frame. radius_a, radius_b: C radii (m) at the two ends.
    """

    names: tuple[str, ...]
    joint_a: torch.Tensor
    joint_b: torch.Tensor
    offset_a: torch.Tensor
    offset_b: torch.Tensor
    radius_a: torch.Tensor
    radius_b: torch.Tensor

    def select(self, names) -> "BodyCapsules":
        """The capsules named in ``names``, in their order here."""
        keep = [i for i, n in enumerate(self.names) if n in set(names)]
        index = torch.tensor(keep, dtype=torch.long)
        return BodyCapsules(
            tuple(self.names[i] for i in keep),
            self.joint_a[index],
            self.joint_b[index],
            self.offset_a[index],
            self.offset_b[index],
            self.radius_a[index],
            self.radius_b[index],
        )

    def at(
        self, joints: torch.Tensor, root_rotation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Capsules for one posed skeleton. joints: 24×3, root_rotation: 3×3 →
        (a C×3, b C×3, radius_a C, radius_b C)."""
        return (
            joints[self.joint_a] + self.offset_a @ root_rotation.T,
            joints[self.joint_b] + self.offset_b @ root_rotation.T,
            self.radius_a,
            self.radius_b,
        )


def inscribed_taper(
    a: torch.Tensor, b: torch.Tensor, surface: "BodySurface", gap: float, samples: int = 41
) -> tuple[float, float]:
    """Radii of the largest tapered capsule on axis a→b that stays ``gap`` inside a closed mesh.

    The capsule is the union of spheres along the axis, so it is inside when at every axis point
    its radius is at most the distance to the surface there. That distance is sampled along the
    axis and the linear radius with the largest mean under it is a two-variable linear program.
    a, b: 3 (inside the mesh); surface: the rest body → (radius at a, radius at b).
    """
    from scipy.optimize import linprog

    t = torch.linspace(0, 1, samples)
    room = surface.query(a + t[:, None] * (b - a)).signed_distance.abs() - gap
    room = room.clamp_min(0.0).numpy()
    t = t.numpy()
    result = linprog(c=[-1.0, -1.0], A_ub=np.stack([1 - t, t], 1), b_ub=room, bounds=[(0, None), (0, None)])
    return float(result.x[0]), float(result.x[1])


def trunk_axis(section: torch.Tensor, depth_fraction: float = 1.2) -> tuple[torch.Tensor, torch.Tensor]:
    """A horizontal axis along X through the middle of a trunk cross-section, as long as a stadium
    of radius ``depth_fraction`` × half the depth (Y) that spans the width (X).
    section: N×3 vertices of a thin horizontal slab → (end a 3, end b 3)."""
    low, high = section.min(0).values, section.max(0).values
    centre = torch.stack([(low[0] + high[0]) / 2, (low[1] + high[1]) / 2, section[:, 2].mean()])
    half = max(float(high[0] - low[0]) / 2 - depth_fraction * float(high[1] - low[1]) / 2, 0.0)
    along = torch.tensor([half, 0.0, 0.0])
    return centre - along, centre + along


@single_threaded
def fit_body_capsules(body: BodyModel, gap: float = 0.002) -> BodyCapsules:
    """Capsules for :data:`CAPSULE_BONES` and :data:`TRUNK_SLABS`, each the largest that stays
    ``gap`` inside the body in :func:`standing_pose` (:func:`inscribed_taper`). What they leave
    uncovered (flesh off the bone, the buttocks) is caught by the exact surface contacts."""
    posed = body.pose(*standing_pose())
    vertices, joints, rotation = posed.vertices[0], posed.joints[0], posed.root_rotation[0]
    surface = BodySurface(body.faces, body.num_vertices).update(vertices)
    parts = vertex_parts(body)
    names, ja, jb, oa, ob, ra, rb = [], [], [], [], [], [], []
    for part, a, b in CAPSULE_BONES:
        radius_a, radius_b = inscribed_taper(joints[JOINT_INDEX[a]], joints[JOINT_INDEX[b]], surface, gap)
        names.append(part)
        ja.append(JOINT_INDEX[a]), jb.append(JOINT_INDEX[b]), oa.append(torch.zeros(3)), ob.append(torch.zeros(3))
        ra.append(radius_a), rb.append(radius_b)
    trunk = torch.isin(parts, torch.tensor([BODY_PARTS.index(p) for p in ("torso", "thigh.L", "thigh.R")]))
    pelvis = joints[JOINT_INDEX["pelvis"]]
    for name, height in TRUNK_SLABS:
        z = pelvis[2] + height
        a, b = trunk_axis(vertices[trunk & ((vertices[:, 2] - z).abs() < 0.01)])
        radius_a, radius_b = inscribed_taper(a, b, surface, gap)
        names.append(name)
        ja.append(JOINT_INDEX["pelvis"]), jb.append(JOINT_INDEX["pelvis"])
        oa.append(rotation.T @ (a - pelvis)), ob.append(rotation.T @ (b - pelvis))
        ra.append(radius_a), rb.append(radius_b)
    return BodyCapsules(
        names=tuple(names),
        joint_a=torch.tensor(ja),
        joint_b=torch.tensor(jb),
        offset_a=torch.stack(oa),
        offset_b=torch.stack(ob),
        radius_a=torch.tensor(ra),
        radius_b=torch.tensor(rb),
    )


# ----------------------------------------------------------------------------------------------
# Hanging tube garments
# ----------------------------------------------------------------------------------------------


def hull_polar_radius(points: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Distance from the origin to the boundary of the 2-D convex hull of ``points`` along each
    angle (0 where there is no hull). points: N×2 (relative to the tube axis), angles: S → S."""
    if len(points) < 3:
        return np.zeros(len(angles))
    hull = ConvexHull(points)
    normals, offsets = hull.equations[:, :2], -hull.equations[:, 2]  # inside: n·x ≤ offset
    directions = np.stack([np.cos(angles), np.sin(angles)], 1)
    along = directions @ normals.T  # S×H
    hits = np.where(along > 1e-9, offsets / np.where(along > 1e-9, along, 1.0), np.inf)
    return np.clip(hits.min(1), 0.0, None)


def triangle_frames(corners: torch.Tensor) -> torch.Tensor:
    """A frame that moves with each triangle: columns (edge ab, edge ac, unit normal).
    corners: ...×3(corner)×3 → ...×3×3."""
    ab, ac = corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 0, :]
    normal = torch.linalg.cross(ab, ac)
    normal = normal / torch.linalg.vector_norm(normal, dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.stack([ab, ac, normal], -1)


def closest_on_mesh_brute(
    points: torch.Tensor, vertices: torch.Tensor, faces: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Closest triangle of a (small) mesh for a few points, by testing all triangles.
    points: N×3, vertices V×3, faces F×3 → (face ids N, barycentrics N×3)."""
    tri = vertices[faces]  # F×3×3
    bary, _ = closest_point_on_triangles(points[:, None], tri[None, :, 0], tri[None, :, 1], tri[None, :, 2])
    closest = (bary[..., None] * tri[None]).sum(-2)
    best = ((closest - points[:, None]) ** 2).sum(-1).argmin(1)
    rows = torch.arange(len(points))
    return best, bary[rows, best]


@dataclass
class HangingTube:
    """A tube of cloth glued to the body at its top ring and hanging from there.

    Built on the body in :func:`standing_pose`. Particle ``r * segments + s`` is on ring r (0 at
    the waist) and segment s (counter-clockwise from the back seen from above). The render mesh
    repeats segment 0 as a seam column so that material coordinates do not wrap.

    Attributes:
        name: e.g. ``"skirt"``. rings, segments: grid size.
        rest_positions: P×3 rest shape in the standing pose (P = rings × segments).
        faces: F×3 simulation triangles (closed around). inv_mass: P (0 on the top ring).
        pin_faces, pin_barycentrics, pin_offsets: S, S×3, S×3 — each top-ring particle is the
            nearest point of a body triangle (barycentrics) plus an offset in the triangle's
            frame (:func:`triangle_frames`), so it rides on the posed body exactly as at rest.
        tether_length: P rest path length down the particle's column to its top-ring anchor.
        render_index: R(S+1) particle behind each render vertex. render_faces: outward F'×3.
        material_uv: R(S+1)×2 (arc length around the ring, path length down from the waist), m.
        stretch_compliance, bend_compliance: XPBD compliances (m/N). damping: 1/s.
        rest_root_rotation: 3×3 root rotation of the standing pose.
    """

    name: str
    rings: int
    segments: int
    rest_positions: torch.Tensor
    faces: torch.Tensor
    inv_mass: torch.Tensor
    pin_faces: torch.Tensor
    pin_barycentrics: torch.Tensor
    pin_offsets: torch.Tensor
    tether_length: torch.Tensor
    render_index: torch.Tensor
    render_faces: torch.Tensor
    material_uv: torch.Tensor
    stretch_compliance: float
    bend_compliance: float
    damping: float
    rest_root_rotation: torch.Tensor

    @classmethod
    @single_threaded
    def build(
        cls,
        body: BodyModel,
        *,
        name: str = "skirt",
        waist_height: float = 0.15,
        length: float = 0.55,
        flare: float = 1.6,
        segments: int = 64,
        rings: int = 40,
        clearance: float = 0.01,
        waist_clearance: float = 0.004,
        density: float = 0.2,
        stretch_compliance: float = 0.0,
        bend_compliance: float = 0.5,
        damping: float = 1.0,
    ) -> "HangingTube":
        """Make a tube for ``body``.

        Args:
            waist_height: top ring height above the pelvis joint (m, may be negative).
            length: vertical drop from the top ring to the hem at rest (m).
            flare: hem radius / waist radius (per direction around the axis).
            segments, rings: particles around and down.
            clearance: gap to the body of the rest shape below the waist (m); waist_clearance at
                the top ring. density: kg/m². stretch_compliance, bend_compliance: m/N.
            damping: velocity decay rate (1/s).
        """
        posed = body.pose(*standing_pose())
        vertices, joints = posed.vertices[0], posed.joints[0]
        parts = vertex_parts(body)
        trunk = torch.isin(
            parts,
            torch.tensor(
                [BODY_PARTS.index(p) for p in ("torso", "thigh.L", "thigh.R", "shin.L", "shin.R", "foot.L", "foot.R")]
            ),
        )
        trunk_xyz = vertices[trunk].numpy()
        top = float(joints[JOINT_INDEX["pelvis"], 2]) + waist_height
        heights = top - np.linspace(0.0, length, rings)
        slab = 0.015

        waist = trunk_xyz[np.abs(trunk_xyz[:, 2] - top) < slab]
        centre = 0.5 * (waist[:, :2].min(0) + waist[:, :2].max(0))
        angles = math.pi / 2 + 2 * math.pi * np.arange(segments) / segments  # segment 0 at the back (+Y)
        waist_radius = hull_polar_radius(waist[:, :2] - centre, angles) + waist_clearance
        radius = np.empty((rings, segments))
        for r, z in enumerate(heights):
            section = trunk_xyz[np.abs(trunk_xyz[:, 2] - z) < slab]
            gap = waist_clearance if r == 0 else clearance
            body_radius = hull_polar_radius(section[:, :2] - centre, angles) + gap
            radius[r] = np.maximum(waist_radius * (1 + (flare - 1) * r / max(rings - 1, 1)), body_radius)
        # A skirt falls from the widest part of the hips; it never tucks back in below.
        radius = np.maximum.accumulate(radius, axis=0)
        xy = centre + radius[..., None] * np.stack([np.cos(angles), np.sin(angles)], -1)
        rest = torch.tensor(
            np.concatenate([xy, np.broadcast_to(heights[:, None, None], (rings, segments, 1))], -1), dtype=torch.float32
        ).reshape(-1, 3)

        faces = grid_faces(rings, segments, wrap=True)
        inv_mass = 1.0 / (density * vertex_areas(rest, faces))
        inv_mass[:segments] = 0.0

        # Glue the top ring to the nearest trunk triangles (Anny's pelvis belongs to the thighs).
        gluable = torch.nonzero(
            torch.isin(body.face_parts, torch.tensor([BODY_PARTS.index(p) for p in ("torso", "thigh.L", "thigh.R")]))
        ).flatten()
        pin_local, pin_bary = closest_on_mesh_brute(rest[:segments], vertices, body.faces[gluable])
        pin_faces = gluable[pin_local]
        corners = vertices[body.faces[pin_faces]]
        anchors = (pin_bary[..., None] * corners).sum(1)
        pin_offsets = torch.linalg.solve(triangle_frames(corners), rest[:segments] - anchors)

        grid = rest.view(rings, segments, 3)
        down = torch.linalg.vector_norm(grid[1:] - grid[:-1], dim=-1)
        path = torch.cat([torch.zeros(1, segments), down.cumsum(0)])  # R×S
        around = torch.linalg.vector_norm(grid.roll(-1, 1) - grid, dim=-1)
        arc = torch.cat([torch.zeros(rings, 1), around.cumsum(1)], 1)  # R×(S+1)
        columns = torch.arange(segments + 1) % segments
        render_index = (torch.arange(rings)[:, None] * segments + columns).flatten()
        material_uv = torch.stack([arc, path[:, columns]], -1).reshape(-1, 2)
        return cls(
            name=name,
            rings=rings,
            segments=segments,
            rest_positions=rest,
            faces=faces,
            inv_mass=inv_mass,
            pin_faces=pin_faces,
            pin_barycentrics=pin_bary,
            pin_offsets=pin_offsets,
            tether_length=path.flatten(),
            render_index=render_index,
            render_faces=grid_faces(rings, segments + 1, wrap=False),
            material_uv=material_uv,
            stretch_compliance=stretch_compliance,
            bend_compliance=bend_compliance,
            damping=damping,
            rest_root_rotation=posed.root_rotation[0],
        )

    def pin_targets(self, vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
        """Where the top ring is on a posed body. vertices: V×3, faces: the body's F×3 → S×3."""
        corners = vertices[faces[self.pin_faces]]  # S×3×3
        anchor = (self.pin_barycentrics[..., None] * corners).sum(1)
        return anchor + (triangle_frames(corners) @ self.pin_offsets[..., None])[..., 0]

    def tethers(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(particles, top-ring anchors, max lengths) of every particle below the top ring."""
        particles = torch.arange(self.segments, self.rings * self.segments)
        return particles, particles % self.segments, self.tether_length[particles]


def skirt(body: BodyModel, **overrides) -> HangingTube:
    """A mid-length flared skirt from the natural waist to about the knee."""
    return HangingTube.build(body, **{"name": "skirt", "waist_height": 0.15, "length": 0.55, "flare": 1.6, **overrides})


def jacket_hem(body: BodyModel, **overrides) -> HangingTube:
    """The loose lower part of a blazer: waist to 0.25 m below, slight flare, stiffer cloth."""
    return HangingTube.build(
        body,
        **{
            "name": "jacket_hem",
            "waist_height": 0.15,
            "length": 0.25,
            "flare": 1.1,
            "rings": 16,
            "density": 0.35,
            "bend_compliance": 0.01,
            "damping": 2.0,
            **overrides,
        },
    )


# ----------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------

ONE_SIDED_PARTS: tuple[str, ...] = ("upperarm.L", "upperarm.R", "forearm.L", "forearm.R", "hand.L", "hand.R")
"""Parts that are always outside a hanging garment: they push cloth towards the trunk only."""


def garment_colliders(body: BodyModel, tube: "HangingTube", reach: float = 0.3) -> tuple[str, ...]:
    """The body parts a garment collides with: all but the head that come within ``reach`` (m)
    below its hem in the standing pose (a knee-length skirt never meets the feet), always the arms."""
    posed = body.pose(*standing_pose())
    top = torch.full((len(BODY_PARTS),), -math.inf).scatter_reduce_(
        0, vertex_parts(body), posed.vertices[0, :, 2], "amax"
    )
    hem = float(tube.rest_positions[:, 2].min())
    return tuple(
        p for i, p in enumerate(BODY_PARTS) if p != "head" and (p in ONE_SIDED_PARTS or float(top[i]) > hem - reach)
    )


@dataclass
class BodyState:
    """The kinematic inputs of the cloth at one instant.

    Attributes:
        pins: S×3 top ring. capsule_a, capsule_b: C×3 capsule axes. vertices: V×3 posed body.
        trunk_origin, trunk_up: 3, 3 the trunk axis (pelvis joint, the root's up direction).
    """

    pins: torch.Tensor
    capsule_a: torch.Tensor
    capsule_b: torch.Tensor
    vertices: torch.Tensor
    trunk_origin: torch.Tensor
    trunk_up: torch.Tensor


@dataclass
class Contacts:
    """Particles near the body surface at the end of a frame and the surface features they are
    near (carried by their triangles through the next frame as contact planes)."""

    particles: torch.Tensor
    hits: SurfaceHits


class ClothSim:
    """A hanging tube on a moving body.

    Collisions, per substep, with the kinematic body interpolated linearly from the previous
    frame to the next (so fast legs cannot tunnel): (a) tapered capsules on the legs and trunk,
    (b) for particles that ended the previous frame within ``contact_radius`` of the real body
    surface, the tangent plane at their closest surface point, carried by its triangle. At the
    end of each frame particles are pushed out of the exact posed mesh and lose their inward
    velocity, so no vertex ends a frame inside the trunk or legs.

    Arms (:data:`ONE_SIDED_PARTS`) are always outside these garments, and a hand that sweeps
    through the cloth must not hook it, so they act once per frame and one way: cloth inside an
    arm is marched along a ray towards the trunk axis until it is out. Where the arm leaves no
    room for cloth (a hand resting on the hip) the cloth stays on the body instead of the two
    fighting, and ends inside the hand by at most the overlap.

    Args:
        body: the body model. tube: the garment built for it. fps: frame rate of the motion.
        substeps: XPBD substeps per frame. iterations: constraint sweeps per substep.
        floor: floor height (m) or None. capsule_margin: gap kept to the capsules (m).
        surface_margin: gap kept to the real body surface (m). contact_radius: distance below
            which a particle gets a contact plane for the next frame (m).
        colliders: body parts that collide (default :func:`garment_colliders`).
        threads: torch threads while stepping (the tensors are small: more threads only add
            synchronisation, which on a busy CPU costs milliseconds per operation).
    """

    def __init__(
        self,
        body: BodyModel,
        tube: HangingTube,
        fps: float = 30.0,
        substeps: int = SUBSTEPS,
        iterations: int = 1,
        floor: float | None = 0.0,
        capsule_margin: float = 0.004,
        surface_margin: float = 0.005,
        contact_radius: float = 0.02,
        colliders: tuple[str, ...] | None = None,
        threads: int = 1,
    ):
        self.body, self.tube, self.fps = body, tube, float(fps)
        self.substeps, self.iterations, self.threads = substeps, iterations, threads
        self.floor, self.capsule_margin, self.surface_margin = floor, capsule_margin, surface_margin
        self.contact_radius = contact_radius
        colliders = garment_colliders(body, tube) if colliders is None else tuple(colliders)
        self.capsules = fit_body_capsules(body).select(
            colliders + tuple(n for n, _ in TRUNK_SLABS if "torso" in colliders)
        )
        arms = torch.tensor([BODY_PARTS.index(p) for p in colliders if p in ONE_SIDED_PARTS], dtype=torch.long)
        rest = torch.tensor([BODY_PARTS.index(p) for p in colliders if p not in ONE_SIDED_PARTS], dtype=torch.long)
        self.surface = BodySurface(body.faces[torch.isin(body.face_parts, rest)], body.num_vertices, k=3)
        self.arm_surface = (
            BodySurface(body.faces[torch.isin(body.face_parts, arms)], body.num_vertices, k=3) if len(arms) else None
        )
        self.cloth: XPBDCloth | None = None
        self.state: BodyState | None = None
        self.contacts: Contacts | None = None
        self.pushed = 0

    def body_state(self, posed: PosedBody, index: int = 0) -> BodyState:
        """Kinematic state from frame ``index`` of a posed batch."""
        rotation = posed.root_rotation[index]
        a, b, _, _ = self.capsules.at(posed.joints[index], rotation)
        vertices = posed.vertices[index]
        return BodyState(
            self.tube.pin_targets(vertices, self.body.faces),
            a,
            b,
            vertices,
            posed.joints[index, JOINT_INDEX["pelvis"]],
            rotation[:, 2],
        )

    @torch.no_grad()
    def reset(
        self, pose: torch.Tensor, trans: torch.Tensor, settle_frames: int = 30, transition_frames: int = 15
    ) -> None:
        """Start a sequence at ``pose`` (24×3) and ``trans`` (3).

        The tube is placed on the body in the standing pose carried to the first frame's root
        (so the legs start inside it), the joints blend from rest to the first pose over
        ``transition_frames`` (scaling axis-angles is a slerp from the identity), then the cloth
        hangs for ``settle_frames`` with the body still.
        """
        with torch_threads(self.threads):
            pose, trans = torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(trans, dtype=torch.float32)
            blend = torch.linspace(0, 1, transition_frames + 1) if transition_frames > 0 else torch.ones(1)
            poses = pose[None] * blend[:, None, None]
            poses[:, 0] = pose[0]
            posed = self.body.pose(poses, trans[None].expand(len(poses), 3))
            rotation = posed.root_rotation[0] @ self.tube.rest_root_rotation.T
            origin = standing_pose()[1][0]
            start = (self.tube.rest_positions - origin) @ rotation.T + trans
            self.cloth = XPBDCloth(
                start,
                self.tube.faces,
                self.tube.inv_mass,
                rest_positions=self.tube.rest_positions,
                stretch_compliance=self.tube.stretch_compliance,
                bend_compliance=self.tube.bend_compliance,
                dt=1.0 / (self.fps * self.substeps),
                iterations=self.iterations,
                damping=self.tube.damping,
                tethers=self.tube.tethers(),
            )
            self.state = self.body_state(posed, 0)
            self.cloth.x[self.cloth.pinned] = self.state.pins
            self._update_surfaces(self.state.vertices)
            self._end_frame()
        for frame in range(1, len(poses)):
            self.advance(self.body_state(posed, frame))
        for _ in range(settle_frames):
            self.advance(self.state)

    def step(self, posed: PosedBody, index: int = 0) -> torch.Tensor:
        """Advance one frame to the body ``posed[index]``; returns the render vertices R(S+1)×3."""
        if self.cloth is None:
            raise RuntimeError("ClothSim.reset must be called before step")
        self.advance(self.body_state(posed, index))
        return self.vertices

    @torch.no_grad()
    def advance(self, target: BodyState) -> None:
        """One frame: substeps with the kinematic body interpolated from the current state to
        ``target``, then the push-out against the real body surface of ``target``."""
        with torch_threads(self.threads):
            start = self.state
            self._update_surfaces(target.vertices)
            plane_at = self._moving_planes(self.contacts, self.surface, start, target)
            radius_a, radius_b = self.capsules.radius_a, self.capsules.radius_b
            pairs = self._capsule_pairs(start, target)
            for k in range(1, self.substeps + 1):
                s = k / self.substeps
                capsules = (
                    torch.lerp(start.capsule_a, target.capsule_a, s),
                    torch.lerp(start.capsule_b, target.capsule_b, s),
                    radius_a,
                    radius_b,
                )
                planes = plane_at(s)

                def collide(x, capsules=capsules, planes=planes):
                    project_capsules(x, *pairs, *capsules, margin=self.capsule_margin)
                    project_planes(x, *planes, margin=self.surface_margin)
                    if self.floor is not None:
                        project_floor(x, self.floor, self.capsule_margin)

                self.cloth.substep(torch.lerp(start.pins, target.pins, s), collide)
            self.state = target
            self._end_frame()

    def _capsule_pairs(self, start: BodyState, target: BodyState) -> tuple[torch.Tensor, torch.Tensor]:
        """Movable particles and the capsules they may meet this frame: within their own travel
        (1.5 × velocity and a frame of gravity), the capsule's travel and 1 cm."""
        frame = 1.0 / self.fps
        cloth = self.cloth
        travel = 1.5 * torch.linalg.vector_norm(cloth.v, dim=1) * frame + 0.5 * GRAVITY * frame**2
        capsule_travel = torch.maximum(
            torch.linalg.vector_norm(target.capsule_a - start.capsule_a, dim=1),
            torch.linalg.vector_norm(target.capsule_b - start.capsule_b, dim=1),
        )
        reach = travel + self.capsule_margin + 0.01
        radius = torch.maximum(self.capsules.radius_a, self.capsules.radius_b) + capsule_travel
        particles, capsules = capsule_pairs(cloth.x, reach, start.capsule_a, start.capsule_b, radius)
        keep = cloth.inv_mass[particles] > 0
        return particles[keep], capsules[keep]

    def _update_surfaces(self, vertices: torch.Tensor) -> None:
        self.surface.update(vertices)
        if self.arm_surface is not None:
            self.arm_surface.update(vertices)

    @staticmethod
    def _moving_planes(contacts: Contacts, surface: BodySurface, start: BodyState, target: BodyState):
        """Contact planes carried by their triangles from ``start`` to ``target`` (``surface``
        already holds ``target``): a function of the substep fraction s → (particles, points, normals)."""
        hits = contacts.hits
        faces = surface.faces[hits.face]
        begin = (hits.barycentrics[..., None] * start.vertices[faces]).sum(1)
        end = (hits.barycentrics[..., None] * target.vertices[faces]).sum(1)
        normal_end = surface.feature_normal(hits.face, hits.region)

        def at(s: float):
            normal = torch.lerp(hits.normal, normal_end, s)
            return (
                contacts.particles,
                torch.lerp(begin, end, s),
                normal / torch.linalg.vector_norm(normal, dim=1, keepdim=True).clamp_min(1e-12),
            )

        return at

    def _end_frame(self) -> None:
        """Push particles out of the arms (towards the trunk), then out of the trunk and legs
        (along the pseudo-normal), cancel their inward velocity, and keep the near ones as
        contacts for the next frame. The surfaces hold the current body."""
        cloth, margin, radius = self.cloth, self.surface_margin, self.contact_radius
        movable = torch.nonzero(cloth.inv_mass > 0).flatten()
        origin, up = self.state.trunk_origin, self.state.trunk_up
        self.pushed = 0
        if self.arm_surface is not None:
            hits = self.arm_surface.query(cloth.x[movable], within=radius)
            inside = hits.signed_distance < 0.5 * margin
            arm = movable[inside & self._room_for_cloth(hits.closest, radius)]
            if len(arm):
                # March along a ray towards the trunk axis by the distance to the arm's surface.
                towards = -radial_direction(cloth.x[arm], origin, up)
                for _ in range(4):
                    depth = self.arm_surface.query(cloth.x[arm]).signed_distance
                    still = depth < 0.5 * margin
                    if not still.any():
                        break
                    cloth.x[arm[still]] += towards[still] * (depth[still].abs() + margin)[:, None]
                cloth.v[arm] -= towards * (cloth.v[arm] * towards).sum(1).clamp(max=0)[:, None]
                self.pushed += len(arm)
        hits = self.surface.query(cloth.x[movable], within=radius)
        inside = hits.signed_distance < 0.5 * margin  # contact planes leave ~margin; refresh the stragglers
        self.pushed += int(inside.sum())
        index = torch.nonzero(inside).flatten()
        for _ in range(3):  # in a crease, out along one side's normal can be into the other side
            moved, normal = movable[index], hits.normal[index]
            cloth.x[moved] = hits.closest[index] + normal * margin
            cloth.v[moved] -= normal * (cloth.v[moved] * normal).sum(1).clamp(max=0)[:, None]
            again = self.surface.query(cloth.x[moved], within=radius)
            still = again.signed_distance < 0.5 * margin
            for field in ("signed_distance", "closest", "normal", "face", "barycentrics", "region"):
                getattr(hits, field)[index] = getattr(again, field)
            index = index[still]
            if len(index) == 0:
                break
        near = hits.signed_distance < radius
        self.contacts = Contacts(movable[near], hits.subset(near))
        if self.arm_surface is not None:
            self._squeeze_under_arms(movable, hits)

    def _squeeze_under_arms(self, movable: torch.Tensor, hits: SurfaceHits) -> None:
        """Cloth still inside an arm lies where the arm nearly touches the body (no room for the
        full margin on both): move it down the body normal out of the arm, keeping 2 mm off the
        body (less lets the triangles between these vertices cut into the body), so it ends
        inside the arm only where arm and body (nearly) overlap. Positions only: the next frame's
        contacts restore the full margin once the arm has gone."""
        cloth = self.cloth
        index = torch.nonzero(hits.signed_distance < self.contact_radius).flatten()
        height = hits.signed_distance[index]
        for _ in range(3):  # the arm's surface is not parallel to the body's: step, look again
            depth = self.arm_surface.query(cloth.x[movable[index]], within=self.contact_radius).signed_distance
            inside = (depth < 0) & (height > 0.002)
            if not inside.any():
                return
            index, height = index[inside], (height[inside] + depth[inside] - 0.001).clamp_min(0.002)
            cloth.x[movable[index]] = hits.closest[index] + hits.normal[index] * height[:, None]

    def _room_for_cloth(self, arm_points: torch.Tensor, radius: float) -> torch.Tensor:
        """Whether arm surface points are far enough from the trunk and legs for cloth to lie
        between (a hand resting on the hip is not: there the cloth stays on the body and the
        hand passes through it, rather than the two fighting). arm_points: N×3 → N bool."""
        if len(arm_points) == 0:
            return torch.zeros(0, dtype=torch.bool)
        gap = self.surface.query(arm_points, within=radius).signed_distance
        return gap > 2 * self.surface_margin + 0.001

    @property
    def vertices(self) -> torch.Tensor:
        """Render vertices R(S+1)×3 (the seam column repeats segment 0)."""
        return self.cloth.x[self.tube.render_index].clone()

    def mesh(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(vertices R(S+1)×3, outward faces F×3, material_uv R(S+1)×2) for a SurfacePiece."""
        return self.vertices, self.tube.render_faces, self.tube.material_uv


def simulate_sequence(
    body: BodyModel,
    tube: HangingTube,
    poses,
    trans,
    fps: float,
    substeps: int = SUBSTEPS,
    iterations: int = 1,
    settle_frames: int = 30,
    transition_frames: int = 15,
    chunk: int = 32,
    **options,
) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Simulate a tube through a motion; yields per frame (vertices, faces, material_uv).

    Args:
        poses: F×24×3 axis-angle, trans: F×3 (tensors or arrays). fps: frames per second.
        substeps, iterations: see :class:`ClothSim`. settle_frames: frames of hanging still at the
            first pose. transition_frames: frames blending from the standing pose to the first.
        chunk: frames posed per batch. options: more :class:`ClothSim` arguments.
    """
    poses = torch.as_tensor(poses, dtype=torch.float32)
    trans = torch.as_tensor(trans, dtype=torch.float32)
    sim = ClothSim(body, tube, fps=fps, substeps=substeps, iterations=iterations, **options)
    with torch.no_grad():
        sim.reset(poses[0], trans[0], settle_frames=settle_frames, transition_frames=transition_frames)
        yield sim.mesh()
        for begin in range(0, len(poses), chunk):
            posed = body.pose(poses[begin : begin + chunk], trans[begin : begin + chunk])
            for i in range(len(posed.vertices)):
                if begin + i == 0:
                    continue
                sim.step(posed, i)
                yield sim.mesh()
