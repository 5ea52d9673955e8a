"""Fitted garments on the body's own mesh: T-shirt, jacket top, trousers, fitted top, plus bare skin.

Every visible body face is refined into a lattice of 16 faces (5–6 mm edges, fine enough for
folds a few centimetres long and for hems that do not zigzag at the body's 2 cm resolution). A
garment is the set of lattice faces its *cut* covers (decided once, from the canonical T-pose
geometry and the faces' body parts), displaced along the posed body normals by an offset field:

    offset = rest offset (ease of the cut: tight on the shoulders and waistband, loose at hems)
             with the back's ease reduced when the arms reach forward (the back stretches)
             + compression folds at bent elbows, knees and hips
             + a little sag where loose cloth faces the ground
             capped where the pose brings body parts together (arm against trunk, hand on thigh)

Every garment vertex keeps *material coordinates* (metres, from cylinders around the canonical
torso and limb axes) so its pattern moves with the cloth. Layered garments share lattice vertices
where they overlap (the shirt hem over the trousers' waistband); there the outer offset is kept a
few millimetres above the inner one, so the outer garment is always strictly outside. The skin
piece is every visible face no garment covers: whole body faces, plus the bare lattice faces of
body faces a garment edge crosses.

Frames: the *canonical* body is the T-pose standing upright at the origin (Z up, metres, facing
−Y, character's left on +X, pelvis joint at 0). Anny's own rest mesh is an A-pose with bent
elbows; the T-pose gives straight limb axes, so limb coordinates and fold rings are simple there.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from scipy.spatial import ConvexHull

from scale_render.body.base import BODY_PARTS, BodyModel, PosedBody
from scale_render.geometry import vertex_normals
from scale_render.motion.skeleton import JOINT_INDEX
from scale_render.synth.outfit import Outfit, Pattern, SurfacePiece, standing_pose

"""Root axis-angle of an upright body in the Z-up world (SMPL's Y-up rest turned +90° about X)."""

REFINE_LEVELS = 2
"""Each body face becomes 4**levels garment faces: the body's 2–2.5 cm edges become 5–6 mm, fine
enough for fold rings with a 4–5 cm wavelength."""

LAYER_GAP = 0.004
"""Metres the outer garment keeps above the inner one where they share body faces."""

_J = JOINT_INDEX

_CANONICAL: "weakref.WeakKeyDictionary[BodyModel, CanonicalBody]" = weakref.WeakKeyDictionary()
_LATTICES: "weakref.WeakKeyDictionary[BodyModel, dict[int, BodyLattice]]" = weakref.WeakKeyDictionary()


# --------------------------------------------------------------------------------------------
# Canonical body and landmarks
# --------------------------------------------------------------------------------------------


@dataclass
class CanonicalBody:
    """The body in its canonical T-pose, with the landmarks the garment cuts refer to.

    Attributes:
        vertices: V×3 canonical positions (pelvis joint at the origin, Z up, facing −Y).
        normals: V×3 unit vertex normals (surface faces only).
        joints: 24×3 canonical SMPL joint positions. root_rotation: 3×3, as :class:`PosedBody` gives it.
        faces: F×3. face_parts: F into BODY_PARTS. internal: F bool (eyes, mouth: never covered).
        waist_z: height of the natural waist (the narrowest torso girth between hips and ribs).
        ankle_z, knee_z, hip_z, neck_z: joint heights.
    """

    vertices: torch.Tensor
    normals: torch.Tensor
    joints: torch.Tensor
    root_rotation: torch.Tensor
    faces: torch.Tensor
    face_parts: torch.Tensor
    internal: torch.Tensor
    waist_z: float
    ankle_z: float
    knee_z: float
    hip_z: float
    neck_z: float

    def joint(self, name: str) -> torch.Tensor:
        return self.joints[_J[name]]


def plane_section(vertices: np.ndarray, edges: np.ndarray, z: float) -> np.ndarray:
    """Where the mesh edges cross the horizontal plane at height ``z``. V×3, E×2 → K×3."""
    a, b = vertices[edges[:, 0]], vertices[edges[:, 1]]
    crossing = (a[:, 2] - z) * (b[:, 2] - z) < 0
    a, b = a[crossing], b[crossing]
    t = (z - a[:, 2]) / (b[:, 2] - a[:, 2])
    return a + t[:, None] * (b - a)


def natural_waist_height(
    vertices: np.ndarray, faces: np.ndarray, low: float, high: float, half_width: float = 0.22, step: float = 0.005
) -> float:
    """Height of the smallest horizontal girth of the trunk between ``low`` and ``high``.

    Args:
        vertices: V×3 canonical positions; the arms must be away from the trunk (T-pose), and
            only the section within ``half_width`` of the mid-plane counts. faces: F×3.
    Returns:
        the section height (metres) whose convex-hull perimeter (a tape measure's girth) is smallest.
    """
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    heights = np.arange(low, high, step)
    girths = []
    for z in heights:
        section = plane_section(vertices, edges, z)
        section = section[np.abs(section[:, 0]) < half_width]
        girths.append(ConvexHull(section[:, :2]).area)  # a 2-D hull's "area" is its perimeter
    return float(heights[int(np.argmin(girths))])


def canonical_body(body: BodyModel) -> CanonicalBody:
    """Pose ``body`` in the canonical T-pose and measure its landmarks (cached per body)."""
    if body in _CANONICAL:
        return _CANONICAL[body]
    with torch.no_grad():
        posed = body.pose(*standing_pose(height=0.0))
    vertices, joints = posed.vertices[0].float(), posed.joints[0].float()
    surface = body.faces[~body.internal_face_mask]
    pelvis_z, spine3_z = float(joints[_J["pelvis"], 2]), float(joints[_J["spine3"], 2])
    canon = CanonicalBody(
        vertices=vertices,
        normals=vertex_normals(vertices, surface),
        joints=joints,
        root_rotation=posed.root_rotation[0].float(),
        faces=body.faces,
        face_parts=body.face_parts,
        internal=body.internal_face_mask,
        waist_z=natural_waist_height(vertices.numpy(), surface.numpy(), pelvis_z + 0.05, spine3_z - 0.03),
        ankle_z=float(joints[_J["left_ankle"], 2]),
        knee_z=float(joints[_J["left_knee"], 2]),
        hip_z=float(joints[_J["left_hip"], 2]),
        neck_z=float(joints[_J["neck"], 2]),
    )
    _CANONICAL[body] = canon
    return canon


# --------------------------------------------------------------------------------------------
# Smooth scalar helpers
# --------------------------------------------------------------------------------------------


def smoothstep(edge0: float, edge1: float, x: torch.Tensor) -> torch.Tensor:
    """C1 ramp from 0 at ``edge0`` to 1 at ``edge1`` (either order). ...→... in [0, 1]."""
    t = ((x - edge0) / (edge1 - edge0)).clamp(0, 1)
    return t * t * (3 - 2 * t)


def smooth_knots(x: torch.Tensor, knots: list[float], values: list[float]) -> torch.Tensor:
    """C1 interpolation through (knot, value) pairs with smoothstep between neighbours; constant
    outside. ``knots`` strictly increasing. N → N."""
    out = torch.full_like(x, values[0])
    for k in range(1, len(knots)):
        out = out + (values[k] - values[k - 1]) * smoothstep(knots[k - 1], knots[k], x)
    return out


def unit(v: torch.Tensor) -> torch.Tensor:
    """...×3 → ...×3 of unit length (zero stays zero)."""
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-9)


def gaussian_bump(points: torch.Tensor, centre: torch.Tensor, sigma: float) -> torch.Tensor:
    """exp(−|p − c|² / 2σ²). N×3 → N."""
    return torch.exp(-((points - centre) ** 2).sum(-1) / (2 * sigma**2))


# --------------------------------------------------------------------------------------------
# Limb coordinates
# --------------------------------------------------------------------------------------------


def segment_parameter(points: torch.Tensor, start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """Position along a bone: 0 at ``start``, 1 at ``end`` (projection, unclamped). N×3 → N."""
    axis = end - start
    return ((points - start) @ axis) / (axis @ axis)


def side_parameter(points: torch.Tensor, canon: CanonicalBody, start: str, end: str) -> torch.Tensor:
    """:func:`segment_parameter` along the left bone for points with x > 0, the right bone
    otherwise (``start``/``end`` are SMPL joint names without the ``left_``/``right_`` prefix)."""
    left = segment_parameter(points, canon.joint(f"left_{start}"), canon.joint(f"left_{end}"))
    right = segment_parameter(points, canon.joint(f"right_{start}"), canon.joint(f"right_{end}"))
    return torch.where(points[:, 0] > 0, left, right)


def orthonormal_frame(axis: torch.Tensor, reference: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(a, e1, e2): unit ``axis``, ``reference`` made perpendicular to it, and a × e1. 3 → 3 each."""
    a = axis / axis.norm()
    e1 = reference - (reference @ a) * a
    e1 = e1 / e1.norm()
    return a, e1, torch.linalg.cross(a, e1)


def cylindrical_coordinates(
    points: torch.Tensor, origin: torch.Tensor, axis: torch.Tensor, reference: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Coordinates around a line.

    Args:
        points: N×3. origin: 3, a point of the line. axis: 3, its direction.
        reference: 3, the direction of angle 0 (made perpendicular to the axis).
    Returns:
        (axial N metres along ``axis``, angle N in (−π, π] turning from ``reference`` towards
        axis × reference, radius N metres).
    """
    a, e1, e2 = orthonormal_frame(axis, reference)
    d = points - origin
    axial = d @ a
    x, y = d @ e1, d @ e2
    return axial, torch.atan2(y, x), torch.sqrt(x * x + y * y)


# --------------------------------------------------------------------------------------------
# Garment cuts: which canonical points a garment covers
# --------------------------------------------------------------------------------------------


def part_mask(face_parts: torch.Tensor, names: tuple[str, ...]) -> torch.Tensor:
    """N bool: which of N body-part ids (index into BODY_PARTS) are one of ``names``
    ("upperarm" matches both sides)."""
    wanted = [i for i, p in enumerate(BODY_PARTS) if p in names or p.split(".")[0] in names]
    return torch.isin(face_parts, torch.tensor(wanted))


def neckline_drop(points: torch.Tensor, canon: CanonicalBody, front: float, side: float, back: float) -> torch.Tensor:
    """How far below the neck joint a round neckline runs at each point's bearing around the neck.

    The drop blends ``front`` (bearing −Y), ``side`` and ``back`` (bearing +Y) smoothly with the
    cosine of the bearing. N×3 → N metres.
    """
    neck = canon.joint("neck")
    bearing_cos = -(points[:, 1] - neck[1]) / (points[:, :2] - neck[:2]).norm(dim=-1).clamp_min(1e-6)
    forward, backward = bearing_cos.clamp_min(0), (-bearing_cos).clamp_min(0)
    return side + (front - side) * forward**1.5 + (back - side) * backward


def round_neck_hole(
    points: torch.Tensor,
    canon: CanonicalBody,
    front: float = 0.07,
    side: float = 0.025,
    back: float = 0.015,
    max_radius: float = 0.12,
) -> torch.Tensor:
    """N bool: points inside a round (crew or scoop) neck opening, left uncovered.

    Args:
        front, side, back: drop of the neckline below the neck joint (metres).
        max_radius: horizontal distance from the neck axis beyond which nothing is cut (keeps
            the shoulders covered).
    """
    neck = canon.joint("neck")
    radius = (points[:, :2] - neck[:2]).norm(dim=-1)
    below_neck = neck[2] - points[:, 2]
    return (below_neck < neckline_drop(points, canon, front, side, back)) & (radius < max_radius)


def v_neck_hole(points: torch.Tensor, canon: CanonicalBody, depth: float = 0.23, slope: float = 2.6) -> torch.Tensor:
    """N bool: points inside a jacket's V opening (the lapels' V in front, a round neck elsewhere).

    Args:
        depth: how far below the neck joint the V's point lies (metres).
        slope: how fast the V's sides rise per metre away from the midline.
    """
    neck = canon.joint("neck")
    in_front = points[:, 1] < neck[1] - 0.02
    below_neck = neck[2] - points[:, 2]
    v_cut = in_front & (below_neck < depth - slope * points[:, 0].abs())
    return v_cut | round_neck_hole(points, canon, front=0.05, side=0.03, back=0.02)


def tshirt_cut(
    points: torch.Tensor,
    parts: torch.Tensor,
    canon: CanonicalBody,
    sleeve_end: float = 0.4,
    hem_below_hips: float = 0.03,
) -> torch.Tensor:
    """N bool, points under a T-shirt: the trunk from the hips up, the shoulders, the upper arms to
    ``sleeve_end`` of the way to the elbows, and a crew neck leaving the neck and the top of the
    chest bare.

    Args:
        points: N×3 canonical positions. parts: N their body parts (index into BODY_PARTS).
    """
    arm = part_mask(parts, ("shoulder", "upperarm", "forearm", "hand"))
    bare_parts = part_mask(parts, ("head", "hand", "forearm", "shin", "foot"))
    sleeve_ok = ~arm | (side_parameter(points, canon, "shoulder", "elbow") < sleeve_end)
    above_hem = points[:, 2] > canon.hip_z - hem_below_hips
    return ~bare_parts & sleeve_ok & above_hem & ~round_neck_hole(points, canon)


def jacket_cut(
    points: torch.Tensor, parts: torch.Tensor, canon: CanonicalBody, cuff: float = 0.93, hem_above_hips: float = 0.0
) -> torch.Tensor:
    """N bool, points under a jacket top: the trunk down to the hip line, full sleeves to just
    above the wrists (``cuff`` of the way from elbow to wrist), a V neckline."""
    bare_parts = part_mask(parts, ("head", "hand", "shin", "foot"))
    lower_arm = part_mask(parts, ("forearm", "hand"))
    sleeve_ok = ~lower_arm | (side_parameter(points, canon, "elbow", "wrist") < cuff)
    above_hem = points[:, 2] > canon.hip_z + hem_above_hips
    return ~bare_parts & sleeve_ok & above_hem & ~v_neck_hole(points, canon)


def trousers_cut(
    points: torch.Tensor, parts: torch.Tensor, canon: CanonicalBody, cuff_above_ankle: float = 0.05
) -> torch.Tensor:
    """N bool, points under long trousers: from the natural waist down over hips, thighs and
    shins to just above the ankles."""
    legs = part_mask(parts, ("torso", "thigh", "shin"))
    z = points[:, 2]
    return legs & (z < canon.waist_z) & (z > canon.ankle_z + cuff_above_ankle)


def fitted_top_cut(
    points: torch.Tensor, parts: torch.Tensor, canon: CanonicalBody, hem_below_waist: float = 0.0
) -> torch.Tensor:
    """N bool, points under a sleeveless fitted top: a body whose top edge runs from a scoop
    neck (lower in front than behind) down into the armholes, two straps over the shoulders, and
    the hem at the natural waist (where a skirt's waistband starts)."""
    bare_parts = part_mask(parts, ("head", "hand", "forearm", "upperarm", "shin", "foot"))
    x, z = points[:, 0].abs(), points[:, 2]
    shoulder_z = float(canon.joint("left_shoulder")[2])
    behind = (points[:, 1] > canon.joint("neck")[1]).float()
    centre_line = canon.neck_z - 0.11 + 0.04 * behind
    top_line = centre_line + (shoulder_z - 0.08 - centre_line) * smoothstep(0.06, 0.15, x)
    strap = (x - 0.095).abs() < 0.022
    return ~bare_parts & ((z < top_line) | strap) & (z > canon.waist_z - hem_below_waist)


# --------------------------------------------------------------------------------------------
# Refinement: each covered body face → a lattice of 4**levels faces
# --------------------------------------------------------------------------------------------


@dataclass
class RefinedSurface:
    """A lattice refinement of a set of body faces. Fine vertex i is the body point
    ``Σ_k corner_weights[i, k] · body_vertices[corner_ids[i, k]]``.

    Attributes:
        corner_ids: N×3 long body vertex ids. corner_weights: N×3 barycentric weights.
        faces: M×3 fine triangles (same orientation as the body's). coarse_face: M body face ids.
        keys: N int64 identifying a fine vertex by its body-barycentric position (equal across
            refinements of face sets that share it).
    """

    corner_ids: torch.Tensor
    corner_weights: torch.Tensor
    faces: torch.Tensor
    coarse_face: torch.Tensor
    keys: torch.Tensor

    def interpolate(self, values: torch.Tensor) -> torch.Tensor:
        """Body-vertex values V×C → fine-vertex values N×C."""
        return (values[self.corner_ids] * self.corner_weights[..., None]).sum(1)


def triangle_lattice(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The regular subdivision of a triangle into n² triangles.

    Returns:
        (points P×3 int barycentric coordinates summing to n, triangles T×3 indices into points,
        oriented like the corners (1,0,0), (0,1,0), (0,0,1)).
    """
    points = [(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)]
    # Upward triangles sit on each point of sum n − 1, downward ones between them; the
    # orientation of both kinds is fixed afterwards by the sign of their barycentric determinant.
    index = {p: k for k, p in enumerate(points)}
    triangles = []
    for i in range(n):
        for j in range(n - i):
            k = n - 1 - i - j
            triangles.append((index[(i + 1, j, k)], index[(i, j + 1, k)], index[(i, j, k + 1)]))
            if k >= 1:
                triangles.append((index[(i, j + 1, k)], index[(i + 1, j, k)], index[(i + 1, j + 1, k - 1)]))
    return np.array(points), _orient_lattice(np.array(points), np.array(triangles))


def _orient_lattice(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Flip lattice triangles whose barycentric determinant is negative (so all keep the
    orientation of the parent triangle)."""
    det = np.linalg.det(points[triangles].astype(float))
    flipped = triangles.copy()
    flipped[det < 0] = flipped[det < 0][:, [0, 2, 1]]
    return flipped


def fine_vertex_keys(ids: np.ndarray, weights: np.ndarray, num_vertices: int) -> np.ndarray:
    """A unique int64 per body-barycentric point.

    Args:
        ids: K×3 body vertex ids of the corners. weights: K×3 integer lattice weights (sum ≤ 7).
        num_vertices: the body's vertex count (sets the bits per id).
    Returns:
        K int64: the (id, weight) pairs with non-zero weight, sorted by id, packed into one integer.
    """
    id_bits = max(1, int(num_vertices).bit_length())
    pair_bits = id_bits + 3
    if 3 * pair_bits > 63:
        raise ValueError(f"a body with {num_vertices} vertices is too large for 64-bit vertex keys")
    ids = np.where(weights > 0, ids, (1 << id_bits) - 1)  # zero-weight corners carry no identity
    order = np.argsort(ids, axis=1, kind="stable")
    ids = np.take_along_axis(ids, order, 1).astype(np.int64)
    weights = np.take_along_axis(weights, order, 1).astype(np.int64)
    packed = (ids << 3) | weights
    return (packed[:, 0] << (2 * pair_bits)) | (packed[:, 1] << pair_bits) | packed[:, 2]


def refine_faces(
    faces: torch.Tensor, face_ids: torch.Tensor, num_vertices: int, levels: int = REFINE_LEVELS
) -> RefinedSurface:
    """Refine body faces ``faces[face_ids]`` into a shared-vertex lattice mesh.

    Args:
        faces: F×3 body faces. face_ids: M0 long, the faces to refine. num_vertices: V.
    Returns:
        :class:`RefinedSurface` with M0·4**levels faces; vertices on shared body edges are shared.
    """
    n = 2**levels
    lattice_points, lattice_tris = triangle_lattice(n)
    corners = faces[face_ids].numpy()  # M0×3
    ids = np.broadcast_to(corners[:, None, :], (len(corners), len(lattice_points), 3)).reshape(-1, 3)
    weights = np.broadcast_to(lattice_points[None], (len(corners), len(lattice_points), 3)).reshape(-1, 3)
    keys = fine_vertex_keys(ids, weights, num_vertices)
    unique_keys, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    fine_faces = inverse.reshape(len(corners), len(lattice_points))[:, lattice_tris].reshape(-1, 3)
    return RefinedSurface(
        corner_ids=torch.from_numpy(ids[first].copy()).long(),
        corner_weights=torch.from_numpy(weights[first] / n).float(),
        faces=torch.from_numpy(fine_faces).long(),
        coarse_face=face_ids.repeat_interleave(len(lattice_tris)),
        keys=torch.from_numpy(unique_keys),
    )


def boundary_loops(faces: torch.Tensor) -> list[torch.Tensor]:
    """The open edges of a mesh chained into loops.

    Args:
        faces: M×3 oriented triangles of a manifold-with-boundary mesh.
    Returns:
        list of K long vertex-id tensors, each a closed loop in the faces' winding order.
    """
    edges = torch.cat([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).numpy()
    undirected = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    open_edges = edges[counts[inverse.reshape(-1)] == 1]
    successor = {int(a): int(b) for a, b in open_edges}
    loops, seen = [], set()
    for start in sorted(successor):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = successor[v]
        loops.append(torch.tensor(loop))
    return loops


def face_components(faces: np.ndarray) -> np.ndarray:
    """Edge-connected components of a triangle set. M×3 → M component labels."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1).astype(np.int64)
    keys = edges[:, 0] * (int(faces.max()) + 1) + edges[:, 1]
    owner = np.tile(np.arange(len(faces)), 3)
    order = np.argsort(keys, kind="stable")
    same = keys[order[1:]] == keys[order[:-1]]  # consecutive equal keys: two faces on one edge
    a, b = owner[order[1:]][same], owner[order[:-1]][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(len(faces), len(faces)))
    return connected_components(graph, directed=False)[1]


@dataclass
class BodyLattice:
    """The refinement of every visible body face, shared by all garments of a body (so layered
    garments share vertices exactly where they overlap).

    Attributes:
        surface: :class:`RefinedSurface` of the non-internal faces.
        parts: M body part of each fine face. centroids: M×3 canonical fine-face centroids.
        points: N×3 canonical fine-vertex positions. normals: N×3 canonical unit normals.
    """

    surface: RefinedSurface
    parts: torch.Tensor
    centroids: torch.Tensor
    points: torch.Tensor
    normals: torch.Tensor


def body_lattice(body: BodyModel, canon: CanonicalBody, levels: int = REFINE_LEVELS) -> BodyLattice:
    """The refined visible body (cached per body and level)."""
    cached = _LATTICES.setdefault(body, {})
    if levels in cached:
        return cached[levels]
    surface = refine_faces(body.faces, (~body.internal_face_mask).nonzero()[:, 0], body.num_vertices, levels)
    points = surface.interpolate(canon.vertices)
    lattice = BodyLattice(
        surface=surface,
        parts=body.face_parts[surface.coarse_face],
        centroids=points[surface.faces].mean(1),
        points=points,
        normals=unit(surface.interpolate(canon.normals)),
    )
    cached[levels] = lattice
    return lattice


def clean_cut(covered: torch.Tensor, faces: torch.Tensor, min_fraction: float = 0.01) -> torch.Tensor:
    """Drop the slivers a cut leaves: covered islands and bare holes smaller than
    ``min_fraction`` of the garment (a garment is a few large pieces of cloth).

    Args:
        covered: M bool fine faces under the garment. faces: M×3 the fine faces.
    Returns:
        M bool.
    """
    covered = covered.clone()
    size = int(covered.sum())
    for value in (True, False):
        chosen = (covered == value).nonzero()[:, 0]
        labels = face_components(faces[chosen].numpy())
        counts = np.bincount(labels)
        small = counts[labels] < min_fraction * size
        covered[chosen[torch.from_numpy(small)]] = not value
    return covered


def coarse_coverage(lattice: BodyLattice, covered: torch.Tensor, num_faces: int) -> torch.Tensor:
    """F bool: body faces at least partly under a garment, from its fine-face mask M bool."""
    mask = torch.zeros(num_faces, dtype=torch.bool)
    mask[lattice.surface.coarse_face[covered]] = True
    return mask


def uncovered_skin_faces(internal: torch.Tensor, coverages: list[torch.Tensor]) -> torch.Tensor:
    """F bool: body faces that are entirely bare skin: neither internal nor (even partly) under
    any garment. Faces only partly covered give their bare fine faces to the skin instead
    (:func:`bare_fine_faces`).

    Args:
        internal: F bool internal-face mask. coverages: F bool masks of the garments worn.
    """
    covered = torch.zeros_like(internal)
    for mask in coverages:
        covered |= mask
    return ~internal & ~covered


def bare_fine_faces(lattice: BodyLattice, fine_covers: list[torch.Tensor], bare_coarse: torch.Tensor) -> torch.Tensor:
    """K long lattice faces that are skin inside partly covered body faces: under no garment and
    not inside an entirely bare body face (which the skin piece draws whole).

    Args:
        fine_covers: M bool lattice-face masks of the garments. bare_coarse: F bool from
            :func:`uncovered_skin_faces`.
    """
    covered = torch.zeros(len(lattice.surface.faces), dtype=torch.bool)
    for mask in fine_covers:
        covered |= mask
    return (~covered & ~bare_coarse[lattice.surface.coarse_face]).nonzero()[:, 0]


def sub_surface(surface: RefinedSurface, face_ids: torch.Tensor) -> tuple[RefinedSurface, torch.Tensor]:
    """Some faces of a lattice as a compact surface.

    Returns:
        (the surface with its own vertex numbering, N long lattice vertex id of each vertex).
    """
    used, faces = torch.unique(surface.faces[face_ids], return_inverse=True)
    return RefinedSurface(
        corner_ids=surface.corner_ids[used],
        corner_weights=surface.corner_weights[used],
        faces=faces,
        coarse_face=surface.coarse_face[face_ids],
        keys=surface.keys[used],
    ), used


# --------------------------------------------------------------------------------------------
# Material coordinates: cylinders around the canonical torso and limb axes, cut at a seam
# --------------------------------------------------------------------------------------------


@dataclass
class CylinderChart:
    """A tubular pattern piece: material coordinates (angle × radius, axial position) around a
    line, cut where the angle wraps (±π, opposite ``reference``), like a seam.

    Attributes:
        radius: "median": one radius for the whole piece (lines of constant angle stay straight
            along the tube, as the warp of a woven cloth does); "profile": the mean radius of
            the cross-section at each axial position (true arc lengths, so a print keeps its
            size where a limb tapers).
    """

    origin: torch.Tensor
    axis: torch.Tensor
    reference: torch.Tensor
    radius: str = "median"


@dataclass
class PlaneChart:
    """A flat pattern piece: material coordinates are the projections on two directions."""

    origin: torch.Tensor
    u_axis: torch.Tensor
    v_axis: torch.Tensor


def mean_radius_profile(axial: torch.Tensor, radius: torch.Tensor, bin_size: float = 0.02) -> torch.Tensor:
    """Each point's mean cross-section radius at its axial position (binned, then smoothed), so
    that angle × radius is an arc length that does not fold where the section is not round.

    Args:
        axial, radius: N cylindrical coordinates of one chart's points.
    Returns:
        N metres.
    """
    bins = torch.floor((axial - axial.min()) / bin_size).long()
    count = torch.zeros(int(bins.max()) + 1).index_add_(0, bins, torch.ones_like(radius))
    total = torch.zeros_like(count).index_add_(0, bins, radius)
    filled = count > 0
    centres = (torch.arange(len(count)) + 0.5) * bin_size + axial.min()
    profile = np.interp(centres.numpy(), centres[filled].numpy(), (total[filled] / count[filled]).numpy())
    profile = np.convolve(np.pad(profile, 1, mode="edge"), np.ones(3) / 3, mode="valid")
    return torch.from_numpy(np.interp(axial.numpy(), centres.numpy(), profile)).float()


def chart_coordinates(
    points: torch.Tensor, chart: CylinderChart | PlaneChart
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Raw coordinates of points on one chart.

    Returns:
        (a N: angle for a cylinder, u for a plane; b N: axial position or v; scale N: the
        metres per unit of ``a``).
    """
    if isinstance(chart, PlaneChart):
        d = points - chart.origin
        return d @ chart.u_axis, d @ chart.v_axis, torch.ones(len(points))
    axial, angle, radius = cylindrical_coordinates(points, chart.origin, chart.axis, chart.reference)
    scale = mean_radius_profile(axial, radius) if chart.radius == "profile" else radius.median().expand(len(points))
    return angle, axial, scale


@dataclass
class ChartedMesh:
    """A garment's faces re-indexed so that every chart, and every cylinder's seam, has its own
    copies of the vertices it touches (copies coincide in space: the mesh has no cracks).

    Attributes:
        source: P long, the garment vertex each piece vertex copies. faces: M×3 into the copies.
        material_uv: P×2 metres.
    """

    source: torch.Tensor
    faces: torch.Tensor
    material_uv: torch.Tensor


def chart_material_coordinates(
    points: torch.Tensor, faces: torch.Tensor, face_chart: torch.Tensor, charts: list
) -> ChartedMesh:
    """Split a mesh along chart borders and cylinder seams and give every copy its coordinates.

    Args:
        points: N×3 canonical vertex positions. faces: M×3. face_chart: M long into ``charts``.
    Returns:
        :class:`ChartedMesh`.
    """
    corner_vertex = faces.reshape(-1)
    corner_chart = face_chart.repeat_interleave(3)
    a, b, scale = (torch.zeros(len(corner_vertex)) for _ in range(3))
    periodic = torch.zeros(len(corner_vertex), dtype=torch.bool)
    for c, chart in enumerate(charts):
        mine = corner_chart == c
        if not mine.any():
            continue
        used, inverse = torch.unique(corner_vertex[mine], return_inverse=True)
        ca, cb, cs = chart_coordinates(points[used], chart)
        a[mine], b[mine], scale[mine] = ca[inverse], cb[inverse], cs[inverse]
        periodic[mine] = isinstance(chart, CylinderChart)
    # A face straddling a cylinder's seam has corners near +π and −π: lift its negative corners
    # by 2π onto copies of their vertices, so the face's coordinates run continuously across.
    corner_a = a.reshape(-1, 3)
    straddles = periodic.reshape(-1, 3)[:, 0] & ((corner_a.max(1).values - corner_a.min(1).values) > math.pi)
    wrapped = (straddles[:, None] & (corner_a < 0)).reshape(-1)
    a = a + 2 * math.pi * wrapped
    copy_key = (corner_vertex * len(charts) + corner_chart) * 2 + wrapped.long()
    unique_keys, inverse = torch.unique(copy_key, return_inverse=True)
    first = torch.full((len(unique_keys),), len(copy_key), dtype=torch.long).scatter_reduce(
        0, inverse, torch.arange(len(copy_key)), reduce="amin"
    )
    uv = torch.stack([a[first] * scale[first], b[first]], dim=-1)
    return ChartedMesh(source=corner_vertex[first], faces=inverse.reshape(-1, 3), material_uv=uv)


def trunk_centre(canon: CanonicalBody) -> torch.Tensor:
    """3: the centre of the trunk's cross-section at the natural waist (the torso chart's axis)."""
    v = canon.vertices
    ring = v[((v[:, 2] - canon.waist_z).abs() < 0.01) & (v[:, 0].abs() < 0.22)]
    lo, hi = ring.min(0).values, ring.max(0).values
    return torch.tensor([0.0, float((lo[1] + hi[1]) / 2), canon.waist_z])


def top_charts(
    canon: CanonicalBody, centroids: torch.Tensor, normals: torch.Tensor, armhole: float = 0.06
) -> tuple[torch.Tensor, list]:
    """Pattern pieces of a top: the body (one tube cut at the centre back), two sleeves (tubes
    around the arms, cut underneath) set in at ``armhole`` of the way from shoulder to elbow, and
    a flat yoke over the tops of the shoulders (where a tube's axial coordinate would barely
    change and smear the pattern).

    Args:
        centroids, normals: M×3 canonical positions and unit normals of the garment's faces.
    Returns:
        (M long chart of each face: 0 body, 1 left sleeve, 2 right sleeve, 3 yoke; the charts).
    """
    in_sleeve = side_parameter(centroids, canon, "shoulder", "elbow") > armhole
    shoulder_z = float(canon.joint("left_shoulder")[2])
    on_top = (normals[:, 2] > 0.6) & (centroids[:, 2] > shoulder_z - 0.10)
    face_chart = torch.where(in_sleeve, torch.where(centroids[:, 0] > 0, 1, 2), torch.where(on_top, 3, 0))
    up, front = torch.tensor([0.0, 0.0, 1.0]), torch.tensor([0.0, -1.0, 0.0])
    charts: list = [CylinderChart(trunk_centre(canon), up, front)]
    for side in ("left", "right"):
        shoulder, wrist = canon.joint(f"{side}_shoulder"), canon.joint(f"{side}_wrist")
        charts.append(CylinderChart(shoulder, wrist - shoulder, up))
    charts.append(PlaneChart(canon.joint("neck"), torch.tensor([1.0, 0.0, 0.0]), torch.tensor([0.0, 1.0, 0.0])))
    return face_chart, charts


def trouser_charts(canon: CanonicalBody, centroids: torch.Tensor, normals: torch.Tensor) -> tuple[torch.Tensor, list]:
    """Pattern pieces of trousers: one tube per leg from waist to cuff around the hip–ankle line,
    split from the other leg at the centre front and back, cut along the inseam; angle 0 (the
    side seam) faces outwards. True arc lengths, so the weave keeps its scale down the leg.

    Returns:
        (M long chart of each face: 0 left leg, 1 right leg; the charts).
    """
    face_chart = (centroids[:, 0] <= 0).long()
    charts: list = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        hip, ankle = canon.joint(f"{side}_hip"), canon.joint(f"{side}_ankle")
        charts.append(CylinderChart(hip, hip - ankle, torch.tensor([sign, 0.0, 0.0]), radius="profile"))
    return face_chart, charts


# --------------------------------------------------------------------------------------------
# Rest offsets: the ease of each cut, as smooth fields on the canonical body
# --------------------------------------------------------------------------------------------


def shoulder_top_weight(points: torch.Tensor, normals: torch.Tensor, canon: CanonicalBody) -> torch.Tensor:
    """N in [0, 1]: cloth facing up on top of the shoulders, which rests on the body."""
    shoulder_z = float(canon.joint("left_shoulder")[2])
    return smoothstep(0.35, 0.8, normals[:, 2]) * smoothstep(shoulder_z - 0.10, shoulder_z - 0.02, points[:, 2])


def armpit_weight(points: torch.Tensor, canon: CanonicalBody, sigma: float = 0.045) -> torch.Tensor:
    """N in [0, 1]: closeness to the hollows under the arms, where cloth bridges the gap."""
    weights = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        centre = canon.joint(f"{side}_shoulder") + torch.tensor([-0.02 * sign, 0.0, -0.075])
        weights.append(gaussian_bump(points, centre, sigma))
    return torch.maximum(*weights)


def back_weight(points: torch.Tensor, normals: torch.Tensor, canon: CanonicalBody) -> torch.Tensor:
    """N in [0, 1]: the upper back between waist and shoulders (facing +Y), which the arms
    stretch when they reach forward."""
    shoulder_z = float(canon.joint("left_shoulder")[2])
    z = points[:, 2]
    return (
        smoothstep(0.1, 0.6, normals[:, 1])
        * smoothstep(canon.waist_z + 0.03, canon.waist_z + 0.13, z)
        * smoothstep(shoulder_z + 0.05, shoulder_z - 0.02, z)
    )


def hem_weight(points: torch.Tensor, hem_z: float, rise: float) -> torch.Tensor:
    """N in [0, 1]: 1 at the hem height, fading to 0 ``rise`` metres above it."""
    return smoothstep(hem_z + rise, hem_z, points[:, 2])


def tshirt_rest_offsets(points: torch.Tensor, normals: torch.Tensor, canon: CanonicalBody) -> torch.Tensor:
    """N metres: about 3 mm on the shoulders, 7 mm on chest and back, up to ~1.6 cm at the hem,
    under the arms and at the sleeve openings."""
    sleeve = smoothstep(0.1, 0.4, side_parameter(points, canon, "shoulder", "elbow"))
    return (
        0.007
        - 0.004 * shoulder_top_weight(points, normals, canon)
        + 0.009 * hem_weight(points, canon.hip_z - 0.03, 0.15)
        + 0.006 * armpit_weight(points, canon)
        + 0.005 * sleeve
    )


def jacket_rest_offsets(points: torch.Tensor, normals: torch.Tensor, canon: CanonicalBody) -> torch.Tensor:
    """N metres: 2 cm on the shoulders (shoulder pads carry it), 2.4 cm on the chest, 3 cm on the
    back, ~3.2 cm under the arms and at the cuffs, up to 4 cm at the hem."""
    cuff = smoothstep(0.2, 1.0, side_parameter(points, canon, "elbow", "wrist"))
    back = smoothstep(0.2, 0.8, normals[:, 1])
    return (
        0.024
        - 0.004 * shoulder_top_weight(points, normals, canon)
        + 0.006 * back
        + 0.008 * armpit_weight(points, canon)
        + 0.008 * cuff
        + 0.010 * hem_weight(points, canon.hip_z, 0.2)
    )


def trousers_rest_offsets(points: torch.Tensor, normals: torch.Tensor, canon: CanonicalBody) -> torch.Tensor:
    """N metres by height: 3 mm at the waistband, 6 mm over the hips, 1 cm at the knees, widening
    to 1.6 cm at the cuffs (a straight leg)."""
    cuff_z = canon.ankle_z + 0.05
    knots = [cuff_z, canon.knee_z, canon.hip_z, canon.waist_z - 0.05, canon.waist_z]
    return smooth_knots(points[:, 2], knots, [0.016, 0.010, 0.006, 0.004, 0.003])


def fitted_top_rest_offsets(points: torch.Tensor, normals: torch.Tensor, canon: CanonicalBody) -> torch.Tensor:
    """N metres: a close-fitting knit, 3 mm on the shoulders to about 8 mm at the hem."""
    return (
        0.005
        - 0.002 * shoulder_top_weight(points, normals, canon)
        + 0.003 * hem_weight(points, canon.waist_z, 0.12)
        + 0.003 * armpit_weight(points, canon)
    )


# --------------------------------------------------------------------------------------------
# Pose-dependent terms
# --------------------------------------------------------------------------------------------


@dataclass
class PoseFeatures:
    """What the garments read from one posed skeleton.

    Attributes:
        flexion: joint name → (bend angle in radians beyond the canonical pose's, unit 3-vector
            pointing into the inside of the bend).
        reach: "left"/"right" → how far the upper arm points forward of the chest, in [0, 1].
    """

    flexion: dict[str, tuple[float, torch.Tensor]]
    reach: dict[str, float]


BENDS: dict[str, tuple[str | None, str, str]] = {
    "left_elbow": ("left_shoulder", "left_elbow", "left_wrist"),
    "right_elbow": ("right_shoulder", "right_elbow", "right_wrist"),
    "left_knee": ("left_hip", "left_knee", "left_ankle"),
    "right_knee": ("right_hip", "right_knee", "right_ankle"),
    "left_hip": (None, "left_hip", "left_knee"),
    "right_hip": (None, "right_hip", "right_knee"),
}
"""Bend name → (joint before, joint at the bend, joint after). None: the bone after hangs from
the pelvis, whose own rotation tells where it would point unbent."""


@dataclass
class SkeletonReference:
    """The canonical skeleton that bends are measured from.

    Attributes:
        rest_angles: bend name → angle between the bones before and after in the canonical pose
            (subtracted: Anny's straight T-pose leg still bends ~10° at the knee).
        root_rotation: 3×3 canonical root rotation. rest_directions: bend name → 3 canonical
            unit direction of the bone after, for bends that hang from the pelvis.
    """

    rest_angles: dict[str, float]
    root_rotation: torch.Tensor
    rest_directions: dict[str, torch.Tensor]


def bend(straight: torch.Tensor, child_direction: torch.Tensor) -> tuple[float, torch.Tensor]:
    """Angle between where a bone would point unbent and where it points, and the unit vector
    into the bend (from the unbent towards the bent direction, which is the side where cloth
    bunches). 3, 3 → (float, 3)."""
    p, c = unit(straight), unit(child_direction)
    angle = float(torch.arccos((p @ c).clamp(-1.0, 1.0)))
    return angle, unit(c - p)


def skeleton_reference(joints: torch.Tensor, root_rotation: torch.Tensor) -> SkeletonReference:
    """The :class:`SkeletonReference` of the canonical joints 24×3 and root rotation 3×3."""
    J = {name: joints[i] for name, i in _J.items()}
    angles, directions = {}, {}
    for name, (before, at, after) in BENDS.items():
        if before is None:
            directions[name] = unit(J[after] - J[at])
        else:
            angles[name] = bend(J[at] - J[before], J[after] - J[at])[0]
    return SkeletonReference(rest_angles=angles, root_rotation=root_rotation, rest_directions=directions)


def pose_features(joints: torch.Tensor, root_rotation: torch.Tensor, reference: SkeletonReference) -> PoseFeatures:
    """Bends and reaches of one skeleton.

    Args:
        joints: 24×3 posed SMPL joints. root_rotation: 3×3 of the posed root (as
            :class:`PosedBody` gives it). reference: the canonical skeleton.
    """
    J = {name: joints[i] for name, i in _J.items()}
    turn = root_rotation @ reference.root_rotation.T  # canonical pelvis → posed pelvis
    flexion = {}
    for name, (before, at, after) in BENDS.items():
        if before is None:
            angle, inside = bend(turn @ reference.rest_directions[name], J[after] - J[at])
        else:
            angle, inside = bend(J[at] - J[before], J[after] - J[at])
            angle = max(0.0, angle - reference.rest_angles[name])
        flexion[name] = (angle, inside)
    forward = unit(torch.linalg.cross(J["left_shoulder"] - J["right_shoulder"], J["neck"] - J["spine1"]))
    reach = {
        side: float((unit(J[f"{side}_elbow"] - J[f"{side}_shoulder"]) @ forward).clamp(0.0, 1.0))
        for side in ("left", "right")
    }
    return PoseFeatures(flexion=flexion, reach=reach)


@dataclass(frozen=True)
class FoldSpec:
    """Compression folds at one bend: rings of bulges along the limb around the joint.

    Attributes:
        bend: a key of :data:`BENDS`. behind, ahead: the window along the limb axis before and
            after the joint (metres). wavelength: ring spacing (metres). amplitude: bulge
            height at 90° of bending (metres). reach: radial extent around the limb axis.
    """

    bend: str
    behind: float
    ahead: float
    wavelength: float
    amplitude: float
    reach: float = 0.12


def fold_window(s: torch.Tensor, behind: float, ahead: float) -> torch.Tensor:
    """C1 window along the limb, 1 at the joint and 0 from ``behind`` before / ``ahead`` after
    it on. N → N."""
    extent = torch.where(s < 0, torch.full_like(s, behind), torch.full_like(s, ahead))
    x = (s.abs() / extent).clamp(max=1.0)
    return torch.cos(0.5 * math.pi * x) ** 2


def fold_shape(points: torch.Tensor, canon: CanonicalBody, spec: FoldSpec) -> torch.Tensor:
    """The canonical fold pattern of one bend, before scaling by how much it bends. N×3 → N ≥ 0.

    Rings of period ``wavelength`` along the canonical limb axis (a bulge at the joint), their
    phase wobbling with the angle around the limb so that folds are not perfect circles, inside
    the window and within ``reach`` of the axis, on the limb's own side of the body.
    """
    _, at, after = BENDS[spec.bend]
    joint = canon.joint(at)
    axis = unit(canon.joint(after) - joint)
    s, psi, radius = cylindrical_coordinates(points, joint, axis, torch.tensor([0.0, -1.0, 0.0]))
    wobble = 0.005 * torch.sin(2 * psi + 0.5) + 0.003 * torch.sin(3 * psi + 1.7)
    ring = 0.5 + 0.5 * torch.cos(2 * math.pi * (s + wobble) / spec.wavelength)
    sign = 1.0 if at.startswith("left") else -1.0
    own_side = smoothstep(0.0, 0.03, sign * points[:, 0])
    near_axis = smoothstep(spec.reach, spec.reach - 0.03, radius)
    return fold_window(s, spec.behind, spec.ahead) * ring * own_side * near_axis


def fold_offsets(
    shape: torch.Tensor, normals: torch.Tensor, angle: float, inside: torch.Tensor, amplitude: float
) -> torch.Tensor:
    """Fold heights at one frame: amplitude grows linearly with the bend (capped at 135°), and
    the inside of the bend gathers more cloth than the stretched outside.

    Args:
        shape: K from :func:`fold_shape`. normals: K×3 posed unit normals. inside: 3 unit.
    Returns:
        K metres ≥ 0.
    """
    gather = 0.35 + 0.65 * ((1 + normals @ inside) / 2) ** 2
    return amplitude * min(angle / (math.pi / 2), 1.5) * gather * shape


def stretch_factor(back: torch.Tensor, left: torch.Tensor, reach: dict[str, float], strength: float) -> torch.Tensor:
    """N in [1 − strength, 1]: how much of the ease is left on the back when the arms reach forward.

    Args:
        back: N :func:`back_weight`. left: N in [0, 1], 1 on the left half of the back.
    """
    pull = left * reach["left"] + (1 - left) * reach["right"]
    return 1 - strength * pull * back


def sag_offsets(normals: torch.Tensor, looseness: torch.Tensor, amplitude: float) -> torch.Tensor:
    """N metres ≥ 0: loose cloth facing the ground hangs a little away from the body (world Z up).

    Args:
        normals: N×3 posed unit normals. looseness: N in [0, 1] (0 where the cut is tight).
    """
    return amplitude * looseness * (-normals[:, 2]).clamp_min(0)


def contact_caps(
    posed: torch.Tensor,
    canonical: torch.Tensor,
    query: torch.Tensor,
    neighbours: int = 24,
    reach: float = 0.1,
    share: float = 0.5,
    margin: float = 0.001,
    floor: float = 0.0015,
) -> torch.Tensor:
    """The largest offsets that keep cloth out of body parts the pose has brought together.

    Two body points are *in contact* when the pose has brought them much closer than they are
    in the canonical T-pose (an arm lowered against the trunk, a hand on a thigh, the inside of
    a bent knee); neighbours on the same stretch of skin keep their canonical distance and do
    not count. The cloth on each side then gets ``share`` of the gap, less ``margin``, but
    never less than ``floor`` (its own thickness). How much a pair is in contact ramps smoothly
    with the ratio of canonical to posed distance (1.5 → 3), and pairs not in contact add 10 cm
    of room, so the caps vary continuously over the body.

    Args:
        posed: V×3 posed body vertices. canonical: V×3 the same in the canonical pose.
        query: K long vertex ids to measure at.
    Returns:
        K metres (about ``share · reach`` or more where nothing is near).
    """
    from scipy.spatial import cKDTree

    distance, index = cKDTree(posed.numpy()).query(posed[query].numpy(), k=neighbours, distance_upper_bound=reach)
    found = torch.from_numpy(index < len(posed))
    index = torch.from_numpy(np.where(index < len(posed), index, 0))
    distance = torch.from_numpy(np.where(np.isfinite(distance), distance, reach)).float()
    canonical_distance = (canonical[query][:, None] - canonical[index]).norm(dim=-1)
    contact = smoothstep(1.5, 3.0, canonical_distance / distance.clamp_min(1e-4)) * found
    room = (share * distance - margin).clamp_min(floor) + 0.1 * (1 - contact)
    return room.min(1).values.clamp(max=share * reach)


def lipschitz_envelope(
    values: torch.Tensor, edges: torch.Tensor, lengths: torch.Tensor, slope: float, iterations: int
) -> torch.Tensor:
    """Lower a field until it rises by at most ``slope`` per metre along mesh edges (the largest
    such field below it, after ``iterations`` relaxation sweeps): turns caps that drop
    abruptly into ramps.

    Args:
        values: V. edges: E×2 undirected vertex pairs. lengths: E metres.
    Returns:
        V, ≤ values.
    """
    both = torch.cat([edges, edges.flip(1)])
    rise = slope * torch.cat([lengths, lengths])
    for _ in range(iterations):
        values = values.scatter_reduce(0, both[:, 0], values[both[:, 1]] + rise, reduce="amin")
    return values


def smooth_min(a: torch.Tensor, b: torch.Tensor, softness: float = 0.001) -> torch.Tensor:
    """min(a, b) with a rounded corner ``softness`` wide (no kinks in the offset field). N, N → N."""
    return b - softness * torch.nn.functional.softplus((b - a) / softness)


def layer_above(
    outer: torch.Tensor, inner: torch.Tensor, gap: float = LAYER_GAP, softness: float = 0.0015
) -> torch.Tensor:
    """Outer offsets kept strictly above inner ones on shared vertices: a smooth maximum of
    ``outer`` and ``inner + gap`` (always above the latter, equal to ``outer`` when that is
    already well clear). K, K → K."""
    floor = inner + gap
    return floor + softness * torch.nn.functional.softplus((outer - floor) / softness)


# --------------------------------------------------------------------------------------------
# Patterns: colours from material coordinates (metres)
# --------------------------------------------------------------------------------------------


def rgb(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float32)


def periodic_band(x: torch.Tensor, period: float, width: float, edge: float = 0.001) -> torch.Tensor:
    """N in [0, 1]: 1 inside bands ``width`` wide centred on multiples of ``period``, with soft
    edges ``edge`` wide (so a point cloud does not alias them into noise)."""
    distance = (torch.remainder(x / period + 0.5, 1.0) - 0.5).abs() * period
    return smoothstep(width / 2 + edge, width / 2 - edge, distance)


def mix(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Per-point blend of colours (N×3 or 3) by t N in [0, 1] → N×3."""
    return a + (b - a) * t[:, None]


@dataclass(frozen=True)
class Stripes:
    """Horizontal (along v) stripes: ``stripe`` bands ``width`` wide every ``period`` on ``ground``."""

    ground: tuple[float, float, float] = (0.94, 0.93, 0.89)
    stripe: tuple[float, float, float] = (0.10, 0.17, 0.40)
    period: float = 0.03
    width: float = 0.013

    def __call__(self, uv: torch.Tensor) -> torch.Tensor:
        band = periodic_band(uv[:, 1], self.period, self.width)
        return mix(rgb(*self.ground), rgb(*self.stripe), band).clamp(0, 1)


@dataclass(frozen=True)
class Checks:
    """A jacket check: dark bands crossing in u and v (darker where they overlap) and a thin
    overcheck line between them, on a woollen ground with a faint twill."""

    ground: tuple[float, float, float] = (0.66, 0.53, 0.36)
    band: tuple[float, float, float] = (0.26, 0.20, 0.15)
    line: tuple[float, float, float] = (0.72, 0.16, 0.12)
    period: float = 0.08
    band_width: float = 0.028
    line_width: float = 0.004

    def __call__(self, uv: torch.Tensor) -> torch.Tensor:
        u, v = uv[:, 0], uv[:, 1]
        bands = 0.5 * (periodic_band(u, self.period, self.band_width) + periodic_band(v, self.period, self.band_width))
        lines = torch.maximum(
            periodic_band(u - self.period / 2, self.period, self.line_width),
            periodic_band(v - self.period / 2, self.period, self.line_width),
        )
        twill = 1 + 0.04 * torch.sin(2 * math.pi * (u + v) / 0.006)
        colour = mix(rgb(*self.ground), rgb(*self.band), bands) * twill[:, None]
        return mix(colour, rgb(*self.line), 0.85 * lines).clamp(0, 1)


@dataclass(frozen=True)
class Denim:
    """Indigo denim: a diagonal twill, slow mottling of the dye, and the side seam at u = 0 (a
    darker fold with a golden double top-stitch)."""

    indigo: tuple[float, float, float] = (0.17, 0.26, 0.46)
    thread: tuple[float, float, float] = (0.82, 0.60, 0.24)
    seam_width: float = 0.008
    stitch_offset: float = 0.0065

    def __call__(self, uv: torch.Tensor) -> torch.Tensor:
        u, v = uv[:, 0], uv[:, 1]
        twill = 0.88 + 0.12 * torch.sin(2 * math.pi * (u + v) / 0.005)
        mottle = (
            1
            + 0.14 * torch.sin(2 * math.pi * v / 0.17 + 1.3 * torch.sin(2 * math.pi * u / 0.11))
            + 0.05 * torch.sin(2 * math.pi * (0.6 * u - v) / 0.045)
        )
        colour = rgb(*self.indigo) * (twill * mottle)[:, None]
        seam = periodic_band(u, 1e3, self.seam_width, 0.0015)  # one band: the period is far wider than a leg
        colour = mix(colour, rgb(*self.indigo) * 0.6, seam)
        dashes = periodic_band(v, 0.006, 0.004, 0.0008)
        stitch = (
            torch.maximum(
                periodic_band(u - self.stitch_offset, 1e3, 0.0018, 0.0006),
                periodic_band(u + self.stitch_offset, 1e3, 0.0018, 0.0006),
            )
            * dashes
        )
        return mix(colour, rgb(*self.thread), stitch).clamp(0, 1)


@dataclass(frozen=True)
class PolkaDots:
    """Round dots on a staggered (hexagonal) lattice."""

    ground: tuple[float, float, float] = (0.72, 0.14, 0.30)
    dot: tuple[float, float, float] = (0.96, 0.94, 0.90)
    spacing: float = 0.03
    radius: float = 0.0065

    def __call__(self, uv: torch.Tensor) -> torch.Tensor:
        row_height = self.spacing * math.sqrt(3) / 2
        row = torch.round(uv[:, 1] / row_height)
        shift = torch.remainder(row, 2) * (self.spacing / 2)
        du = torch.remainder(uv[:, 0] - shift + self.spacing / 2, self.spacing) - self.spacing / 2
        dv = uv[:, 1] - row * row_height
        inside = smoothstep(self.radius + 0.001, self.radius - 0.001, torch.sqrt(du * du + dv * dv))
        return mix(rgb(*self.ground), rgb(*self.dot), inside).clamp(0, 1)


@dataclass(frozen=True)
class SkinAndHair:
    """Skin with slow variations of tone, and hair where u > 0.

    The skin piece's material coordinates are (height above the hairline surface, canonical
    x), both in metres; see :func:`skin_material_coordinates`.
    """

    skin: tuple[float, float, float] = (0.80, 0.62, 0.51)
    blush: tuple[float, float, float] = (0.83, 0.55, 0.48)
    hair: tuple[float, float, float] = (0.17, 0.11, 0.07)

    def __call__(self, uv: torch.Tensor) -> torch.Tensor:
        u, v = uv[:, 0], uv[:, 1]
        # Blotches rather than bands: both coordinates vary over every part of the body.
        tone = (
            1
            + 0.03 * torch.sin(2 * math.pi * u / 0.27 + 1.1) * torch.cos(2 * math.pi * v / 0.19)
            + 0.012 * torch.sin(2 * math.pi * (0.8 * u + 0.6 * v) / 0.11 + 0.4)
        )
        redness = 0.5 + 0.5 * torch.sin(2 * math.pi * u / 0.37 + 2 * math.pi * v / 0.23)
        skin = mix(rgb(*self.skin), rgb(*self.blush), 0.5 * redness) * tone[:, None]
        strands = 1 + 0.25 * torch.sin(2 * math.pi * u / 0.005 + 3 * torch.sin(2 * math.pi * v / 0.04))
        hair = rgb(*self.hair) * strands[:, None]
        return mix(skin, hair, smoothstep(-0.002, 0.002, u)).clamp(0, 1)


def hair_field(canon: CanonicalBody) -> torch.Tensor:
    """V metres above the hairline, positive on hair: a plane tilted from the top of the forehead
    down to the nape (extruded across the head), negative everywhere off the head.

    The plane runs ``0.065`` m below the crown at the forehead and ``0.05`` m above the neck
    joint at the back of the skull.
    """
    v = canon.vertices
    head_faces = canon.face_parts == BODY_PARTS.index("head")
    off_head = torch.zeros(len(v), dtype=torch.bool)
    off_head[canon.faces[~head_faces & ~canon.internal].reshape(-1)] = True
    head = v[~off_head]
    crown = float(head[:, 2].max())
    forehead_band = head[(head[:, 2] > crown - 0.09) & (head[:, 2] < crown - 0.04)]
    front = torch.tensor([float(forehead_band[:, 1].min()), crown - 0.065])
    back = torch.tensor([float(head[:, 1].max()), canon.neck_z + 0.05])
    along = unit(back - front)
    up_back = torch.tensor([-along[1], along[0]])  # the plane normal turned towards crown and back
    if up_back[1] < 0:
        up_back = -up_back
    height = (v[:, 1:] - front) @ up_back
    return torch.where(off_head, height.clamp(max=-0.01), height)


def skin_material_coordinates(canon: CanonicalBody) -> torch.Tensor:
    """V×2 metres for the skin piece: (height above the hairline, canonical x). Both are smooth
    over the body, so interpolated values stay meaningful inside every face."""
    return torch.stack([hair_field(canon), canon.vertices[:, 0]], dim=-1)


# --------------------------------------------------------------------------------------------
# Garments
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GarmentDesign:
    """Everything that makes one fitted garment.

    Attributes:
        name: the piece name.
        cut: (N×3 canonical points, N body parts, canonical body) → N bool, under the garment.
        charts: (canonical body, M×3 canonical face centroids, M×3 face normals) →
            (M chart ids, charts): its pattern pieces.
        rest_offsets: (N×3 canonical points, N×3 canonical normals, canonical body) → N metres.
        pattern: colours of the cloth. min_offset: the ease left where the back is pulled tight.
        folds: compression folds. back_stretch: fraction of the back's ease lost when both arms
            reach straight forward. sag: metres of hang for the loosest cloth facing down.
        neckband: offset (metres) at the neckline, blending into the rest offsets over
            ``neckband_reach`` metres (a neckband or collar lies on the body); None: no neckline.
    """

    name: str
    cut: Callable[[torch.Tensor, torch.Tensor, CanonicalBody], torch.Tensor]
    charts: Callable[[CanonicalBody, torch.Tensor, torch.Tensor], tuple[torch.Tensor, list]]
    rest_offsets: Callable[[torch.Tensor, torch.Tensor, CanonicalBody], torch.Tensor]
    pattern: Pattern
    min_offset: float
    folds: tuple[FoldSpec, ...] = ()
    back_stretch: float = 0.0
    sag: float = 0.0
    neckband: float | None = None
    neckband_reach: float = 0.05


def edge_taper(
    offsets: torch.Tensor, points: torch.Tensor, edge_points: torch.Tensor, edge_offset: float, reach: float
) -> torch.Tensor:
    """Offsets blended down to ``edge_offset`` at an edge of the cloth. N, N×3, K×3 → N.

    The blend follows the canonical distance to the nearest edge point (smoothstep over ``reach``).
    """
    from scipy.spatial import cKDTree

    distance = torch.from_numpy(cKDTree(edge_points.numpy()).query(points.numpy())[0]).float()
    return edge_offset + (offsets - edge_offset) * smoothstep(0.0, reach, distance)


class Garment:
    """One fitted garment on one body: which lattice faces it covers, its canonical offset
    fields and its pattern pieces.

    Attributes:
        fine_cover: M bool lattice faces under it. coverage: F bool body faces (even partly) under it.
        surface: its own :class:`RefinedSurface` (N vertices). lattice_vertices: N sorted
            lattice vertex ids. canonical_points: N×3. rest_offset: N metres.
        charted: piece vertices and material coordinates.
    """

    def __init__(self, lattice: BodyLattice, canon: CanonicalBody, design: GarmentDesign):
        self.design = design
        self.name = design.name
        self.fine_cover = clean_cut(design.cut(lattice.centroids, lattice.parts, canon), lattice.surface.faces)
        self.coverage = coarse_coverage(lattice, self.fine_cover, len(canon.faces))
        self.surface, self.lattice_vertices = sub_surface(lattice.surface, self.fine_cover.nonzero()[:, 0])
        points, normals = lattice.points[self.lattice_vertices], lattice.normals[self.lattice_vertices]
        self.canonical_points = points
        self.rest_offset = design.rest_offsets(points, normals, canon)
        if design.neckband is not None:
            neckline = max(boundary_loops(self.surface.faces), key=lambda loop: float(points[loop, 2].mean()))
            self.rest_offset = edge_taper(
                self.rest_offset, points, points[neckline], design.neckband, design.neckband_reach
            )
        faces = self.surface.faces
        face_chart, charts = design.charts(canon, points[faces].mean(1), unit(normals[faces].mean(1)))
        self.charted = chart_material_coordinates(points, faces, face_chart, charts)
        self.back = back_weight(points, normals, canon) if design.back_stretch else None
        self.left = smoothstep(-0.04, 0.04, points[:, 0])
        span = (self.rest_offset.max() - self.rest_offset.min()).clamp_min(1e-6)
        self.looseness = (self.rest_offset - self.rest_offset.min()) / span
        self.folds = []
        for spec in design.folds:
            shape = fold_shape(points, canon, spec)
            support = (shape > 1e-6).nonzero()[:, 0]
            self.folds.append((spec, support, shape[support]))

    def offset_terms(self, normals: torch.Tensor, pose: PoseFeatures) -> dict[str, torch.Tensor]:
        """The parts of the offset field at one frame, N metres each (they add up to
        :meth:`offsets`): "ease" (the rest offset, less what the back loses when the arms reach
        forward), "sag" and "folds".

        Args:
            normals: N×3 posed unit normals of the garment's vertices.
        """
        design = self.design
        ease = self.rest_offset
        if self.back is not None:
            factor = stretch_factor(self.back, self.left, pose.reach, design.back_stretch)
            ease = ease - (ease - design.min_offset).clamp_min(0) * (1 - factor)  # only ease above the minimum goes
        sag = sag_offsets(normals, self.looseness, design.sag)
        folds = torch.zeros_like(ease)
        for spec, support, shape in self.folds:
            angle, inside = pose.flexion[spec.bend]
            if angle > 0:
                heights = fold_offsets(shape, normals[support], angle, inside, spec.amplitude)
                folds = folds.index_add(0, support, heights)
        return {"ease": ease, "sag": sag, "folds": folds}

    def offsets(self, normals: torch.Tensor, pose: PoseFeatures) -> torch.Tensor:
        """N metres along the posed normals at one frame, before contact caps and layering."""
        terms = self.offset_terms(normals, pose)
        return terms["ease"] + terms["sag"] + terms["folds"]

    def piece(self, positions: torch.Tensor) -> SurfacePiece:
        """The garment's surface piece from its vertex positions N×3."""
        return SurfacePiece(
            self.name, positions[self.charted.source], self.charted.faces, self.charted.material_uv, self.design.pattern
        )

    def hem_loop(self) -> torch.Tensor:
        """K long vertex ids of its lowest open edge loop (the hem), in winding order."""
        loops = boundary_loops(self.surface.faces)
        return min(loops, key=lambda loop: float(self.canonical_points[loop, 2].mean()))


def shared_vertices(outer: Garment, inner: Garment) -> tuple[torch.Tensor, torch.Tensor]:
    """(K long into outer's vertices, K long into inner's): the lattice points both garments use."""
    _, in_outer, in_inner = np.intersect1d(
        outer.lattice_vertices.numpy(), inner.lattice_vertices.numpy(), assume_unique=True, return_indices=True
    )
    return torch.from_numpy(in_outer).long(), torch.from_numpy(in_inner).long()


TSHIRT = GarmentDesign(
    "tshirt",
    tshirt_cut,
    top_charts,
    tshirt_rest_offsets,
    Stripes(),
    min_offset=0.003,
    back_stretch=0.6,
    sag=0.003,
    neckband=0.003,
    neckband_reach=0.03,
)
JACKET_TOP = GarmentDesign(
    "jacket",
    jacket_cut,
    top_charts,
    jacket_rest_offsets,
    Checks(),
    min_offset=0.012,
    folds=(FoldSpec("left_elbow", 0.10, 0.10, 0.045, 0.016), FoldSpec("right_elbow", 0.10, 0.10, 0.045, 0.016)),
    back_stretch=0.5,
    sag=0.006,
    neckband=0.008,
    neckband_reach=0.06,
)
TROUSERS = GarmentDesign(
    "trousers",
    trousers_cut,
    trouser_charts,
    trousers_rest_offsets,
    Denim(),
    min_offset=0.003,
    folds=(
        FoldSpec("left_knee", 0.09, 0.09, 0.04, 0.012),
        FoldSpec("right_knee", 0.09, 0.09, 0.04, 0.012),
        FoldSpec("left_hip", 0.04, 0.13, 0.045, 0.010, reach=0.16),
        FoldSpec("right_hip", 0.04, 0.13, 0.045, 0.010, reach=0.16),
    ),
    sag=0.003,
)
FITTED_TOP = GarmentDesign(
    "top",
    fitted_top_cut,
    top_charts,
    fitted_top_rest_offsets,
    PolkaDots(),
    min_offset=0.003,
    back_stretch=0.5,
    sag=0.002,
    neckband=0.003,
    neckband_reach=0.03,
)


# --------------------------------------------------------------------------------------------
# Outfits
# --------------------------------------------------------------------------------------------


class TightOutfit(Outfit):
    """Fitted garments (listed inner to outer) on the body's own mesh, plus the bare skin.

    Attributes:
        garments: the :class:`Garment` objects, inner first.
        skin_mask: F bool body faces entirely bare; ``skin_fine_faces`` K lattice faces of bare
            skin inside partly covered body faces.
    """

    name = "tight"
    designs: tuple[GarmentDesign, ...] = ()

    def __init__(self, body: BodyModel):
        super().__init__(body)
        self.canon = canonical_body(body)
        self.lattice = body_lattice(body, self.canon)
        self.garments = [Garment(self.lattice, self.canon, design) for design in self.designs]
        layers = [
            (o, i, *shared_vertices(self.garments[o], self.garments[i]))
            for o in range(len(self.garments))
            for i in range(o)
        ]
        self.layers = [layer for layer in layers if len(layer[2])]
        self.skin_mask = uncovered_skin_faces(body.internal_face_mask, [g.coverage for g in self.garments])
        self.skin_fine_faces = bare_fine_faces(self.lattice, [g.fine_cover for g in self.garments], self.skin_mask)
        self.skin_edge, _ = sub_surface(self.lattice.surface, self.skin_fine_faces)
        num_vertices = body.num_vertices
        self.skin_faces = torch.cat([body.faces[self.skin_mask], self.skin_edge.faces + num_vertices])
        body_uv = skin_material_coordinates(self.canon)
        self.skin_uv = torch.cat([body_uv, self.skin_edge.interpolate(body_uv)])
        self.skin_pattern = SkinAndHair()
        self.surface_faces = body.faces[~body.internal_face_mask]
        self.skeleton = skeleton_reference(self.canon.joints, self.canon.root_rotation)
        # Clearance is measured at the body vertices the garments rest on, then interpolated.
        self.contact_vertices = torch.unique(torch.cat([g.surface.corner_ids.reshape(-1) for g in self.garments]))
        edges = torch.cat([self.surface_faces[:, [0, 1]], self.surface_faces[:, [1, 2]], self.surface_faces[:, [2, 0]]])
        self.surface_edges = torch.unique(edges.sort(dim=1).values, dim=0)

    def garment_surfaces(self, posed: PosedBody) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Per garment (inner first): (vertex positions N×3, offsets N metres along the body
        normals) for the first body of ``posed``."""
        vertices = posed.vertices[0]
        body_normals = vertex_normals(vertices, self.surface_faces)
        pose = pose_features(posed.joints[0], posed.root_rotation[0], self.skeleton)
        cap = torch.ones(len(vertices))
        cap[self.contact_vertices] = contact_caps(vertices, self.canon.vertices, self.contact_vertices)
        lengths = (vertices[self.surface_edges[:, 0]] - vertices[self.surface_edges[:, 1]]).norm(dim=-1)
        cap = lipschitz_envelope(cap, self.surface_edges, lengths, slope=0.6, iterations=6)[:, None]
        bases, normals, offsets = [], [], []
        for garment in self.garments:
            bases.append(garment.surface.interpolate(vertices))
            normals.append(unit(garment.surface.interpolate(body_normals)))
            free = garment.offsets(normals[-1], pose)
            offsets.append(smooth_min(free, garment.surface.interpolate(cap)[:, 0]))
        for outer, inner, on_outer, on_inner in self.layers:
            offsets[outer] = offsets[outer].index_copy(
                0, on_outer, layer_above(offsets[outer][on_outer], offsets[inner][on_inner])
            )
        return [(b + n * o[:, None], o) for b, n, o in zip(bases, normals, offsets)]

    def skin_piece(self, vertices: torch.Tensor) -> SurfacePiece:
        """The bare skin (and hair) from the posed body vertices V×3."""
        all_vertices = torch.cat([vertices, self.skin_edge.interpolate(vertices)])
        return SurfacePiece("skin", all_vertices, self.skin_faces, self.skin_uv, self.skin_pattern)

    def dress(self, posed: PosedBody, frame: int) -> list[SurfacePiece]:
        surfaces = self.garment_surfaces(posed)
        pieces = [garment.piece(positions) for garment, (positions, _) in zip(self.garments, surfaces)]
        pieces.append(self.skin_piece(posed.vertices[0]))
        return pieces


class HemmedOutfit(TightOutfit):
    """A :class:`TightOutfit` whose outermost top ends in a hem that a simulated garment (the
    loose skirt of a jacket, a skirt) continues from.

    Attributes:
        hem_ring_vertices: K long vertex ids of the top's hem loop (winding order).
        hem_attach_height: mean canonical height of that loop above the pelvis joint (metres):
            where a hanging tube's top ring goes (``cloth.HangingTube.build(waist_height=...)``).
        hem_attach_offset: mean distance (metres) of the hem from the body in the canonical
            pose: the clearance that top ring needs to meet the hem rather than sit inside it.
    """

    def __init__(self, body: BodyModel):
        super().__init__(body)
        top = self.garments[-1]
        self.hem_ring_vertices = top.hem_loop()
        pelvis_z = float(self.canon.joint("pelvis")[2])
        self.hem_attach_height = float(top.canonical_points[self.hem_ring_vertices, 2].mean()) - pelvis_z
        with torch.no_grad():
            canonical = body.pose(*standing_pose(height=0.0))
        _, offsets = self.garment_surfaces(canonical)[-1]
        self.hem_attach_offset = float(offsets[self.hem_ring_vertices].mean())

    def hem_ring(self, posed: PosedBody) -> torch.Tensor:
        """K×3 world positions of the hem ring for the first body of ``posed``, exactly where the
        fitted top ends (a hanging garment pinned here joins it without a gap)."""
        positions, _ = self.garment_surfaces(posed)[-1]
        return positions[self.hem_ring_vertices]


class JacketTopLong(HemmedOutfit):
    """The fitted part of a jacket (checked, long sleeves, V neck, hem at the hip line) over
    trousers. A simulated skirt of the jacket hanging from its hem ring makes "blazerlong"."""

    name = "jackettoplong"
    designs = (TROUSERS, JACKET_TOP)


class FittedTop(HemmedOutfit):
    """A sleeveless, polka-dot fitted top with bare arms and legs, to be worn with a simulated
    skirt: its hem lies at the natural waist, where the skirt's waistband starts (a skirt's top
    ring at ``hem_attach_height`` with ``hem_attach_offset`` of clearance, or a little lower and
    closer to the body, stays under the hem)."""

    name = "fittedtop"
    designs = (FITTED_TOP,)
