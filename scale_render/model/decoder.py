"""The shared patch decoder g_w(u_k, p; z_k): an 8-layer MLP with an input skip into layer 4 and
three heads (residual, normal, colour) from layer 6 (SCALE appendix, DeepSDF-style skip).

Every point of patch k shares u_k and z_k, so the parts of layers 1 and 4 that read them are
computed once per patch (K rows) and gathered for its points; only the p-dependent part is per
point. That is the same function as the plain MLP on [u_k, p, z_k], with ~1.4 fewer GFLOP per
frame at paper size. Points are given as (patch index, p) pairs, so a patch may carry any number
of points (the regular training grid, random positions, adaptive upsampling).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


# Points per chunk of the folded inference path: a 1024×256 fp32 activation (1 MB) stays in L2.
INFERENCE_CHUNK = 1024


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

    def forward(self, patch_input: torch.Tensor | None, patch_index: torch.Tensor, point_input: torch.Tensor) -> torch.Tensor:
        """patch_input B×K×Cp (or None), patch_index P (the patch of each point), point_input
        B×P×Cq (or 1×P×Cq) → B×P×out."""
        out = self.point(point_input)
        if self.patch is not None and patch_input is not None:
            out = out + self.patch(patch_input)[:, patch_index]
        return out


class NormAct(nn.Module):
    """BatchNorm over all points, then Softplus(β=1)."""

    def __init__(self, features: int):
        super().__init__()
        self.norm = nn.BatchNorm1d(features)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return F.softplus(self.norm(x.reshape(-1, shape[-1])).reshape(shape))


class Head(nn.Module):
    """Layers 6–8 of one output branch: two [Linear, BN, Softplus] and a final Linear to 3."""

    def __init__(self, width: int):
        super().__init__()
        self.l6, self.n6 = nn.Linear(width, width), NormAct(width)
        self.l7, self.n7 = nn.Linear(width, width), NormAct(width)
        self.l8 = nn.Linear(width, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.l8(self.n7(self.l7(self.n6(self.l6(x)))))


class PatchDecoder(nn.Module):
    """g_w: (u_k, p, z_k) → residual r (3), normal n (3, unit), colour c (3, in [0, 1]).

    Args:
        feature_dim: size of z_k. width: MLP width. use_uv_coords: include u_k.
        predict_normals, predict_colors: build those heads.
    """

    def __init__(self, feature_dim: int = 64, width: int = 256, use_uv_coords: bool = True,
                 predict_normals: bool = True, predict_colors: bool = True):
        super().__init__()
        self.use_uv_coords = use_uv_coords
        patch_in = feature_dim + (2 if use_uv_coords else 0)
        self.l1, self.n1 = PatchLinear(patch_in, 2, width), NormAct(width)
        self.l2, self.n2 = nn.Linear(width, width), NormAct(width)
        self.l3, self.n3 = nn.Linear(width, width), NormAct(width)
        self.l4, self.n4 = PatchLinear(patch_in, width + 2, width), NormAct(width)  # the input skip
        self.l5, self.n5 = nn.Linear(width, width), NormAct(width)
        self.residual = Head(width)
        self.normal = Head(width) if predict_normals else None
        self.color = Head(width) if predict_colors else None

    def forward(self, features: torch.Tensor, uv: torch.Tensor, patch_index: torch.Tensor,
                positions: torch.Tensor) -> dict[str, torch.Tensor]:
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
        if not self.training and not torch.is_grad_enabled():
            return self._forward_folded(patch_input, patch_index, positions.to(features))
        p = positions.to(features)[None].expand(batch, -1, -1)
        h = self.n1(self.l1(patch_input, patch_index, p))
        h = self.n2(self.l2(h))
        h = self.n3(self.l3(h))
        h = self.n4(self.l4(patch_input, patch_index, torch.cat([h, p], dim=-1)))
        h = self.n5(self.l5(h))
        out = {"residuals": self.residual(h)}
        if self.normal is not None:
            out["normals"] = F.normalize(self.normal(h), dim=-1)
        if self.color is not None:
            out["colors"] = torch.sigmoid(self.color(h))
        return out


    def _forward_folded(self, patch_input: torch.Tensor, patch_index: torch.Tensor, positions: torch.Tensor,
                        chunk: int = INFERENCE_CHUNK) -> dict[str, torch.Tensor]:
        """Inference: the same function with each BatchNorm folded into its Linear, run over
        chunks of points so the activations stay in cache (Softplus on a cache-resident chunk
        is twice as fast here as on the whole 10 MB activation)."""
        trunk = [fold_linear_norm(self.l2, self.n2), fold_linear_norm(self.l3, self.n3)]
        w1_point, b1, w1_patch = fold_patch_linear(self.l1, self.n1)
        w4_point, b4, w4_patch = fold_patch_linear(self.l4, self.n4)
        w5 = fold_linear_norm(self.l5, self.n5)
        heads = {name: head for name, head in (("residuals", self.residual), ("normals", self.normal),
                                               ("colors", self.color)) if head is not None}
        folded_heads = {name: (fold_linear_norm(h.l6, h.n6), fold_linear_norm(h.l7, h.n7), (h.l8.weight, h.l8.bias))
                        for name, h in heads.items()}
        patch1 = patch_input @ w1_patch.T if w1_patch is not None else None  # B×K×W, once per patch
        patch4 = patch_input @ w4_patch.T if w4_patch is not None else None
        batch, total = patch_input.shape[0], patch_index.shape[0]
        out = {name: patch_input.new_empty(batch, total, 3) for name in heads}
        for start in range(0, total, chunk):
            index = patch_index[start:start + chunk]
            p = positions[start:start + chunk][None].expand(batch, -1, -1)
            h = F.linear(p, w1_point, b1)
            if patch1 is not None:
                h += patch1[:, index]
            h = F.softplus(h)
            for w, b in trunk:
                h = F.softplus(F.linear(h, w, b))
            h = F.linear(torch.cat([h, p], dim=-1), w4_point, b4)
            if patch4 is not None:
                h += patch4[:, index]
            h = F.softplus(h)
            h = F.softplus(F.linear(h, *w5))
            for name, (l6, l7, l8) in folded_heads.items():
                out[name][:, start:start + chunk] = F.linear(F.softplus(F.linear(F.softplus(F.linear(h, *l6)), *l7)), *l8)
        if "normals" in out:
            out["normals"] = F.normalize(out["normals"], dim=-1)
        if "colors" in out:
            out["colors"] = torch.sigmoid(out["colors"])
        return out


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
    side = int(round(points_per_patch ** 0.5))
    ticks = (torch.arange(side, dtype=torch.float32) + 0.5) / side
    return torch.stack(torch.meshgrid(ticks, ticks, indexing="ij"), dim=-1).reshape(-1, 2)


def grid_pairs(num_patches: int, grid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(patch index K·M, positions K·M×2) for the same M-point grid on every patch, patch-major."""
    m = grid.shape[0]
    return torch.arange(num_patches, device=grid.device).repeat_interleave(m), grid.repeat(num_patches, 1)
