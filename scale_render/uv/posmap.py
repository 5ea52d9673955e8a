"""The UV positional map: which body point each pixel of an R×R UV image stands for.

SCALE attaches one surface patch to every *valid* pixel of the body's UV layout rasterised at
R×R (paper: R = 32 on SMPL, K = 798). A pixel is valid when its centre lies inside a UV
triangle that is not masked out (Anny's eyes, eye/mouth cavities and tongue are internal and
masked). The layout stores, per valid pixel k, its triangle and barycentric coordinates, so
that for any posed body (same topology) we get

* the body point ``t_k`` (barycentric interpolation of the triangle's posed vertices),
* the local frame ``T_k = [e1 e2 e3]`` of that triangle (the residuals r_{k,i} live in it:
  x_{k,i} = T_k r_{k,i} + t_k),
* the positional-map image (3×R×R, zeros at invalid pixels) that the pose UNet reads, after
  removing the global orientation and translation (:func:`normalise_by_root`).

Pixel convention (an image, v up in UV): pixel ``(row i, col j)`` has its centre at

    u = (j + 0.5) / R,    v = 1 − (i + 0.5) / R,

so row 0 is the top of the UV square (v ≈ 1) and column 0 its left (u ≈ 0). Valid pixels are
numbered k = 0..K−1 in row-major order (row, then column), i.e. the order of
``image.reshape(-1, C)[valid_mask.reshape(-1)]`` for a channels-last image. With this
convention Anny's native layout, internal faces masked, gives K = 615 / 2,454 / 9,832 at
32² / 64² / 128² (``docs/uv_atlas.md``).

Shared edges: a pixel centre on an edge shared by two triangles (or within a 1e-6 barycentric
tolerance of it) goes to the triangle with the lower face id, so every pixel has at most one
triangle and the result does not depend on anything but the inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from scale_render.errors import NPZ_ERRORS, InputError

LAYOUT_FORMAT_VERSION = 1
"""Bumped when the ``.npz`` layout of :meth:`UVLayout.save` changes."""

INSIDE_EPS = 1e-6
"""Barycentric tolerance of the inside test: catches pixel centres on shared edges that
round-off would otherwise drop from both triangles."""

_CANDIDATES_PER_CHUNK = 1 << 22
"""Bounds the memory of the (pixel, triangle) candidate arrays at high resolutions."""

FRAME_MODES = ("paper", "official")


# --------------------------------------------------------------------------------------------
# The layout
# --------------------------------------------------------------------------------------------


@dataclass(eq=False)
class UVLayout:
    """The valid pixels of a UV layout rasterised at R×R.

    Attributes:
        resolution: R.
        pixel_index: K×2 int64 (row, col) of each valid pixel, row-major order.
        face_ids: K int64 triangle (face) index of each valid pixel.
        barycentrics: K×3 float32 barycentric coordinates of the pixel centre in that triangle
            (weights of the face's corners 0, 1, 2; ≥ 0, summing to 1).
        valid_mask: R×R bool, True at valid pixels.
        uv: K×2 float32 UV coordinates of the pixel centres (the patch coordinate u_k).

    The arrays are made read-only so the torch copies cached by :meth:`torch_buffers` stay
    in step with them.
    """

    resolution: int
    pixel_index: np.ndarray
    face_ids: np.ndarray
    barycentrics: np.ndarray
    valid_mask: np.ndarray
    uv: np.ndarray
    _torch_cache: dict = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        self.resolution = int(self.resolution)
        self.pixel_index = _frozen(self.pixel_index, np.int64)
        self.face_ids = _frozen(self.face_ids, np.int64)
        self.barycentrics = _frozen(self.barycentrics, np.float32)
        self.valid_mask = _frozen(self.valid_mask, np.bool_)
        self.uv = _frozen(self.uv, np.float32)
        check_layout_arrays(self, source=None)

    @property
    def num_pixels(self) -> int:
        """K, the number of valid pixels (= SCALE's number of patches)."""
        return int(self.face_ids.shape[0])

    @property
    def flat_index(self) -> np.ndarray:
        """K int64 index of each valid pixel in the row-major flattened R×R image."""
        return self.pixel_index[:, 0] * self.resolution + self.pixel_index[:, 1]

    def torch_buffers(self, device: torch.device | str, dtype: torch.dtype) -> dict[str, torch.Tensor]:
        """The layout as torch tensors on ``device`` (cached per device and dtype).

        Returns:
            ``face_ids`` (K long), ``barycentrics`` (K×3 ``dtype``), ``flat_index`` (K long).
        """
        key = (str(torch.device(device)), dtype)
        if key not in self._torch_cache:
            # Renormalised in the target dtype: float32 storage leaves Σw = 1 ± 6e-8, which
            # would lift float64 body points off their triangles.
            bary = torch.tensor(self.barycentrics, dtype=dtype, device=device)
            self._torch_cache[key] = {
                "face_ids": torch.tensor(self.face_ids, dtype=torch.long, device=device),
                "barycentrics": bary / bary.sum(dim=-1, keepdim=True),
                "flat_index": torch.tensor(self.flat_index, dtype=torch.long, device=device),
            }
        return self._torch_cache[key]

    def save(self, path: str | Path) -> None:
        """Write the layout to an ``.npz`` (plain arrays, loadable without pickle)."""
        np.savez(
            path,
            format_version=np.int64(LAYOUT_FORMAT_VERSION),
            resolution=np.int64(self.resolution),
            pixel_index=self.pixel_index,
            face_ids=self.face_ids,
            barycentrics=self.barycentrics,
            valid_mask=self.valid_mask,
            uv=self.uv,
        )

    @classmethod
    def load(cls, path: str | Path) -> "UVLayout":
        """Read a layout written by :meth:`save`; :class:`InputError` if the file is not one."""
        keys = ("format_version", "resolution", "pixel_index", "face_ids", "barycentrics", "valid_mask", "uv")
        try:
            with np.load(path, allow_pickle=False) as data:
                missing = [k for k in keys if k not in data.files]
                if missing:
                    raise InputError(path, f"not a UV layout file: missing key(s) {', '.join(missing)}")
                arrays = {k: data[k] for k in keys}
        except NPZ_ERRORS as exc:
            raise InputError(path, f"cannot read UV layout: {exc}") from exc
        version = int(arrays.pop("format_version"))
        if version != LAYOUT_FORMAT_VERSION:
            raise InputError(path, f"UV layout format version {version}, expected {LAYOUT_FORMAT_VERSION}")
        try:
            return cls(resolution=int(arrays.pop("resolution")), **arrays)
        except InputError as exc:
            raise InputError(path, exc.problem) from exc


def _frozen(array: np.ndarray, dtype) -> np.ndarray:
    out = np.array(array, dtype=dtype, copy=True)
    out.setflags(write=False)
    return out


def _shape(array: np.ndarray) -> str:
    return "×".join(map(str, array.shape)) or "scalar"


def check_layout_arrays(layout: UVLayout, source: str | Path | None) -> None:
    """Raise :class:`InputError` unless the layout's arrays have consistent shapes and values."""
    R, K = layout.resolution, layout.face_ids.shape[0] if layout.face_ids.ndim == 1 else -1
    if R < 1:
        raise InputError(source, f"resolution must be ≥ 1, got {R}")
    expected = {
        "face_ids": (K,),
        "pixel_index": (K, 2),
        "barycentrics": (K, 3),
        "uv": (K, 2),
        "valid_mask": (R, R),
    }
    for name, shape in expected.items():
        array = getattr(layout, name)
        if K < 0 or array.shape != shape:
            raise InputError(source, f"{name}: expected {'×'.join(map(str, shape))}, got {_shape(array)}")
    if K and (layout.pixel_index.min() < 0 or layout.pixel_index.max() >= R):
        raise InputError(source, f"pixel_index: values must lie in [0, {R})")
    if int(layout.valid_mask.sum()) != K or (
        K and not layout.valid_mask[layout.pixel_index[:, 0], layout.pixel_index[:, 1]].all()
    ):
        raise InputError(source, "valid_mask does not match pixel_index")


# --------------------------------------------------------------------------------------------
# Rasterisation (numpy, float64, vectorised over all triangle × bounding-box-pixel pairs)
# --------------------------------------------------------------------------------------------


def pixel_centre_uv(pixel_index: np.ndarray, resolution: int) -> np.ndarray:
    """UV of pixel centres.

    Args:
        pixel_index: K×2 int (row, col).
        resolution: R.

    Returns:
        K×2 float64 (u, v) = ((col + 0.5) / R, 1 − (row + 0.5) / R).
    """
    rows, cols = pixel_index[:, 0], pixel_index[:, 1]
    return np.stack([(cols + 0.5) / resolution, 1.0 - (rows + 0.5) / resolution], axis=1)


def uv_to_pixel_coords(uv: np.ndarray, resolution: int) -> np.ndarray:
    """Continuous pixel coordinates in which pixel (i, j) has its centre at (x, y) = (j, i).

    Args:
        uv: ...×2 UV coordinates.
        resolution: R.

    Returns:
        ...×2 float64 (x, y) = (u·R − 0.5, (1 − v)·R − 0.5).
    """
    uv = np.asarray(uv, dtype=np.float64)
    return np.stack([uv[..., 0] * resolution - 0.5, (1.0 - uv[..., 1]) * resolution - 0.5], axis=-1)


def triangle_pixel_boxes(tri_px: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The pixel-centre bounding box of each triangle, clipped to the image.

    Args:
        tri_px: F×3×2 triangle corners in pixel coordinates (see :func:`uv_to_pixel_coords`).
        resolution: R.

    Returns:
        (col0, row0, width, height), each F int64; width/height are 0 for triangles whose box
        holds no pixel centre.
    """
    lo = np.ceil(tri_px.min(axis=1) - INSIDE_EPS).astype(np.int64)
    hi = np.floor(tri_px.max(axis=1) + INSIDE_EPS).astype(np.int64)
    lo = np.clip(lo, 0, resolution)
    hi = np.clip(hi, -1, resolution - 1)
    size = np.maximum(hi - lo + 1, 0)
    return lo[:, 0], lo[:, 1], size[:, 0], size[:, 1]


def expand_box_pixels(
    col0: np.ndarray, row0: np.ndarray, width: np.ndarray, height: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (triangle, pixel) pair with the pixel centre in the triangle's box.

    Args:
        col0, row0, width, height: F int64 boxes from :func:`triangle_pixel_boxes`.

    Returns:
        (tri, row, col), each N int64 with N = Σ width·height; ``tri`` is non-decreasing.
    """
    count = width * height
    tri = np.repeat(np.arange(count.shape[0]), count)
    start = np.cumsum(count) - count
    local = np.arange(tri.shape[0]) - start[tri]
    w = width[tri]
    return tri, row0[tri] + local // w, col0[tri] + local % w


def barycentric_2d(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of 2D points in 2D triangles.

    Args:
        points: N×2.
        tri: N×3×2 triangle corners (a, b, c), non-degenerate.

    Returns:
        N×3 (w0, w1, w2) with points = w0·a + w1·b + w2·c.
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2, d = b - a, c - a, points - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    w1 = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
    w2 = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
    return np.stack([1.0 - w1 - w2, w1, w2], axis=1)


def signed_area_2d(tri: np.ndarray) -> np.ndarray:
    """Signed area of 2D triangles (positive when counter-clockwise).

    Args:
        tri: F×3×2.

    Returns:
        F.
    """
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def first_face_per_pixel(pixel: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Indices of the candidates that win their pixel: the lowest face id per pixel.

    Args:
        pixel: N int64 flat pixel index of each inside candidate.
        face: N int64 face id of each candidate.

    Returns:
        K int64 candidate indices, sorted by pixel (row-major).
    """
    order = np.lexsort((face, pixel))
    first = np.ones(order.shape[0], dtype=bool)
    first[1:] = pixel[order[1:]] != pixel[order[:-1]]
    return order[first]


def check_uv_inputs(
    uvs: np.ndarray, face_uv_indices: np.ndarray, face_mask: np.ndarray | None, source: str = "UV layout"
) -> None:
    """Raise :class:`InputError` unless uvs is finite T×2, face_uv_indices F×3 in range, face_mask F."""
    if uvs.ndim != 2 or uvs.shape[1] != 2:
        raise InputError(source, f"uvs: expected T×2, got {_shape(uvs)}")
    if not np.isfinite(uvs).all():
        raise InputError(source, "uvs: contains NaN or infinite values")
    if face_uv_indices.ndim != 2 or face_uv_indices.shape[1] != 3:
        raise InputError(source, f"face_uv_indices: expected F×3, got {_shape(face_uv_indices)}")
    if face_uv_indices.size and (face_uv_indices.min() < 0 or face_uv_indices.max() >= uvs.shape[0]):
        raise InputError(source, f"face_uv_indices: values must lie in [0, {uvs.shape[0]})")
    if face_mask is not None and face_mask.shape != (face_uv_indices.shape[0],):
        raise InputError(source, f"face_mask: expected {face_uv_indices.shape[0]} entries, got {_shape(face_mask)}")


def _as_numpy(array, dtype) -> np.ndarray:
    if isinstance(array, torch.Tensor):
        array = array.detach().cpu().numpy()
    return np.asarray(array, dtype=dtype)


def rasterise_uv_layout(uvs, face_uv_indices, resolution: int, face_mask=None) -> UVLayout:
    """Rasterise a UV layout into its valid pixels.

    Args:
        uvs: T×2 UV coordinates (numpy or torch).
        face_uv_indices: F×3 int, the UV vertex of each face corner (corner order = the 3D
            faces' corner order, so the barycentrics apply to the 3D triangle too).
        resolution: R.
        face_mask: F bool, False for faces that must not get pixels (internal faces); None = all.

    Returns:
        The :class:`UVLayout`. Faces whose UV triangle has (near) zero area get no pixels.
    """
    uvs = _as_numpy(uvs, np.float64)
    face_uv_indices = _as_numpy(face_uv_indices, np.int64)
    face_mask = None if face_mask is None else _as_numpy(face_mask, np.bool_)
    check_uv_inputs(uvs, face_uv_indices, face_mask)
    resolution = int(resolution)
    if resolution < 1:
        raise InputError("UV layout", f"resolution must be ≥ 1, got {resolution}")

    tri_px = uv_to_pixel_coords(uvs[face_uv_indices], resolution)  # F×3×2
    keep = np.abs(signed_area_2d(tri_px)) > 1e-12
    if face_mask is not None:
        keep &= face_mask
    face_of = np.flatnonzero(keep)
    tri_px = tri_px[face_of]

    col0, row0, width, height = triangle_pixel_boxes(tri_px, resolution)
    chunks = _chunk_bounds(width * height, _CANDIDATES_PER_CHUNK)
    hits = [_inside_candidates(tri_px, col0, row0, width, height, lo, hi) for lo, hi in chunks]
    tri = np.concatenate([h[0] for h in hits]) if hits else np.zeros(0, np.int64)
    rows = np.concatenate([h[1] for h in hits]) if hits else np.zeros(0, np.int64)
    cols = np.concatenate([h[2] for h in hits]) if hits else np.zeros(0, np.int64)
    bary = np.concatenate([h[3] for h in hits]) if hits else np.zeros((0, 3))

    faces = face_of[tri]
    win = first_face_per_pixel(rows * resolution + cols, faces)
    pixel_index = np.stack([rows[win], cols[win]], axis=1)
    valid_mask = np.zeros((resolution, resolution), dtype=bool)
    valid_mask[pixel_index[:, 0], pixel_index[:, 1]] = True
    return UVLayout(
        resolution=resolution,
        pixel_index=pixel_index,
        face_ids=faces[win],
        barycentrics=clamp_barycentrics(bary[win]),
        valid_mask=valid_mask,
        uv=pixel_centre_uv(pixel_index, resolution),
    )


def _chunk_bounds(counts: np.ndarray, budget: int) -> list[tuple[int, int]]:
    """Split faces [0, F) into consecutive ranges by where their candidates start.

    A range holds the faces whose first candidate falls in one block of ``budget``
    candidates, so it has at most ``budget`` plus one face's worth of candidates.
    """
    if counts.shape[0] == 0:
        return []
    block = (np.cumsum(counts) - counts) // budget
    cuts = np.flatnonzero(np.diff(block)) + 1
    edges = np.r_[0, cuts, counts.shape[0]]
    return list(zip(edges[:-1].tolist(), edges[1:].tolist()))


def _inside_candidates(tri_px, col0, row0, width, height, lo, hi):
    """The (triangle, row, col, barycentrics) candidates of faces lo..hi whose pixel centre is inside."""
    tri, rows, cols = expand_box_pixels(col0[lo:hi], row0[lo:hi], width[lo:hi], height[lo:hi])
    tri = tri + lo
    centres = np.stack([cols, rows], axis=1).astype(np.float64)
    bary = barycentric_2d(centres, tri_px[tri])
    inside = (bary >= -INSIDE_EPS).all(axis=1)
    return tri[inside], rows[inside], cols[inside], bary[inside]


def clamp_barycentrics(bary: np.ndarray) -> np.ndarray:
    """Project barycentrics accepted within the tolerance back onto the triangle.

    Args:
        bary: K×3, each ≥ −INSIDE_EPS.

    Returns:
        K×3 float32, ≥ 0, rows summing to 1.
    """
    bary = np.clip(bary, 0.0, None)
    return (bary / bary.sum(axis=1, keepdims=True)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Body points and local frames (torch, differentiable, any leading batch dimensions)
# --------------------------------------------------------------------------------------------


def _faces_tensor(faces, device: torch.device) -> torch.Tensor:
    if isinstance(faces, torch.Tensor):
        return faces.to(device=device, dtype=torch.long)
    return torch.as_tensor(np.asarray(faces, dtype=np.int64), device=device)


def pixel_triangles(vertices: torch.Tensor, faces, layout: UVLayout) -> torch.Tensor:
    """The posed triangle of every valid pixel.

    Args:
        vertices: B×V×3 (any leading dimensions) posed body vertices.
        faces: F×3 int (torch or numpy), the body topology.
        layout: the UV layout.

    Returns:
        B×K×3×3 triangle corners: ``[..., k, c, :]`` is corner c of pixel k's face.
    """
    face_ids = layout.torch_buffers(vertices.device, vertices.dtype)["face_ids"]
    corner_ids = _faces_tensor(faces, vertices.device)[face_ids]  # K×3
    return vertices[..., corner_ids, :]


def interpolate_barycentric(triangles: torch.Tensor, barycentrics: torch.Tensor) -> torch.Tensor:
    """Points inside triangles from their barycentric coordinates.

    Args:
        triangles: B×K×3×C corners.
        barycentrics: K×3 weights.

    Returns:
        B×K×C.
    """
    return torch.einsum("...kcx,kc->...kx", triangles, barycentrics)


def body_points(vertices: torch.Tensor, faces, layout: UVLayout) -> torch.Tensor:
    """The body point t_k of every valid pixel.

    Args:
        vertices: B×V×3 posed body vertices (any leading dimensions).
        faces: F×3 body faces.
        layout: the UV layout.

    Returns:
        B×K×3.
    """
    bary = layout.torch_buffers(vertices.device, vertices.dtype)["barycentrics"]
    return interpolate_barycentric(pixel_triangles(vertices, faces, layout), bary)


def triangle_edges(triangles: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The first two edges of triangles.

    Args:
        triangles: B×K×3×3 corners (v0, v1, v2).

    Returns:
        (v1 − v0, v2 − v0), each B×K×3.
    """
    return triangles[..., 1, :] - triangles[..., 0, :], triangles[..., 2, :] - triangles[..., 0, :]


def paper_frames(e1: torch.Tensor, e2: torch.Tensor) -> torch.Tensor:
    """SCALE paper appendix frames: unit edges and the unit normal.

    Args:
        e1, e2: B×K×3 triangle edges.

    Returns:
        B×K×3×3 with columns e1/|e1|, e2/|e2|, n = unit(e1 × e2). Not orthonormal: e1 and e2
        keep the triangle's angle, which is what the paper's residuals are expressed in.
    """
    e1 = F.normalize(e1, dim=-1)
    e2 = F.normalize(e2, dim=-1)
    e3 = F.normalize(torch.linalg.cross(e1, e2, dim=-1), dim=-1)
    return torch.stack([e1, e2, e3], dim=-1)


def official_frames(e1: torch.Tensor, e2: torch.Tensor) -> torch.Tensor:
    """Frames of the official SCALE code (``gen_transf_mtx_full_uv``).

    The edges stay unnormalised and the unit normal is scaled by the mean edge length of the
    whole map, so a residual of 1 along any axis is about one triangle size. The official code
    averages over all R×R pixels (invalid ones included, which point at face 0); here the mean
    runs over the K valid pixels only.

    Args:
        e1, e2: B×K×3 triangle edges.

    Returns:
        B×K×3×3 with columns e1, e2, unit(e1 × e2) · (mean_k |e1| + mean_k |e2|) / 2.
    """
    scale = 0.5 * (e1.norm(dim=-1).mean(dim=-1) + e2.norm(dim=-1).mean(dim=-1))  # B
    e3 = F.normalize(torch.linalg.cross(e1, e2, dim=-1), dim=-1) * scale[..., None, None]
    return torch.stack([e1, e2, e3], dim=-1)


def local_frames(vertices: torch.Tensor, faces, layout: UVLayout, mode: str = "paper") -> torch.Tensor:
    """The local frame T_k of every valid pixel, from the triangle its body point sits in.

    Args:
        vertices: B×V×3 posed body vertices (any leading dimensions).
        faces: F×3 body faces.
        layout: the UV layout.
        mode: ``"paper"`` (default: unit edges, unit normal; SCALE appendix) or ``"official"``
            (raw edges, normal scaled by the mean edge length; the released code).

    Returns:
        B×K×3×3, columns e1, e2, e3; a local residual r maps to the world as T_k r + t_k.
    """
    if mode not in FRAME_MODES:
        raise InputError("frame mode", f"expected one of {', '.join(FRAME_MODES)}, got {mode!r}")
    e1, e2 = triangle_edges(pixel_triangles(vertices, faces, layout))
    return paper_frames(e1, e2) if mode == "paper" else official_frames(e1, e2)


# --------------------------------------------------------------------------------------------
# Images
# --------------------------------------------------------------------------------------------


def posmap_image(points: torch.Tensor, layout: UVLayout) -> torch.Tensor:
    """Scatter per-pixel values into the R×R image (zeros at invalid pixels).

    Args:
        points: B×K×C (any leading dimensions; C = 3 for the positional map).
        layout: the UV layout.

    Returns:
        B×C×R×R, channels first for a conv net. Differentiable in ``points``.
    """
    R, K = layout.resolution, layout.num_pixels
    flat = layout.torch_buffers(points.device, points.dtype)["flat_index"]
    lead, C = points.shape[:-2], points.shape[-1]
    values = points.reshape(math.prod(lead), K, C)
    image = values.new_zeros(values.shape[0], R * R, C).index_copy(1, flat, values)
    return image.reshape(*lead, R, R, C).movedim(-1, -3)


def gather_pixels(image: torch.Tensor, layout: UVLayout) -> torch.Tensor:
    """Read the valid pixels of an image (the inverse of :func:`posmap_image`).

    Args:
        image: B×C×R×R (any leading dimensions).
        layout: the UV layout.

    Returns:
        B×K×C.
    """
    flat = layout.torch_buffers(image.device, image.dtype)["flat_index"]
    return image.flatten(-2)[..., flat].transpose(-1, -2)


# --------------------------------------------------------------------------------------------
# Root normalisation (the pose input is invariant to global orientation and translation)
# --------------------------------------------------------------------------------------------


def normalise_by_root(points: torch.Tensor, root_rotation: torch.Tensor, root_position: torch.Tensor) -> torch.Tensor:
    """Express points in the root joint's frame: R_rootᵀ (x − p_root).

    Args:
        points: B×N×3 world points.
        root_rotation: B×3×3 root orientation (root frame → world).
        root_position: B×3 root position in the world.

    Returns:
        B×N×3.
    """
    # Row vectors: (Rᵀ y)ᵀ = yᵀ R.
    return (points - root_position[..., None, :]) @ root_rotation


def denormalise_by_root(points: torch.Tensor, root_rotation: torch.Tensor, root_position: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalise_by_root`: R_root y + p_root.

    Args:
        points: B×N×3 points in the root frame.
        root_rotation: B×3×3.
        root_position: B×3.

    Returns:
        B×N×3 world points.
    """
    return points @ root_rotation.transpose(-1, -2) + root_position[..., None, :]


def normalise_frames(frames: torch.Tensor, root_rotation: torch.Tensor) -> torch.Tensor:
    """Express local frames in the root joint's frame: R_rootᵀ T_k.

    Args:
        frames: B×K×3×3.
        root_rotation: B×3×3.

    Returns:
        B×K×3×3.
    """
    return root_rotation.transpose(-1, -2)[..., None, :, :] @ frames


def denormalise_frames(frames: torch.Tensor, root_rotation: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`normalise_frames`: R_root T_k.

    Args:
        frames: B×K×3×3 in the root frame.
        root_rotation: B×3×3.

    Returns:
        B×K×3×3 world frames.
    """
    return root_rotation[..., None, :, :] @ frames


# --------------------------------------------------------------------------------------------
# Patch areas (for adaptive upsampling at inference)
# --------------------------------------------------------------------------------------------


def patch_areas(points: torch.Tensor) -> torch.Tensor:
    """Area of each patch, from its points on a regular √M×√M grid (paper appendix).

    Each grid cell is split into two triangles and their areas are summed, which is what the
    paper uses to resample points in proportion to patch size.

    Args:
        points: B×K×M×3, M = s² points per patch in row-major grid order (the order of
            ``meshgrid(linspace, linspace)`` flattened).

    Returns:
        B×K.
    """
    s = int(round(points.shape[-2] ** 0.5))
    if s * s != points.shape[-2] or s < 2:
        raise InputError("patch points", f"expected a square grid of ≥ 4 points per patch, got M={points.shape[-2]}")
    grid = points.reshape(*points.shape[:-2], s, s, 3)
    p00, p01 = grid[..., :-1, :-1, :], grid[..., :-1, 1:, :]
    p10, p11 = grid[..., 1:, :-1, :], grid[..., 1:, 1:, :]
    lower = torch.linalg.cross(p01 - p00, p10 - p00, dim=-1).norm(dim=-1)
    upper = torch.linalg.cross(p01 - p11, p10 - p11, dim=-1).norm(dim=-1)
    return 0.5 * (lower + upper).flatten(-2).sum(dim=-1)
