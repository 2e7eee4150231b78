"""Local (windowed) self-attention over an image-space token grid.

Swin-style: tokens attend only within non-overlapping ``window x window`` windows; every
second layer shifts the windows by half a window so that information crosses window
borders. Grids not divisible by the window are padded and the padded keys masked out,
so any token grid (stage 2, 3 or 4 at any resolution) works with one set of weights.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def window_attention(x: torch.Tensor, qkv: nn.Linear, proj: nn.Linear, heads: int, window: int, shift: int,
                     valid: torch.Tensor | None = None) -> torch.Tensor:
    """Multi-head self-attention inside windows.

    x: [B, h, w, D] tokens; valid: [B, h, w] bool keys that may be attended (None = all).
    Returns [B, h, w, D].
    """
    B, h, w, D = x.shape
    assert D % heads == 0, (D, heads)
    if valid is None:
        valid = torch.ones(B, h, w, dtype=torch.bool, device=x.device)
    assert valid.shape == (B, h, w), (valid.shape, x.shape)
    # Shifted windows: pad the top-left by the shift (padded keys are masked), no wrap-around.
    ph = (-(h + shift)) % window
    pw = (-(w + shift)) % window
    x = F.pad(x, (0, 0, shift, pw, shift, ph))
    valid = F.pad(valid, (shift, pw, shift, ph), value=False)
    H, W = h + shift + ph, w + shift + pw
    nh, nw = H // window, W // window
    t = window * window
    xw = x.reshape(B, nh, window, nw, window, D).permute(0, 1, 3, 2, 4, 5).reshape(B * nh * nw, t, D)
    vw = valid.reshape(B, nh, window, nw, window).permute(0, 1, 3, 2, 4).reshape(B * nh * nw, t)
    q, k, v = qkv(xw).reshape(-1, t, 3, heads, D // heads).permute(2, 0, 3, 1, 4)
    # A window with no valid key attends to everything (its outputs are dropped anyway).
    keymask = vw | ~vw.any(dim=1, keepdim=True)
    out = F.scaled_dot_product_attention(q, k, v, attn_mask=keymask[:, None, None, :])
    out = proj(out.transpose(1, 2).reshape(-1, t, D))
    out = out.reshape(B, nh, nw, window, window, D).permute(0, 1, 3, 2, 4, 5).reshape(B, H, W, D)
    return out[:, shift : shift + h, shift : shift + w]


class WindowTransformerLayer(nn.Module):
    """Pre-norm transformer layer with windowed attention and an MLP."""

    def __init__(self, dim: int, heads: int, window: int, shift: bool, mlp_ratio: float = 2.0) -> None:
        super().__init__()
        self.heads = heads
        self.window = window
        self.shift = window // 2 if shift else 0
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """x: [B, h, w, D]; valid: [B, h, w] bool or None. Returns [B, h, w, D]."""
        shift = self.shift if min(x.shape[1], x.shape[2]) > self.window else 0
        x = x + window_attention(self.norm1(x), self.qkv, self.proj, self.heads, self.window, shift, valid)
        return x + self.mlp(self.norm2(x))


class LocalAttention2d(nn.Module):
    """A stack of windowed transformer layers, alternating plain and shifted windows."""

    def __init__(self, dim: int, layers: int, heads: int, window: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList([WindowTransformerLayer(dim, heads, window, shift=i % 2 == 1) for i in range(layers)])

    def forward(self, x: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
        """x: [B, h, w, D]; valid: [B, h, w] bool or None. Returns [B, h, w, D]."""
        assert x.ndim == 4, x.shape
        for layer in self.layers:
            x = layer(x, valid)
        return x
