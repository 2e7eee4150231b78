"""CPU backend: torch projection + numba tile rasteriser with a hand-written backward."""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import torch

from gs4.render import _kernels
from gs4.render.projection import project_gaussians

TILE_SIZE = 16


@dataclass
class RasterStats:
    """What one forward pass did: visible (view, Gaussian) entries, tile pairs binned,
    and pixel-Gaussian pairs that contributed (alpha >= 1/255, before termination)."""

    n_visible: int
    n_tile_pairs: int
    n_contributing: int


def _set_threads() -> int:
    n = max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))
    numba.set_num_threads(n)
    return n


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


class _Binning:
    """Per-call tile lists shared by the forward and backward kernels."""

    def __init__(self, means2d, conics, depths, opacities, valid, n_gauss, width, height):
        n_views = depths.shape[0]
        self.tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
        self.tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
        g = n_views * n_gauss
        self.bounds = np.empty((g, 4), np.int64)
        self.radii2 = np.empty(g, np.float64)
        _kernels.pixel_bounds(
            means2d.reshape(g, 2), conics.reshape(g, 3), opacities, valid.reshape(g),
            n_gauss, width, height, self.bounds, self.radii2,
        )
        sort_key = np.where(valid, depths, np.inf)
        order = np.argsort(sort_key, axis=1, kind="stable").astype(np.int64)
        self.tile_start, self.pair_gauss = _kernels.bin_tiles(
            order, self.bounds, n_gauss, TILE_SIZE, self.tiles_x, self.tiles_y
        )


class RasterizeProjected(torch.autograd.Function):
    """Composite projected Gaussians; differentiable w.r.t. means2d, conics, depths,
    opacities and colors."""

    @staticmethod
    def forward(ctx, means2d, conics, depths, opacities, colors, valid, width, height, stats):
        # means2d [V, N, 2], conics [V, N, 3], depths [V, N], opacities [N], colors [N, D], valid [V, N]
        _set_threads()
        n_views, n_gauss = depths.shape
        d = colors.shape[1]
        m2 = _np(means2d)
        cn = _np(conics)
        dp = _np(depths)
        op = _np(opacities)
        col = _np(colors)
        dtype = col.dtype
        vd = _np(valid)
        binning = _Binning(m2, cn, dp, op, vd, n_gauss, width, height)
        g = n_views * n_gauss
        out_colors = np.empty((n_views, height, width, d), dtype)
        out_depths = np.empty((n_views, height, width), dtype)
        out_T = np.empty((n_views, height, width), np.float64)
        out_last = np.empty((n_views, height, width), np.int64)
        tile_pairs = np.zeros(binning.tile_start.shape[0] - 1, np.int64)
        _kernels.rasterize_forward(
            binning.tile_start, binning.pair_gauss, binning.bounds, binning.radii2,
            m2.reshape(g, 2), cn.reshape(g, 3), dp.reshape(g), op, col,
            n_gauss, width, height, TILE_SIZE, binning.tiles_x, binning.tiles_y,
            out_colors, out_depths, out_T, out_last, tile_pairs,
        )
        if stats is not None:
            stats.append(
                RasterStats(
                    n_visible=int((binning.bounds[:, 1] >= binning.bounds[:, 0]).sum()),
                    n_tile_pairs=int(binning.pair_gauss.shape[0]),
                    n_contributing=int(tile_pairs.sum()),
                )
            )
        ctx.save_for_backward(means2d, conics, depths, opacities, colors)
        ctx.binning = binning
        ctx.out_T = out_T
        ctx.out_last = out_last
        ctx.size = (width, height)
        alphas = torch.from_numpy((1.0 - out_T).astype(dtype))
        return torch.from_numpy(out_colors), alphas.unsqueeze(-1), torch.from_numpy(out_depths).unsqueeze(-1)

    @staticmethod
    def backward(ctx, v_colors, v_alphas, v_depths):
        # v_colors [V, H, W, D], v_alphas [V, H, W, 1], v_depths [V, H, W, 1]
        means2d, conics, depths, opacities, colors = ctx.saved_tensors
        width, height = ctx.size
        n_views, n_gauss = depths.shape
        d = colors.shape[1]
        g = n_views * n_gauss
        n_threads = _set_threads()
        dtype = _np(colors).dtype

        def upstream(t, shape):
            if t is None:
                return np.zeros(shape, dtype)
            return _np(t).reshape(shape)

        vc = upstream(v_colors, (n_views, height, width, d))
        va = upstream(v_alphas, (n_views, height, width))
        vdp = upstream(v_depths, (n_views, height, width))
        grad_g = np.zeros((n_threads, g, _kernels.N_GRAD_G), np.float64)
        grad_n = np.zeros((n_threads, n_gauss, 1 + d), np.float64)
        b = ctx.binning
        _kernels.rasterize_backward(
            b.tile_start, b.pair_gauss, b.bounds, b.radii2,
            _np(means2d).reshape(g, 2), _np(conics).reshape(g, 3), _np(depths).reshape(g),
            _np(opacities), _np(colors),
            n_gauss, width, height, TILE_SIZE, b.tiles_x, b.tiles_y,
            ctx.out_T, ctx.out_last, vc, va, vdp, grad_g, grad_n,
        )
        gg = torch.from_numpy(grad_g.sum(0).astype(dtype)).reshape(n_views, n_gauss, _kernels.N_GRAD_G)
        gn = torch.from_numpy(grad_n.sum(0).astype(dtype))
        return gg[..., 0:2], gg[..., 2:5], gg[..., 5], gn[:, 0], gn[:, 1:], None, None, None, None


def rasterize_cpu(
    means: torch.Tensor,  # [N, 3]
    quats: torch.Tensor,  # [N, 4]
    scales: torch.Tensor,  # [N, 3]
    opacities: torch.Tensor,  # [N]
    colors: torch.Tensor,  # [N, D]
    viewmats: torch.Tensor,  # [V, 4, 4]
    Ks: torch.Tensor,  # [V, 3, 3]
    width: int,
    height: int,
    near_plane: float,
    far_plane: float,
    stats: list | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """CPU rasterisation of checked inputs (see :func:`gs4.render.rasterize`).

    Tensors on another device are rendered on the CPU and the results moved back.
    ``stats``, when a list, receives one :class:`RasterStats`.
    Returns colors [V, H, W, D], alphas [V, H, W, 1], depths [V, H, W, 1].
    """
    device = means.device
    cpu = torch.device("cpu")
    args = [t.to(cpu) for t in (means, quats, scales, opacities, colors, viewmats, Ks)]
    means_c, quats_c, scales_c, opac_c, colors_c, viewmats_c, Ks_c = args
    means2d, conics, depths, valid = project_gaussians(
        means_c, quats_c, scales_c, viewmats_c, Ks_c, width, height, near_plane, far_plane
    )
    out = RasterizeProjected.apply(means2d, conics, depths, opac_c, colors_c, valid, width, height, stats)
    return tuple(o.to(device) for o in out)
