"""Colour registered onto depth for sensors whose two streams come unregistered.

A Kinect-style sensor films colour and depth with two cameras a few centimetres apart and
of different focal lengths. Datasets that publish the raw streams (7-Scenes, and with it
the 3DMatch / tsdf-fusion layout) give one set of intrinsics, the depth camera's, and leave
colour as the colour camera saw it: a pixel of the depth image and the same pixel of the
colour image see different points (on 7-Scenes, colour edges lie about 10 % closer to the
image centre and several pixels to the side of the depth edges). Every step that reads
both (the hybrid odometry, the predicted Gaussians' colours, the rendering loss) then
pairs a surface's depth with a neighbour's colour.

:func:`estimate_colour_alignment` finds the warp ``q = s (p - c) + c + t`` (a scale ``s``
about the image centre ``c`` and a shift ``t``, native pixels) that takes a depth pixel
``p`` to the colour pixel ``q`` seeing the same point, from a few frames: the one under
which the depth image's occlusion edges land on the strongest colour gradients. One global
warp is the part of the two cameras' geometry that does not depend on depth (the
intrinsics); the parallax of the baseline varies with depth and is left, at its
typical-depth value, in the shift. :class:`ColourAlignment` resamples colour onto the depth
grid with it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["ColourAlignment", "estimate_colour_alignment"]

#: Scales and shifts searched (native pixels of a 640-wide image; scaled with the width).
SCALE_RANGE = (0.80, 1.10)
MAX_SHIFT_640 = 24
#: The warp is used only when it raises the edge score by at least this fraction over the
#: identity: registered streams score within a few per cent of their best at the identity.
MIN_GAIN = 0.2
#: A depth edge: neighbouring depths differ by more than this fraction of the depth.
DEPTH_EDGE_REL = 0.05


@dataclass(frozen=True)
class ColourAlignment:
    """The warp from depth pixels to colour pixels, ``q = scale (p - c) + c + shift``
    (c the centre of the ``size`` (W, H) image, pixel centres at integers), and the edge
    scores it was chosen on (``score`` under the warp, ``identity_score`` without it)."""

    scale: float = 1.0
    shift: tuple[float, float] = (0.0, 0.0)
    size: tuple[int, int] = (0, 0)
    score: float = 0.0
    identity_score: float = 0.0

    @property
    def is_identity(self) -> bool:
        return self.scale == 1.0 and self.shift == (0.0, 0.0)

    def matrix(self) -> np.ndarray:
        """[2, 3] the affine map from depth pixel to colour pixel."""
        w, h = self.size
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
        s = self.scale
        return np.array([[s, 0.0, (1.0 - s) * cx + self.shift[0]], [0.0, s, (1.0 - s) * cy + self.shift[1]]])

    def warp(self, rgb: np.ndarray) -> np.ndarray:
        """Colour [H, W, 3] float in [0, 1] resampled onto the depth grid (bilinear; pixels
        mapped outside the colour image take its nearest border)."""
        if self.is_identity:
            return rgb
        h, w = rgb.shape[:2]
        assert (w, h) == tuple(self.size), (rgb.shape, self.size)
        out = cv2.warpAffine(np.ascontiguousarray(rgb, dtype=np.float32), self.matrix(), (w, h),
                             flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        return np.clip(out, 0.0, 1.0).astype(np.float32)

    def describe(self) -> str:
        if self.is_identity and self.identity_score == 0.0:
            return "none (too few depth edges to estimate it)"
        if self.is_identity:
            return f"none (edge score {self.identity_score:.3f}; the best warp did not raise it by {100 * MIN_GAIN:.0f} %)"
        return (f"colour warped onto depth: scale {self.scale:.3f}, shift {self.shift[0]:+.1f} {self.shift[1]:+.1f} px "
                f"(edge score {self.identity_score:.3f} -> {self.score:.3f})")


def _gradient(rgb: np.ndarray) -> np.ndarray:
    """Colour gradient magnitude [H, W] float32, smoothed so that a near miss still scores."""
    gray = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.float32), cv2.COLOR_RGB2GRAY)
    g = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1))
    g = cv2.GaussianBlur(g, (0, 0), 1.5)
    return g / max(float(g.mean()), 1e-6)


def _depth_edges(depth: np.ndarray) -> np.ndarray:
    """[H, W] float32 1 on the near side of occlusion edges (depth jumps of more than
    DEPTH_EDGE_REL), 0 elsewhere and wherever depth is missing nearby."""
    d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    valid = d > 0
    near = np.zeros_like(valid)
    for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
        nb = np.roll(d, (dy, dx), axis=(0, 1))
        near |= valid & (nb > 0) & (nb - d > DEPTH_EDGE_REL * d)
    solid = cv2.erode(valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    edges = near & solid
    edges[:8], edges[-8:], edges[:, :8], edges[:, -8:] = False, False, False, False
    return edges.astype(np.float32)


def _scores(grads: list[np.ndarray], edges: list[np.ndarray], scale: float, centre: tuple[int, int], radius: int) -> np.ndarray:
    """Mean colour gradient on the depth edges at ``scale`` for every shift within ``radius``
    of ``centre`` (x, y): [2 radius + 1, 2 radius + 1] (row: y, column: x). A shift t' here
    moves the colour grid scaled by ``scale``: the warp's shift is ``scale * t'``."""
    ox, oy = centre
    pad = radius + max(abs(ox), abs(oy))
    total = np.zeros((2 * radius + 1, 2 * radius + 1), np.float64)
    for g, e in zip(grads, edges):
        h, w = g.shape
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
        M = np.array([[scale, 0.0, (1.0 - scale) * cx], [0.0, scale, (1.0 - scale) * cy]])
        gs = cv2.warpAffine(g, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        padded = cv2.copyMakeBorder(gs, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0.0)
        window = padded[pad + oy - radius : pad + oy + radius + h, pad + ox - radius : pad + ox + radius + w]
        total += cv2.matchTemplate(window, e, cv2.TM_CCORR).astype(np.float64) / max(float(e.sum()), 1.0)
    return total / max(len(grads), 1)


def _best(grads: list[np.ndarray], edges: list[np.ndarray], scale: float, centre: tuple[int, int], radius: int) -> tuple[float, int, int]:
    """(score, x, y) of the best shift t' within ``radius`` of ``centre`` at ``scale``."""
    sc = _scores(grads, edges, scale, centre, radius)
    y, x = np.unravel_index(int(np.argmax(sc)), sc.shape)
    return float(sc[y, x]), centre[0] + int(x) - radius, centre[1] + int(y) - radius


def estimate_colour_alignment(frames: list[tuple[np.ndarray, np.ndarray]]) -> ColourAlignment:
    """The colour-onto-depth warp of a sensor from a few of its frames: (colour [H, W, 3]
    float in [0, 1], depth [H, W] metres, 0 = missing) pairs of one size.

    Searched over scales SCALE_RANGE (steps of 0.01, then 0.0025) and shifts up to
    MAX_SHIFT_640 pixels of a 640-wide image (whole pixels); the identity is returned unless the
    best warp raises the mean colour gradient on the depth edges by MIN_GAIN or more, or when the
    frames hold fewer than 200 edge pixels in all."""
    assert frames, "no frames"
    h, w = frames[0][1].shape
    for rgb, depth in frames:
        assert rgb.shape == (h, w, 3) and depth.shape == (h, w), (rgb.shape, depth.shape, (h, w))
    grads = [_gradient(rgb) for rgb, _ in frames]
    edges = [_depth_edges(depth) for _, depth in frames]
    if sum(float(e.sum()) for e in edges) < 200:
        return ColourAlignment(size=(w, h))
    identity = float(_scores(grads, edges, 1.0, (0, 0), 0)[0, 0])
    # Coarse: every scale step at (at most) 320 pixels wide; fine: around its best at full size.
    f = 1
    while w // f > 320:
        f *= 2
    small_g = [cv2.resize(g, (w // f, h // f), interpolation=cv2.INTER_AREA) for g in grads]
    small_e = [(cv2.resize(e, (w // f, h // f), interpolation=cv2.INTER_AREA) > 0.2).astype(np.float32) for e in edges]
    radius = max(2, int(round(MAX_SHIFT_640 * w / 640 / f)))
    coarse = [(_best(small_g, small_e, float(sc), (0, 0), radius), float(sc)) for sc in np.arange(SCALE_RANGE[0], SCALE_RANGE[1] + 1e-9, 0.01)]
    (_, x0, y0), s0 = max(coarse, key=lambda c: c[0][0])
    fine = [(_best(grads, edges, float(sc), (x0 * f, y0 * f), f + 1), float(sc)) for sc in np.arange(s0 - 0.0075, s0 + 0.0076, 0.0025)]
    (score, x, y), scale = max(fine, key=lambda c: c[0][0])
    if score < (1.0 + MIN_GAIN) * identity:
        return ColourAlignment(size=(w, h), score=identity, identity_score=identity)
    return ColourAlignment(round(scale, 4), (round(scale * x, 2), round(scale * y, 2)), (w, h), score, identity)
