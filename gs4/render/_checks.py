"""Argument checks of the rasteriser's entry point (RenderInputError naming the argument)."""

from __future__ import annotations

import math

import torch

from gs4.errors import RenderInputError

FLOAT_DTYPES = (torch.float32, torch.float64)


def _shape(t: torch.Tensor) -> str:
    return "[" + ", ".join(str(s) for s in t.shape) + "]"


def check_inputs(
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
) -> None:
    """Raise RenderInputError for any argument of the wrong type, shape, dtype, device or value."""
    named = {
        "means": means, "quats": quats, "scales": scales, "opacities": opacities,
        "colors": colors, "viewmats": viewmats, "Ks": Ks,
    }
    for name, t in named.items():
        if not isinstance(t, torch.Tensor):
            raise RenderInputError(f"rasterize: {name} must be a torch.Tensor, got {type(t).__name__}")
    if means.ndim != 2 or means.shape[1] != 3:
        raise RenderInputError(f"rasterize: means must be [N, 3], got {_shape(means)}")
    n = means.shape[0]
    expected = {"quats": (n, 4), "scales": (n, 3), "opacities": (n,)}
    for name, shape in expected.items():
        if tuple(named[name].shape) != shape:
            want = "[" + ", ".join("N" if i == 0 else str(s) for i, s in enumerate(shape)) + "]"
            raise RenderInputError(
                f"rasterize: {name} must be {want} with N = {n} (from means), got {_shape(named[name])}"
            )
    if colors.ndim != 2 or colors.shape[0] != n or colors.shape[1] < 1:
        raise RenderInputError(
            f"rasterize: colors must be [N, D] with N = {n} (from means) and D >= 1, got {_shape(colors)}"
        )
    if viewmats.ndim != 3 or viewmats.shape[1:] != (4, 4):
        raise RenderInputError(f"rasterize: viewmats must be [V, 4, 4], got {_shape(viewmats)}")
    if Ks.ndim != 3 or Ks.shape[1:] != (3, 3):
        raise RenderInputError(f"rasterize: Ks must be [V, 3, 3], got {_shape(Ks)}")
    if viewmats.shape[0] != Ks.shape[0]:
        raise RenderInputError(
            f"rasterize: viewmats {_shape(viewmats)} and Ks {_shape(Ks)} disagree on the number of views V"
        )
    if viewmats.shape[0] < 1:
        raise RenderInputError(f"rasterize: viewmats must hold at least one view, got {_shape(viewmats)}")
    dtype = means.dtype
    if dtype not in FLOAT_DTYPES:
        raise RenderInputError(f"rasterize: means must be float32 or float64, got {dtype}")
    device = means.device
    for name, t in named.items():
        if t.dtype != dtype:
            raise RenderInputError(f"rasterize: {name} has dtype {t.dtype}, expected {dtype} (the dtype of means)")
        if t.device != device:
            raise RenderInputError(f"rasterize: {name} is on {t.device}, expected {device} (the device of means)")
    ranges = {}
    for name, t in named.items():
        if not t.numel():
            continue
        # min and max propagate NaN and show +-inf: one cheap pass instead of isfinite().all()
        lo, hi = (float(x) for x in torch.aminmax(t.detach()))
        if not (math.isfinite(lo) and math.isfinite(hi)):
            bad = int((~torch.isfinite(t)).sum())
            raise RenderInputError(f"rasterize: {name} {_shape(t)} holds {bad} non-finite values")
        ranges[name] = (lo, hi)
    if n and (ranges["opacities"][0] < 0 or ranges["opacities"][1] > 1):
        lo, hi = ranges["opacities"]
        raise RenderInputError(f"rasterize: opacities must lie in [0, 1], got min {lo:.4g} max {hi:.4g}")
    if n and ranges["scales"][0] < 0:
        raise RenderInputError(f"rasterize: scales must be >= 0 (activated), got min {ranges['scales'][0]:.4g}")
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise RenderInputError(f"rasterize: {name} must be a positive int, got {value!r}")
    if not (0.0 < float(near_plane) < float(far_plane)):
        raise RenderInputError(
            f"rasterize: need 0 < near_plane < far_plane, got near_plane={near_plane!r} far_plane={far_plane!r}"
        )
