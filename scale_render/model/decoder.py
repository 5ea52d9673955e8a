"""The shared patch decoder g_w(u_k, p; z_k): an 8-layer MLP with an input skip into layer 4 and
three heads (residual, normal, colour) from layer 6 (SCALE appendix, DeepSDF-style skip).

Every point of patch k shares u_k and z_k, so the parts of layers 1 and 4 that read them are
computed once per patch (K rows) and gathered for its points; only the p-dependent part is per
point. That is the same function as the plain MLP on [u_k, p, z_k], with ~1.4 fewer GFLOP per
frame at paper size. Points are given as (patch index, p) pairs, so a patch may carry any number
of points (the regular training grid, random positions, adaptive upsampling).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch
from torch import nn
from torch.nn import functional as F

from scale_render.model.decoder_kernel import (
    decoder_forward,
    fused_norm_softplus_ready,
    norm_softplus,
    softplus,
    softplus_project,
    softplus_rows,
)

# Points per chunk of the folded inference path: larger chunks let the products run at the
# measured matmul rate (1,024 was about 5 % slower here); 4,096 bounds the activations to 12 MB.
INFERENCE_CHUNK = 4096


class PatchLinear(nn.Module):
    """A linear layer on [per-patch input, per-point input], split so the patch part runs once per patch.

    Args:
        patch_features: size of the per-patch input (u_k, z_k; may be 0).
        point_features: size of the per-point input (p and/or the previous layer).
        out_features: output size.
    """

    def __init__(self, patch_features: int, point_features: int, out_features: int):
        super().__init__()
        self.point = nn.Linear(point_features, out_features)
        self.patch = nn.Linear(patch_features, out_features, bias=False) if patch_features else None

    def forward(
        self,
        patch_input: torch.Tensor | None,
        patch_index: torch.Tensor,
        point_input: torch.Tensor,
        with_bias: bool = True,
    ) -> torch.Tensor:
        """patch_input B×K×Cp (or None), patch_index P (the patch of each point), point_input
        B×P×Cq (or 1×P×Cq) → B×P×out (without the bias when ``with_bias`` is False)."""
        out = self.point(point_input) if with_bias else F.linear(point_input, self.point.weight)
        if self.patch is not None and patch_input is not None:
            out = add_patch_rows(out, self.patch(patch_input), patch_index)
        return out


def add_patch_rows(per_point: torch.Tensor, per_patch: torch.Tensor, patch_index: torch.Tensor) -> torch.Tensor:
    """per_point plus each point's row of per_patch: B×P×C (or 1×P×C) + B×K×C, P patch indices → B×P×C.

    When the points come patch by patch, M each (the regular grid of training), this is a
    broadcasting add over a B×K×M×C view: one pass, and the gradient of per_patch is a sum over M
    instead of index_put's scattered adds (4× faster here).
    """
    _, patches, channels = per_patch.shape
    total = patch_index.shape[0]
    m = total // patches
    if total == m * patches and torch.equal(patch_index, _grid_index(patches, m, str(patch_index.device))):
        out = per_point.view(per_point.shape[0], patches, m, channels) + per_patch[:, :, None]
        return out.view(out.shape[0], total, channels)
    return per_point + per_patch[:, patch_index]


@lru_cache(maxsize=8)
def _grid_index(patches: int, points_per_patch: int, device: str) -> torch.Tensor:
    return torch.arange(patches, device=device).repeat_interleave(points_per_patch)


class NormAct(nn.Module):
    """BatchNorm over all points, then Softplus(β=1).

    ``per_frame``: normalise each frame's points with that frame's own statistics (an instance
    norm over the points, the same affine parameters), in training and inference alike; nothing
    is folded, and the running statistics stay unused. (Vert-Offset, one point per patch, leans
    on the statistics of the frame it decodes: with running ones it falls apart.)
    """

    def __init__(self, features: int, per_frame: bool = False):
        super().__init__()
        self.norm = nn.BatchNorm1d(features)
        self.per_frame = per_frame

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: B×P×C (or B×C on the global decoder's path, where per-frame has no points to pool)."""
        shape = x.shape
        if self.per_frame and x.dim() == 3:
            n = self.norm
            return softplus(F.instance_norm(x.transpose(1, 2), weight=n.weight, bias=n.bias, eps=n.eps).transpose(1, 2))
        return softplus(self.norm(x.reshape(-1, shape[-1]))).reshape(shape)

    def after_linear(self, layer, x: torch.Tensor, *args) -> torch.Tensor:
        """``self(layer(x))`` for an nn.Linear or a PatchLinear (``layer(*args, x)``). In training
        on the kernel the Linear runs without its bias and BatchNorm + Softplus run fused
        (``decoder_kernel.norm_softplus``): the same values, gradients and running statistics."""
        linear = layer.point if isinstance(layer, PatchLinear) else layer
        z = layer(*args, x, with_bias=False) if args else F.linear(x, linear.weight)
        shape = z.shape
        if self.per_frame or not fused_norm_softplus_ready(self.norm, z.reshape(-1, shape[-1])):
            return self(z + linear.bias if linear.bias is not None else z)
        return norm_softplus(z.reshape(-1, shape[-1]), self.norm, linear.bias).reshape(shape)


class Head(nn.Module):
    """Layers 6–8 of one output branch: two [Linear, BN, Softplus] and a final Linear to 3."""

    def __init__(self, width: int, per_frame: bool = False):
        super().__init__()
        self.l6, self.n6 = nn.Linear(width, width), NormAct(width, per_frame)
        self.l7, self.n7 = nn.Linear(width, width), NormAct(width, per_frame)
        self.l8 = nn.Linear(width, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.l8(self.n7.after_linear(self.l7, self.n6.after_linear(self.l6, x)))


class PatchDecoder(nn.Module):
    """g_w: (u_k, p, z_k) → residual r (3), normal n (3, unit), colour c (3, in [0, 1]).

    Args:
        feature_dim: size of z_k. width: MLP width. use_uv_coords: include u_k.
        predict_normals, predict_colors: build those heads.
        norm: ``batch`` (BatchNorm over all points of a batch; folded at inference) or ``frame``
            (each frame's points with their own statistics, see :class:`NormAct`).
    """

    def __init__(
        self,
        feature_dim: int = 64,
        width: int = 256,
        use_uv_coords: bool = True,
        predict_normals: bool = True,
        predict_colors: bool = True,
        norm: str = "batch",
    ):
        super().__init__()
        self.use_uv_coords = use_uv_coords
        self.per_frame = norm == "frame"
        patch_in = feature_dim + (2 if use_uv_coords else 0)
        f = self.per_frame
        self.l1, self.n1 = PatchLinear(patch_in, 2, width), NormAct(width, f)
        self.l2, self.n2 = nn.Linear(width, width), NormAct(width, f)
        self.l3, self.n3 = nn.Linear(width, width), NormAct(width, f)
        self.l4, self.n4 = PatchLinear(patch_in, width + 2, width), NormAct(width, f)  # the input skip
        self.l5, self.n5 = nn.Linear(width, width), NormAct(width, f)
        self.residual = Head(width, f)
        self.normal = Head(width, f) if predict_normals else None
        self.color = Head(width, f) if predict_colors else None

    def forward(
        self, features: torch.Tensor, uv: torch.Tensor, patch_index: torch.Tensor, positions: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """
        Args:
            features: B×K×C local pose features z_k. uv: K×2 patch UV coordinates u_k in [0, 1].
            patch_index: P long, the patch of each point. positions: P×2, p inside its patch, in [0, 1]².
        Returns:
            dict with ``residuals`` B×P×3, and ``normals`` (unit) / ``colors`` ([0, 1]) B×P×3
            when those heads exist.
        """
        batch = features.shape[0]
        patch_input = features
        if self.use_uv_coords:
            patch_input = torch.cat([features, uv[None].expand(batch, -1, -1).to(features)], dim=-1)
        if not self.training and not torch.is_grad_enabled() and not self.per_frame:
            return self._forward_folded(patch_input, patch_index, positions.to(features))
        p = positions.to(features)[None].expand(batch, -1, -1)
        h = self.n1.after_linear(self.l1, p, patch_input, patch_index)
        h = self.n2.after_linear(self.l2, h)
        h = self.n3.after_linear(self.l3, h)
        h = self.n4.after_linear(self.l4, torch.cat([h, p], dim=-1), patch_input, patch_index)
        h = self.n5.after_linear(self.l5, h)
        out = {"residuals": self.residual(h)}
        if self.normal is not None:
            out["normals"] = F.normalize(self.normal(h), dim=-1)
        if self.color is not None:
            out["colors"] = torch.sigmoid(self.color(h))
        return out

    def _forward_folded(
        self,
        patch_input: torch.Tensor,
        patch_index: torch.Tensor,
        positions: torch.Tensor,
        chunk: int = INFERENCE_CHUNK,
        dtype: torch.dtype | None = None,
    ) -> dict[str, torch.Tensor]:
        """Inference: the same function with each BatchNorm folded into its Linear, run over
        chunks of points so the activations stay in cache. Each Linear runs as a plain product; its
        bias and the per-patch and p parts are added by the decoder kernel in the same pass (see
        ``decoder_kernel.py``). The heads' first layers run as one product, their last in the kernel.
        ``dtype`` (bfloat16 under autocast) is the type of the big products and the activations
        between layers; per-patch tables, biases, the p parts and the outputs stay float32."""
        if torch.is_autocast_enabled("cpu"):  # the bf16 path: the big products in that type
            with torch.autocast("cpu", enabled=False):
                return self._forward_folded(
                    patch_input.float(), patch_index, positions.float(), chunk, torch.get_autocast_dtype("cpu")
                )
        folded = self._folded(dtype or patch_input.dtype)
        batch, patches, width = patch_input.shape[0], patch_input.shape[1], folded.b1.shape[0]
        activation = folded.w5.dtype  # of h between layers: the products' type
        # the per-patch parts of layers 1 and 4, once per patch: (B·K)×W tables
        patch_input, positions = patch_input.float(), positions.float()
        patch1 = (patch_input @ folded.w1_patch).reshape(-1, width) if folded.w1_patch is not None else None
        patch4 = (patch_input @ folded.w4_patch).reshape(-1, width) if folded.w4_patch is not None else None
        out = (
            self._forward_blocks(folded, patch1, patch4, patch_index, positions, batch, patches)
            if activation == torch.float32
            else None
        )
        if out is None:
            out = self._forward_chunks(folded, patch1, patch4, patch_index, positions, batch, patches, chunk)
        result = dict(zip(folded.head_names, out.unbind(0)))
        if "normals" in result:
            result["normals"] = F.normalize(result["normals"], dim=-1)
        if "colors" in result:
            result["colors"] = torch.sigmoid(result["colors"])
        return result

    @staticmethod
    def _forward_chunks(
        folded: "FoldedDecoder",
        patch1,
        patch4,
        patch_index: torch.Tensor,
        positions: torch.Tensor,
        batch: int,
        patches: int,
        chunk: int,
    ) -> torch.Tensor:
        """The folded decoder as torch products and kernel passes over chunks of points: heads×B×P×3."""
        width, total, heads = folded.b1.shape[0], patch_index.shape[0], len(folded.head_names)
        activation = folded.w5.dtype
        out = positions.new_empty(heads, batch, total, 3)
        for start in range(0, total, chunk):
            index, p = patch_index[start : start + chunk], positions[start : start + chunk]
            if batch > 1:  # rows are (body, point); each body has its own table rows
                index = (index[None] + patches * torch.arange(batch, device=index.device)[:, None]).reshape(-1)
                p = p.repeat(batch, 1)
            tables = (patch1, index) if patch1 is not None else (None, None)
            h = softplus_rows(
                None,
                folded.b1,
                *tables,
                p,
                folded.w1_point,
                out=positions.new_empty(p.shape[0], width, dtype=activation),
            )
            for w, b in folded.trunk:
                z = h @ w
                h = softplus_rows(z, b, out=z)
            z = h @ folded.w4_trunk  # the input skip: the (u_k, z_k) and p parts come in with the activation
            tables = (patch4, index) if patch4 is not None else (None, None)
            h = softplus_rows(z, folded.b4, *tables, p, folded.w4_point, out=z)
            z = h @ folded.w5
            h = softplus_rows(z, folded.b5, out=z)
            h6 = h @ folded.w6  # rows × heads·W: every head's layer 6 in one product
            h6 = softplus_rows(h6, folded.b6, out=h6)
            for i in range(heads):
                # layer 7's activation and layer 8 in one pass
                head = softplus_project(
                    h6[:, i * width : (i + 1) * width] @ folded.w7[i], folded.b7[i], folded.w8[i], folded.b8[i]
                )
                out[i, :, start : start + chunk] = head.view(batch, -1, 3)
        return out

    @staticmethod
    def _forward_blocks(
        folded: "FoldedDecoder",
        patch1,
        patch4,
        patch_index: torch.Tensor,
        positions: torch.Tensor,
        batch: int,
        patches: int,
    ) -> torch.Tensor | None:
        """Every point in one call of the C decoder (``decoder_kernel.decoder_forward``): heads×B×P×3, or
        None where it is not available."""
        width, total = folded.b1.shape[0], patch_index.shape[0]
        rows = (
            patch_index
            if batch == 1
            else (patch_index[None] + patches * torch.arange(batch, device=patch_index.device)[:, None]).reshape(-1)
        )
        p = positions.contiguous() if batch == 1 else positions.repeat(batch, 1)
        weights = [
            folded.w1_point,
            folded.b1,
            *folded.trunk[0],
            *folded.trunk[1],
            folded.w4_point,
            folded.w4_trunk,
            folded.b4,
            folded.w5,
            folded.b5,
            folded.w6,
            folded.b6,
        ]
        for i in range(len(folded.head_names)):
            weights += [folded.w7[i], folded.b7[i], folded.w8[i], folded.b8[i]]
        out = decoder_forward(weights, len(folded.head_names), width, patch1, patch4, rows.contiguous(), p)
        return None if out is None else out.view(-1, batch, total, 3)

    def _folded(self, dtype: torch.dtype) -> "FoldedDecoder":
        """The folded weights in ``dtype``, rebuilt only when a parameter or BatchNorm statistic has changed."""
        version = (dtype, *((t.data_ptr(), t._version) for t in (*self.parameters(), *self.buffers())))
        cached = getattr(self, "_folded_cache", None)
        if cached is None or cached[0] != version:
            with torch.no_grad():
                cached = (version, fold_decoder(self, dtype))
            self._folded_cache = cached
        return cached[1]


@dataclass
class FoldedDecoder:
    """A PatchDecoder's eval-mode weights with BatchNorm folded in, transposed for ``x @ w`` (in×out).
    The big products' weights are in the inference dtype; the rest, read by the kernel or
    applied once per patch, in float32."""

    w1_point: torch.Tensor
    w1_patch: torch.Tensor | None
    b1: torch.Tensor
    trunk: list[tuple[torch.Tensor, torch.Tensor]]  # layers 2 and 3
    w4_point: torch.Tensor  # the p part of the skip layer
    w4_trunk: torch.Tensor
    w4_patch: torch.Tensor | None
    b4: torch.Tensor
    w5: torch.Tensor
    b5: torch.Tensor
    head_names: list[str]
    w6: torch.Tensor  # W × heads·W
    b6: torch.Tensor
    w7: list[torch.Tensor]
    b7: list[torch.Tensor]
    w8: list[torch.Tensor]  # heads' last layers as Linear weights, 3×W
    b8: list[torch.Tensor]


def fold_decoder(decoder: PatchDecoder, dtype: torch.dtype = torch.float32) -> FoldedDecoder:
    """Fold every BatchNorm of an eval-mode decoder into its Linear (see ``FoldedDecoder``)."""
    w1_point, b1, w1_patch = fold_patch_linear(decoder.l1, decoder.n1)
    w4, b4, w4_patch = fold_patch_linear(decoder.l4, decoder.n4)
    trunk = [fold_linear_norm(decoder.l2, decoder.n2), fold_linear_norm(decoder.l3, decoder.n3)]
    w5, b5 = fold_linear_norm(decoder.l5, decoder.n5)
    heads = [
        (name, head)
        for name, head in (("residuals", decoder.residual), ("normals", decoder.normal), ("colors", decoder.color))
        if head is not None
    ]
    layer6 = [fold_linear_norm(head.l6, head.n6) for _, head in heads]
    layer7 = [fold_linear_norm(head.l7, head.n7) for _, head in heads]

    def t(w: torch.Tensor | None, to: torch.dtype = dtype) -> torch.Tensor | None:
        return None if w is None else w.T.to(to).contiguous()

    def b(bias: torch.Tensor) -> torch.Tensor:  # what the kernel reads stays float32
        return bias.float().contiguous()

    f32 = torch.float32
    return FoldedDecoder(
        w1_point=t(w1_point, f32),
        w1_patch=t(w1_patch, f32),
        b1=b(b1),
        trunk=[(t(w), b(bias)) for w, bias in trunk],
        w4_point=t(w4[:, -2:], f32),
        w4_trunk=t(w4[:, :-2]),
        w4_patch=t(w4_patch, f32),
        b4=b(b4),
        w5=t(w5),
        b5=b(b5),
        head_names=[name for name, _ in heads],
        w6=t(torch.cat([w for w, _ in layer6])),
        b6=b(torch.cat([bias for _, bias in layer6])),
        w7=[t(w) for w, _ in layer7],
        b7=[b(bias) for _, bias in layer7],
        w8=[b(head.l8.weight) for _, head in heads],
        b8=[b(head.l8.bias) for _, head in heads],
    )


def fold_linear_norm(linear: nn.Linear, norm: NormAct) -> tuple[torch.Tensor, torch.Tensor]:
    """(weight, bias) of Linear followed by an eval-mode BatchNorm, as one Linear."""
    bn = norm.norm
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return linear.weight * scale[:, None], (linear.bias - bn.running_mean) * scale + bn.bias


def fold_patch_linear(layer: PatchLinear, norm: NormAct) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """(point weight, bias, patch weight or None) of a PatchLinear followed by an eval-mode BatchNorm."""
    w_point, bias = fold_linear_norm(layer.point, norm)
    if layer.patch is None:
        return w_point, bias, None
    bn = norm.norm
    return w_point, bias, layer.patch.weight * (bn.weight / torch.sqrt(bn.running_var + bn.eps))[:, None]


def patch_grid(points_per_patch: int) -> torch.Tensor:
    """The regular √M×√M grid of p inside a patch, cell centres in [0, 1]²: M×2 (M = 1 → the centre)."""
    side = int(round(points_per_patch**0.5))
    ticks = (torch.arange(side, dtype=torch.float32) + 0.5) / side
    return torch.stack(torch.meshgrid(ticks, ticks, indexing="ij"), dim=-1).reshape(-1, 2)


def grid_pairs(num_patches: int, grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(patch index K·M, positions K·M×2) for the same M-point grid on every patch, patch-major."""
    m = grid.shape[0]
    return torch.arange(num_patches, device=grid.device).repeat_interleave(m), grid.repeat(num_patches, 1)
