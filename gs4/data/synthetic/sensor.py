"""Camera and depth-sensor models: what turns clean renders into RGB-D video.

Colour (each switchable): auto-exposure that adapts partially and drifts, vignetting and a
white-balance error (``exposure``), shot + read noise (``rgb_noise``), motion blur from the
camera motion during the exposure (``blur``), JPEG artefacts (``jpeg``). Tone mapping and
the sRGB-like gamma always apply.

Depth (``depth_noise``), a Kinect-v1-like structured-light model: range limits, disparity
quantisation (1/8 px sub-pixel steps, so the step grows with depth squared), disparity
noise (also growing with depth squared), lateral jitter of the pattern, missing depth at
grazing angles, at object edges (plus a few flying pixels), on dark / shiny and
transparent surfaces, in the projector's shadow (IR shadow, projector 7.5 cm to the
right of the camera), and small random holes.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from scipy import ndimage
from scipy.special import ndtr, ndtri

#: Kinect v1: focal length (px at 640 wide) x baseline (m) in disparity = FB / z.
KINECT_FOCAL_BASELINE = 580.0 * 0.075
KINECT_BASELINE = 0.075


@dataclass(frozen=True)
class CameraModel:
    """Per-scene colour camera settings (drawn from the seed)."""

    key: float  # target mid-grey of the auto-exposure
    adaptation: float  # 1 = full auto-exposure, lower = scene brightness shows through
    drift_ev: float  # std of the slow exposure drift, in stops
    vignette: float
    wb: tuple[float, float, float]
    shot: float  # shot-noise variance per unit signal
    read: float  # read-noise std
    jpeg_quality: int
    shutter: float  # exposure time as a fraction of the frame interval

    @staticmethod
    def draw(rng: np.random.Generator) -> "CameraModel":
        return CameraModel(
            key=float(rng.uniform(0.14, 0.22)),
            adaptation=float(rng.uniform(0.6, 0.9)),
            drift_ev=float(rng.uniform(0.1, 0.3)),
            vignette=float(rng.uniform(0.1, 0.35)),
            wb=tuple(float(x) for x in np.clip(1.0 + rng.normal(0, 0.04, 3), 0.9, 1.1)),
            shot=float(rng.uniform(0.001, 0.006)),
            read=float(rng.uniform(0.002, 0.006)),
            jpeg_quality=int(rng.integers(70, 95)),
            shutter=float(rng.uniform(0.15, 0.5)),
        )


@dataclass(frozen=True)
class DepthModel:
    """Per-scene depth-sensor settings (drawn from the seed)."""

    z_min: float
    z_max: float
    sigma_disp: float  # disparity noise std in px (at 640 wide)
    sigma_lateral: float  # pattern jitter std in px (at 640 wide)
    grazing_deg: float  # depth starts to go missing beyond this angle of incidence
    edge_drop: float  # probability that a pixel on a depth edge is missing
    dark_level: float  # linear albedo below which the IR return gets weak
    hole_rate: float  # area fraction of small random holes

    @staticmethod
    def draw(rng: np.random.Generator) -> "DepthModel":
        return DepthModel(
            z_min=float(rng.uniform(0.4, 0.5)),
            z_max=float(rng.uniform(4.0, 6.0)),
            sigma_disp=float(rng.uniform(0.08, 0.2)),
            sigma_lateral=float(rng.uniform(0.3, 0.7)),
            grazing_deg=float(rng.uniform(62.0, 75.0)),
            edge_drop=float(rng.uniform(0.6, 0.9)),
            dark_level=float(rng.uniform(0.01, 0.03)),
            hole_rate=float(rng.uniform(0.003, 0.012)),
        )


@lru_cache(maxsize=8)
def _radius2(h: int, w: int) -> np.ndarray:
    """[H, W] float32 squared distance from the image centre, 1 at the corners."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return (((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)).astype(np.float32)


@lru_cache(maxsize=8)
def _grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    return v, u


def tone_map(x: np.ndarray) -> np.ndarray:
    """Linear exposure-scaled radiance -> display values in [0, 1] (soft shoulder, gamma 2.2)."""
    y = x * (1.0 + x * np.float32(1 / 6.25)) / (1.0 + x)
    return np.clip(y, 0.0, 1.0) ** np.float32(1.0 / 2.2)


def exposure_gain(radiance: np.ndarray, cam: CameraModel, drift: float, auto: bool) -> float:
    """Gain that maps radiance [H, W, 3] to the camera's target brightness."""
    lum = radiance @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    key = float(np.exp(np.mean(np.log(lum + 1e-4))))
    full = cam.key / max(key, 1e-4)
    if not auto:
        return 0.18 / max(key, 1e-4)
    return float(full**cam.adaptation * (cam.key / 0.18) ** (1 - cam.adaptation) * 2.0 ** (cam.drift_ev * drift))


def motion_blur(img: np.ndarray, flow: np.ndarray, taps: int | None = None) -> np.ndarray:
    """Average img [H, W, C] along per-pixel flow [H, W, 2] (the motion during the exposure).

    taps defaults to about one sample per pixel of the longest (90th percentile) streak, 2..5;
    streaks under half a pixel leave the image as it is.
    """
    if taps is None:
        streak = float(np.percentile(np.abs(flow).max(axis=2), 90))
        if streak < 0.5:
            return img
        taps = int(np.clip(np.ceil(streak) + 1, 2, 5))
    h, w = img.shape[:2]
    v, u = _grid(h, w)
    acc = np.zeros_like(img)
    for k in np.linspace(-0.5, 0.5, taps).tolist():
        mx = (u - k * flow[..., 0]).astype(np.float32)
        my = (v - k * flow[..., 1]).astype(np.float32)
        acc += cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return acc / taps


def finish_rgb(radiance: np.ndarray, cam: CameraModel, rng: np.random.Generator, *, drift: float, exposure: bool, noise: bool, jpeg: bool, flow: np.ndarray | None) -> np.ndarray:
    """Linear radiance [H, W, 3] -> the camera's 8-bit-like RGB [H, W, 3] float32 in [0, 1]."""
    h, w = radiance.shape[:2]
    x = (radiance * np.float32(exposure_gain(radiance, cam, drift, exposure))).astype(np.float32)
    if exposure:
        x *= (1.0 - np.float32(cam.vignette) * _radius2(h, w))[..., None] * np.asarray(cam.wb, dtype=np.float32)
    if flow is not None:
        x = motion_blur(x, flow)
    if noise:
        sigma = np.sqrt(np.float32(cam.shot) * np.maximum(x, 0.0) + np.float32(cam.read**2))
        x += sigma * rng.standard_normal(x.shape, dtype=np.float32)
    out = tone_map(np.maximum(x, 0.0)).astype(np.float32)
    if jpeg:
        bgr = (out[..., ::-1] * 255.0 + 0.5).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, cam.jpeg_quality])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32) / 255.0
    return np.ascontiguousarray(out, dtype=np.float32)


def kinect_depth(
    depth: np.ndarray,
    cos: np.ndarray,
    albedo_lum: np.ndarray,
    ir_dark: np.ndarray,
    glass: np.ndarray,
    ir_shadow: np.ndarray,
    model: DepthModel,
    rng: np.random.Generator,
) -> np.ndarray:
    """Clean z-depth [H, W] (0 = none) -> Kinect-like depth [H, W] float32 (0 = missing).

    cos [H, W]: |cos| of the angle of incidence; albedo_lum [H, W]: linear albedo
    luminance; ir_dark [H, W]: the material's extra miss probability; glass [H, W] bool;
    ir_shadow [H, W] bool: the projector does not see the point.
    """
    h, w = depth.shape
    s = w / 640.0
    z = depth.astype(np.float64)
    valid = z > 0
    # lateral jitter of the projected pattern: sample the depth a fraction of a pixel off
    jit = np.rint(rng.standard_normal((2, h, w), dtype=np.float32) * np.float32(model.sigma_lateral * s)).astype(np.int64)
    vv, uu = _grid(h, w)
    z = z[np.clip(vv.astype(np.int64) + jit[0], 0, h - 1), np.clip(uu.astype(np.int64) + jit[1], 0, w - 1)]
    valid = z > 0
    # disparity noise (white + a coarse correlated part) and 1/8 px quantisation
    fb = KINECT_FOCAL_BASELINE
    disp = np.where(valid, fb / np.maximum(z, 1e-6), 0.0)
    coarse = cv2.resize(rng.standard_normal((max(2, h // 12), max(2, w // 12))).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    disp = disp + model.sigma_disp * (0.8 * rng.standard_normal((h, w), dtype=np.float32) + 0.6 * coarse)
    disp = np.round(disp * 8.0) / 8.0
    zn = np.where(valid & (disp > 0), fb / np.maximum(disp, 1e-6), 0.0)
    keep = valid & (zn >= model.z_min) & (zn <= model.z_max)
    # grazing angles
    c0 = np.cos(np.deg2rad(model.grazing_deg))
    c1 = np.cos(np.deg2rad(min(model.grazing_deg + 10.0, 89.0)))
    p_graze = np.clip((c0 - cos) / max(c0 - c1, 1e-6), 0.0, 1.0)
    keep &= rng.random((h, w), dtype=np.float32) >= p_graze
    # depth edges: missing (mostly) or a mixed "flying" value
    zc = depth.astype(np.float64)
    edge = np.zeros((h, w), dtype=bool)
    for ax in (0, 1):
        dz = np.abs(np.diff(zc, axis=ax))
        thr = 0.03 + 0.04 * np.minimum(zc.take(range(zc.shape[ax] - 1), axis=ax), zc.take(range(1, zc.shape[ax]), axis=ax))
        e = dz > thr
        if ax == 0:
            edge[:-1] |= e
            edge[1:] |= e
        else:
            edge[:, :-1] |= e
            edge[:, 1:] |= e
    if s > 0.75:
        edge = ndimage.binary_dilation(edge, iterations=1) & (rng.random((h, w), dtype=np.float32) < 0.6) | edge
    r = rng.random((h, w), dtype=np.float32)
    keep &= ~(edge & (r < model.edge_drop))
    flying = edge & (r >= model.edge_drop) & (r < model.edge_drop + 0.15)
    if flying.any():
        blurred = cv2.blur(np.where(keep, zn, 0.0).astype(np.float32), (3, 3))
        wsum = cv2.blur(keep.astype(np.float32), (3, 3))
        zn = np.where(flying & (wsum > 0), blurred / np.maximum(wsum, 1e-6), zn)
    # weak IR returns on dark / shiny surfaces, in patches (a smooth uniform random field)
    patchy = cv2.resize(rng.standard_normal((max(2, h // 8), max(2, w // 8))).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    patchy = ndtr(patchy / max(float(patchy.std()), 1e-6))
    p_dark = np.clip((model.dark_level - albedo_lum) / model.dark_level, 0.0, 1.0) * 0.3 + ir_dark * np.clip(1.2 - cos, 0.0, 1.0)
    keep &= patchy >= p_dark
    keep &= ~(glass & (rng.random((h, w), dtype=np.float32) < 0.95))
    keep &= ~ir_shadow
    # small random holes: blobs of a smooth random field above a threshold
    coarse_h, coarse_w = max(2, h // 5), max(2, w // 5)
    blob = cv2.resize(rng.standard_normal((coarse_h, coarse_w)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    blob /= max(float(blob.std()), 1e-6)
    keep &= blob < ndtri(1.0 - model.hole_rate)
    return np.where(keep, zn, 0.0).astype(np.float32)
