"""Per-frame exposure: the colour response, per channel, from the map's colours to one frame's.

Real RGB-D cameras change exposure and white balance while they record (TUM RGB-D and
7-Scenes do, from frame to frame), so one surface is recorded brighter in one frame than
in the next. A map fitted to all of them at once averages those colours. GS4 keeps the
map's colours at one exposure (the first keyframe's) and gives each mapped frame an
exposure, per channel ``observed = gain * map colour + bias``: when the frame is mapped,
the previous keyframe's scaled by the gains between the two recordings where they see the
same surface (:func:`relative_exposure`), the frame's new Gaussians brought to the map's
exposure (:func:`to_map_colours`), and then gains and biases optimised with the Gaussians
in the few-iteration step, as MonoGS and Photo-SLAM do. A render for a frame goes through
its exposure (:func:`apply_exposure`); frames between two mapped frames take the
interpolation of theirs (:func:`exposure_at`).

An exposure is a float array [6]: gain r, g, b, then bias r, g, b (colours in [0, 1]).
"""

from __future__ import annotations

from bisect import bisect_left
from typing import Mapping

import numpy as np
import torch

from gs4.camera import backproject_depth, project_points

__all__ = ["IDENTITY", "GAIN_RANGE", "BIAS_RANGE", "check_exposure", "fit_exposure", "relative_exposure", "to_map_colours", "apply_exposure",
           "exposure_at"]

#: The exposure of a frame recorded as the map is: gain 1, bias 0.
IDENTITY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])
#: Gains and biases are clamped to these ranges (TUM RGB-D's auto-exposure and white balance
#: change a channel up to about twofold within a second; beyond this a fit saw other surfaces).
GAIN_RANGE = (1.0 / 3.0, 3.0)
BIAS_RANGE = (-0.5, 0.5)
#: Fewest points a fit takes gains from.
MIN_PIXELS = 200


def check_exposure(e: np.ndarray, name: str = "exposure") -> np.ndarray:
    """``e`` as a float64 array [6] with positive finite gains and finite biases, else ValueError naming ``name``."""
    a = np.asarray(e, dtype=np.float64)
    if a.shape != (6,) or not np.isfinite(a).all() or not (a[:3] > 0).all():
        raise ValueError(f"{name}: expected [6] finite values (gain r, g, b > 0, bias r, g, b), got {np.array2string(a, precision=4)}")
    return a


def fit_exposure(
    reference: np.ndarray,  # [M, 3] colours of M points at the reference exposure
    observed: np.ndarray,  # [M, 3] the same points' colours at the exposure sought
    prior: np.ndarray,  # [6] the exposure taken without enough data, and whose bias is kept
    min_pixels: int = MIN_PIXELS,
    solves: int = 4,
    max_pixels: int = 4000,
) -> np.ndarray:
    """The exposure [6] under which ``reference`` looks like ``observed``: per channel the gain
    that matches their sums (``sum(observed - bias) = gain * sum(reference)``), with the
    prior's bias; each of the ``solves`` after the first leaves out the points whose residual
    exceeds 2.5 robust standard deviations of the last one (specular highlights, points that
    are not on one surface after all).

    Exposure time and white balance scale a colour channel, so a gain per channel is what
    changes from frame to frame; the bias is left to the optimisation. A ratio of sums holds
    however blurred one of the two is (a least-squares slope does not: it shrinks towards 0
    as one side loses the other's detail). With fewer than ``min_pixels`` points, ``prior``;
    of more than ``max_pixels``, an evenly strided ``max_pixels`` (three numbers need no more).
    """
    prior = check_exposure(prior, "fit_exposure: prior")
    x = np.asarray(reference, dtype=np.float64)
    y = np.asarray(observed, dtype=np.float64)
    assert x.ndim == 2 and x.shape[1] == 3 and x.shape == y.shape, (x.shape, y.shape)
    if len(x) < min_pixels:
        return prior.copy()
    if len(x) > max_pixels:
        pick = np.linspace(0, len(x) - 1, max_pixels).astype(np.int64)
        x, y = x[pick], y[pick]
    out = prior.copy()
    for c in range(3):
        xc, yc = x[:, c], y[:, c] - prior[3 + c]
        keep = np.ones(len(x), dtype=bool)
        gain = prior[c]
        for _ in range(solves):
            sx = float(xc[keep].sum())
            if sx <= 1e-6:
                break
            gain = float(yc[keep].sum()) / sx
            res = gain * xc - yc
            r = res[keep]
            sigma = 1.4826 * float(np.median(np.abs(r - np.median(r)))) + 1e-4
            nxt = np.abs(res - np.median(r)) <= 2.5 * sigma
            if nxt.sum() < min_pixels:
                break
            keep = nxt
        out[c] = np.clip(gain, *GAIN_RANGE)
    return out


def relative_exposure(
    rgb: np.ndarray,  # [H, W, 3] the new frame's colours
    depth: np.ndarray,  # [H, W] its depth, metres (0 = missing)
    K: np.ndarray,  # [3, 3] both frames' intrinsics
    ref_rgb: np.ndarray,  # [H, W, 3] an earlier frame's colours
    ref_depth: np.ndarray,  # [H, W]
    T_ref_new: np.ndarray,  # [4, 4] the new camera in the earlier one's frame
    ref_exposure: np.ndarray,  # [6] the earlier frame's exposure
    stride: int = 0,
    depth_margin_m: float = 0.05,
    depth_margin_relative: float = 0.03,
    return_pixels: bool = False,
) -> np.ndarray | tuple[np.ndarray, int]:
    """The new frame's exposure [6] from an earlier frame's: every ``stride``-th pixel of the
    new frame with depth (0: the stride that leaves about 80 x 60) is moved into the earlier
    frame (its depth and the relative pose); where it lands on the same surface (the earlier
    depth there within ``depth_margin_m + depth_margin_relative * depth``), the two frames'
    colours give the gain per channel that changed between them (:func:`fit_exposure`),
    which scales the earlier exposure.

    Two recordings of one surface: unlike a comparison with the map, nothing that the map or
    the predictor make of the colours enters, so errors do not feed back into later frames.
    With too little overlap, the earlier exposure. ``return_pixels``: also the number of
    pixels the gains came from (0 when there were too few).
    """
    ref_exposure = check_exposure(ref_exposure, "relative_exposure: ref_exposure")
    h, w = depth.shape
    assert rgb.shape == (h, w, 3) and ref_rgb.shape == (h, w, 3) and ref_depth.shape == (h, w), (rgb.shape, ref_rgb.shape, ref_depth.shape)
    assert np.shape(K) == (3, 3) and np.shape(T_ref_new) == (4, 4), (np.shape(K), np.shape(T_ref_new))
    stride = stride if stride > 0 else max(1, w // 80)
    # The strided pixels (s u', s v') are the pixels (u', v') of K with fx, fy, cx, cy / s.
    z = torch.from_numpy(np.nan_to_num(np.asarray(depth)[::stride, ::stride].astype(np.float64)))
    K_s = torch.as_tensor(np.asarray(K, dtype=np.float64)).clone()
    K_s[:2] /= stride
    pts = backproject_depth(z, K_s, torch.as_tensor(np.asarray(T_ref_new, dtype=np.float64)))  # [h', w', 3] in the earlier camera
    v, u = np.nonzero(z.numpy() > 0)
    uv, zr = project_points(pts[torch.from_numpy(v), torch.from_numpy(u)], torch.as_tensor(np.asarray(K, dtype=np.float64)), torch.eye(4, dtype=torch.float64))
    uv, zr = uv.numpy(), zr.numpy()
    front = zr > 1e-3
    ui = np.where(front, np.rint(uv[:, 0]), -1).astype(np.int64)
    vi = np.where(front, np.rint(uv[:, 1]), -1).astype(np.int64)
    inside = front & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    ui, vi, zr = ui[inside], vi[inside], zr[inside]
    zs = np.nan_to_num(np.asarray(ref_depth)[vi, ui].astype(np.float64))
    same = (zs > 0) & (np.abs(zs - zr) <= depth_margin_m + depth_margin_relative * zr)
    new_c = np.asarray(rgb)[stride * v[inside][same], stride * u[inside][same]].astype(np.float64)
    ref_c = np.asarray(ref_rgb)[vi[same], ui[same]].astype(np.float64)
    unclipped = (new_c > 0.02).all(1) & (new_c < 0.98).all(1) & (ref_c > 0.02).all(1) & (ref_c < 0.98).all(1)
    n = int(unclipped.sum())
    gains = fit_exposure(ref_c[unclipped], new_c[unclipped], IDENTITY)[:3]
    out = ref_exposure.copy()
    out[:3] = np.clip(ref_exposure[:3] * gains, *GAIN_RANGE)
    out[3:] = ref_exposure[3:] * gains
    if return_pixels:
        return out, (n if n >= MIN_PIXELS else 0)
    return out


def to_map_colours(colors: torch.Tensor, e: np.ndarray) -> torch.Tensor:
    """Colours [..., 3] a frame of exposure ``e`` [6] recorded, at the map's exposure: (c - bias) / gain, clamped to [0, 1]."""
    assert colors.shape[-1] == 3, colors.shape
    e_t = torch.as_tensor(check_exposure(e), dtype=colors.dtype, device=colors.device)
    return ((colors - e_t[3:]) / e_t[:3]).clamp(0.0, 1.0)


def apply_exposure(rgb: torch.Tensor, alpha: torch.Tensor, exposure: torch.Tensor) -> torch.Tensor:
    """A render through per-view exposures: ``gain * rgb + bias * alpha`` (a render composites
    alpha-weighted colours, so an empty pixel stays black).

    rgb [V, H, W, 3]; alpha [V, H, W, 1]; exposure [V, 6]. Differentiable in all three.
    """
    assert rgb.ndim == 4 and rgb.shape[-1] == 3 and alpha.shape == rgb.shape[:-1] + (1,) and exposure.shape == (rgb.shape[0], 6), (
        rgb.shape, alpha.shape, exposure.shape)
    e = exposure.to(rgb.dtype)[:, None, None, :]
    return e[..., :3] * rgb + e[..., 3:] * alpha


def exposure_at(exposures: Mapping[int, np.ndarray], index: int) -> np.ndarray:
    """The exposure [6] of frame ``index``: its own when it has one, the linear interpolation
    (by frame index) of the nearest frames before and after it that have one, the nearest
    one's at either end, and :data:`IDENTITY` when none has."""
    if index in exposures:
        return np.asarray(exposures[index], dtype=np.float64)
    if not exposures:
        return IDENTITY.copy()
    keys = sorted(exposures)
    k = bisect_left(keys, index)
    if k == 0:
        return np.asarray(exposures[keys[0]], dtype=np.float64)
    if k == len(keys):
        return np.asarray(exposures[keys[-1]], dtype=np.float64)
    a, b = keys[k - 1], keys[k]
    t = (index - a) / float(b - a)
    return (1.0 - t) * np.asarray(exposures[a], dtype=np.float64) + t * np.asarray(exposures[b], dtype=np.float64)
