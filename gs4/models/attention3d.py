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
from torch.nn import functional as F

from gs4.errors import RenderInputError

__all__ = ["NeighbourIndex", "knn_indices", "neighbour_scale", "KNNAttentionLayer"]


class NeighbourIndex:
    """A k-nearest-neighbour index over fixed points, queried for any subset of them.

    points: [N, 3] (any device; detached); k: neighbourhood size (itself included). The
    tree is built once; :meth:`query` answers for the rows asked, so a caller that needs
    the neighbourhoods of a few points pays only for those.
    """

    def __init__(self, points: torch.Tensor, k: int, *, workers: int = 2) -> None:
        if points.ndim != 2 or points.shape[1] != 3:
            raise RenderInputError(f"knn_indices: points must have shape [N, 3], got {list(points.shape)}")
        if k < 1:
            raise RenderInputError(f"knn_indices: k must be >= 1, got {k}")
        self.n = points.shape[0]
        self.k = min(k, max(self.n, 1))
        self.device = points.device
        self.workers = workers
        self._pts = points.detach().to("cpu", torch.float64).numpy()
        if not np.isfinite(self._pts).all():
            raise RenderInputError("knn_indices: points contain non-finite values")
        self._tree = cKDTree(self._pts) if self.n else None

    def query(self, rows: torch.Tensor | None = None) -> torch.Tensor:
        """Neighbours of points ``rows`` ([R] int64, None = all), sorted by distance with the
        point itself in column 0 (up to exact duplicates). Returns [R, k] int64."""
        if self.n == 0:
            return torch.zeros(0, self.k, dtype=torch.int64, device=self.device)
        r = np.arange(self.n, dtype=np.int64) if rows is None else rows.detach().cpu().numpy().astype(np.int64)
        if len(r) == 0:
            return torch.zeros(0, self.k, dtype=torch.int64, device=self.device)
        _, idx = self._tree.query(self._pts[r], k=self.k, workers=self.workers)
        idx = np.asarray(idx, dtype=np.int64).reshape(len(r), self.k)
        # Put each point itself in column 0 even when duplicates tie at distance 0.
        has_self = idx == r[:, None]
        first = np.where(has_self.any(1), has_self.argmax(1), self.k - 1)
        idx[np.arange(len(r)), first] = idx[:, 0]
        idx[:, 0] = r
        return torch.from_numpy(idx).to(self.device)


def knn_indices(points: torch.Tensor, k: int, *, workers: int = 2) -> torch.Tensor:
    """Indices of the k nearest neighbours of every point (itself first).

    points: [N, 3] (any device; detached). Returns [N, min(k, N)] int64 on points' device,
    sorted by distance, so column 0 is the point itself (up to exact duplicates).
    """
    return NeighbourIndex(points, k, workers=workers).query()


def neighbour_scale(points: torch.Tensor, nbr: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
    """Mean distance from each point to its neighbours (column 0, itself, excluded).

    points: [N, 3]; nbr: [N, k], or [R, k] the neighbours of points ``rows`` ([R] int64).
    Returns [N] (or [R]) (>= 1e-6; 1.0 where k == 1).
    """
    assert points.ndim == 2 and points.shape[1] == 3, points.shape
    assert nbr.ndim == 2 and nbr.shape[0] == (points.shape[0] if rows is None else rows.shape[0]), (nbr.shape, points.shape)
    if nbr.shape[1] < 2:
        return torch.ones(nbr.shape[0], dtype=points.dtype, device=points.device)
    p = points.detach()
    centre = p if rows is None else p[rows]
    d = (p[nbr[:, 1:]] - centre[:, None, :]).norm(dim=-1)  # [N, k-1]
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

    def forward(
        self, x: torch.Tensor, points: torch.Tensor, nbr: torch.Tensor, scale: torch.Tensor, rows: torch.Tensor | None = None
    ) -> torch.Tensor:
        """x: [N, D] tokens; points: [N, 3] world centres; nbr: [N, k] neighbour indices;
        scale: [N] neighbourhood scale (metres); rows: [R] int64 indices of the tokens to
        update, or None for all. Returns [N, D] without rows, else [R, D]: the updated
        tokens of those rows only (they read keys and values at ``nbr[rows]``, so x need
        only be correct there and at rows)."""
        n, d = x.shape
        assert d == self.dim, (x.shape, self.dim)
        assert points.shape == (n, 3) and nbr.shape[0] == n and scale.shape == (n,), (points.shape, nbr.shape, scale.shape)
        if rows is not None:
            assert rows.ndim == 1 and rows.dtype == torch.int64, (rows.shape, rows.dtype)
            nbr_q, points_q, scale_q, x_q = nbr[rows], points[rows], scale[rows], x[rows]
        else:
            nbr_q, points_q, scale_q, x_q = nbr, points, scale, x
        m, k = nbr_q.shape
        h = self.heads
        dh = d // h
        xn = self.norm1(x)
        weight, bias = self.qkv.weight.split([d, 2 * d]), self.qkv.bias.split([d, 2 * d])
        q = F.linear(xn if rows is None else xn[rows], weight[0], bias[0])  # [M, D]
        key, val = F.linear(xn, weight[1], bias[1]).chunk(2, dim=-1)  # [N, D] each
        rel = (points[nbr_q] - points_q[:, None, :]) / scale_q[:, None, None]  # [M, k, 3]
        rel = torch.cat([rel, rel.norm(dim=-1, keepdim=True)], dim=-1)  # [M, k, 4]
        pe = self.pos(rel)  # [M, k, D]
        kn = (key[nbr_q] + pe).view(m, k, h, dh)
        vn = (val[nbr_q] + pe).view(m, k, h, dh)
        logits = (q.view(m, 1, h, dh) * kn).sum(-1) / dh**0.5  # [M, k, H]
        w = torch.softmax(logits, dim=1)
        out = (w.unsqueeze(-1) * vn).sum(1).reshape(m, d)  # [M, D]
        x_q = x_q + self.proj(out)
        return x_q + self.mlp(self.norm2(x_q))
