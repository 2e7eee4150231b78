"""Local attention over 3D neighbourhoods in world coordinates.

Neighbourhoods come from a spatial index (scipy's ``cKDTree``, built on the CPU from the
detached centres and queried with several worker threads), never from an O(N^2) distance
matrix: building the tree costs O(N log N) and each query O(k log N). The index is built
on the CPU on every device (the neighbour lists carry no gradient); the attention itself
runs on the tensors' device.

Each layer is a pre-norm transformer block whose attention for Gaussian i looks only at
its k nearest neighbours j (itself included). Relative offsets ``mu_j - mu_i``, divided
by the mean neighbour distance of i (so that the encoding means the same thing at every
prediction stage, whose Gaussians differ in spacing by up to 4x), go through a small MLP
and are added to keys and values (Point-Transformer style positional encoding).
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import nn

from gs4.errors import RenderInputError

__all__ = ["knn_indices", "neighbour_scale", "KNNAttentionLayer"]


def knn_indices(points: torch.Tensor, k: int, *, workers: int = 2) -> torch.Tensor:
    """Indices of the k nearest neighbours of every point (itself first).

    points: [N, 3] (any device; detached). Returns [N, min(k, N)] int64 on points' device,
    sorted by distance, so column 0 is the point itself (up to exact duplicates).
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise RenderInputError(f"knn_indices: points must have shape [N, 3], got {list(points.shape)}")
    if k < 1:
        raise RenderInputError(f"knn_indices: k must be >= 1, got {k}")
    n = points.shape[0]
    if n == 0:
        return torch.zeros(0, min(k, 1), dtype=torch.int64, device=points.device)
    kk = min(k, n)
    pts = points.detach().to("cpu", torch.float64).numpy()
    if not np.isfinite(pts).all():
        raise RenderInputError("knn_indices: points contain non-finite values")
    tree = cKDTree(pts)
    _, idx = tree.query(pts, k=kk, workers=workers)
    idx = np.asarray(idx, dtype=np.int64).reshape(n, kk)
    # Put each point itself in column 0 even when duplicates tie at distance 0.
    self_idx = np.arange(n, dtype=np.int64)
    has_self = idx == self_idx[:, None]
    first = np.where(has_self.any(1), has_self.argmax(1), kk - 1)
    idx[np.arange(n), first] = idx[:, 0]
    idx[:, 0] = self_idx
    return torch.from_numpy(idx).to(points.device)


def neighbour_scale(points: torch.Tensor, nbr: torch.Tensor) -> torch.Tensor:
    """Mean distance from each point to its neighbours (column 0, itself, excluded).

    points: [N, 3]; nbr: [N, k]. Returns [N] (>= 1e-6; 1.0 where k == 1).
    """
    assert points.ndim == 2 and points.shape[1] == 3, points.shape
    assert nbr.ndim == 2 and nbr.shape[0] == points.shape[0], (nbr.shape, points.shape)
    if nbr.shape[1] < 2:
        return torch.ones(points.shape[0], dtype=points.dtype, device=points.device)
    p = points.detach()
    d = (p[nbr[:, 1:]] - p[:, None, :]).norm(dim=-1)  # [N, k-1]
    return d.mean(dim=1).clamp_min(1e-6)


class KNNAttentionLayer(nn.Module):
    """Pre-norm transformer block with multi-head attention over k nearest neighbours."""

    def __init__(self, dim: int, heads: int, mlp_ratio: float = 2.0) -> None:
        super().__init__()
        if dim % heads != 0:
            raise ValueError(f"KNNAttentionLayer: dim {dim} must be divisible by heads {heads}")
        self.dim = dim
        self.heads = heads
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.pos = nn.Sequential(nn.Linear(4, dim), nn.GELU(), nn.Linear(dim, dim))
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor, points: torch.Tensor, nbr: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """x: [N, D] tokens; points: [N, 3] world centres; nbr: [N, k] neighbour indices;
        scale: [N] neighbourhood scale (metres). Returns [N, D]."""
        n, d = x.shape
        assert d == self.dim, (x.shape, self.dim)
        assert points.shape == (n, 3) and nbr.shape[0] == n and scale.shape == (n,), (points.shape, nbr.shape, scale.shape)
        k = nbr.shape[1]
        h = self.heads
        dh = d // h
        q, key, val = self.qkv(self.norm1(x)).chunk(3, dim=-1)  # [N, D] each
        rel = (points[nbr] - points[:, None, :]) / scale[:, None, None]  # [N, k, 3]
        rel = torch.cat([rel, rel.norm(dim=-1, keepdim=True)], dim=-1)  # [N, k, 4]
        pe = self.pos(rel)  # [N, k, D]
        kn = (key[nbr] + pe).view(n, k, h, dh)
        vn = (val[nbr] + pe).view(n, k, h, dh)
        logits = (q.view(n, 1, h, dh) * kn).sum(-1) / dh**0.5  # [N, k, H]
        w = torch.softmax(logits, dim=1)
        out = (w.unsqueeze(-1) * vn).sum(1).reshape(n, d)  # [N, D]
        x = x + self.proj(out)
        return x + self.mlp(self.norm2(x))
