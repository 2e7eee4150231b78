"""numba kernel for the depth stem's input on CPU (see :meth:`RGBDBackbone.normalise_inputs`).

One pass over the depth image instead of ~25 whole-image torch operations; it computes
what :func:`gs4.models.backbone.depth_points_normals` computes (the reference, compared in
``tests/models/test_predictor.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def depth_stem_input(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """depth [B, H, W] float32 metres (0 = missing); K [B, 3, 3] float32 (OpenCV).

    Returns [B, 6, H, W] float32: depth / 3 - 1 (0 where missing), validity, camera-frame
    height Y / 2 and the unit surface normal (xyz, facing the camera; 0 where the pixel or
    one of its four neighbours has no depth, so 0 on the image border).
    """
    B, H, W = depth.shape
    out = np.zeros((B, 6, H, W), dtype=np.float32)
    for bv in prange(B * H):
        b = bv // H
        v = bv % H
        fx, fy, cx, cy = K[b, 0, 0], K[b, 1, 1], K[b, 0, 2], K[b, 1, 2]
        for u in range(W):
            z = depth[b, v, u]
            if z <= 0:
                continue
            out[b, 0, v, u] = z / np.float32(3.0) - np.float32(1.0)
            out[b, 1, v, u] = 1.0
            out[b, 2, v, u] = (v - cy) / fy * z / np.float32(2.0)
            if v == 0 or u == 0 or v == H - 1 or u == W - 1:
                continue
            zl, zr, zu, zd = depth[b, v, u - 1], depth[b, v, u + 1], depth[b, v - 1, u], depth[b, v + 1, u]
            if zl <= 0 or zr <= 0 or zu <= 0 or zd <= 0:
                continue
            # central differences of the back-projected points along u and v
            du0 = (u + 1 - cx) / fx * zr - (u - 1 - cx) / fx * zl
            du1 = (v - cy) / fy * zr - (v - cy) / fy * zl
            du2 = zr - zl
            dv0 = (u - cx) / fx * zd - (u - cx) / fx * zu
            dv1 = (v + 1 - cy) / fy * zd - (v - 1 - cy) / fy * zu
            dv2 = zd - zu
            n0 = dv1 * du2 - dv2 * du1
            n1 = dv2 * du0 - dv0 * du2
            n2 = dv0 * du1 - dv1 * du0
            px, py = (u - cx) / fx * z, (v - cy) / fy * z
            if n0 * px + n1 * py + n2 * z > 0:
                n0, n1, n2 = -n0, -n1, -n2
            s = n0 * n0 + n1 * n1 + n2 * n2
            r = np.float32(1.0) / math.sqrt(max(s, np.float32(1e-24)))
            out[b, 3, v, u] = n0 * r
            out[b, 4, v, u] = n1 * r
            out[b, 5, v, u] = n2 * r
    return out
