"""Numba EWA projection (forward and hand-written backward), the same maths as
:func:`gs4.render.projection.project_gaussians` (which the tests hold it to).

means [N, 3], quats [N, 4] (wxyz, any norm), scales [N, 3], viewmats [V, 4, 4],
Ks [V, 3, 3]. Outputs per (view, Gaussian) g = v * N + n: means2d [G, 2], conics [G, 3],
depths [G], valid [G]. Arithmetic is float64 inside; arrays keep the caller's dtype.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import njit, prange

_FASTMATH = {"nsz", "arcp", "contract", "afn", "reassoc"}


@njit(inline="always")
def _unit_quat(quats, n):
    w = np.float64(quats[n, 0])
    x = np.float64(quats[n, 1])
    y = np.float64(quats[n, 2])
    z = np.float64(quats[n, 3])
    norm = max(math.sqrt(w * w + x * x + y * y + z * z), 1e-12)
    return w / norm, x / norm, y / norm, z / norm, norm


@njit(inline="always")
def _scaled_rotation(w, x, y, z, s0, s1, s2, m):
    """m [3, 3] = R(q) diag(s)."""
    m[0, 0] = (1.0 - 2.0 * (y * y + z * z)) * s0
    m[0, 1] = 2.0 * (x * y - w * z) * s1
    m[0, 2] = 2.0 * (x * z + w * y) * s2
    m[1, 0] = 2.0 * (x * y + w * z) * s0
    m[1, 1] = (1.0 - 2.0 * (x * x + z * z)) * s1
    m[1, 2] = 2.0 * (y * z - w * x) * s2
    m[2, 0] = 2.0 * (x * z - w * y) * s0
    m[2, 1] = 2.0 * (y * z + w * x) * s1
    m[2, 2] = (1.0 - 2.0 * (x * x + y * y)) * s2


@njit(parallel=True, cache=True, fastmath=_FASTMATH)
def project_forward(means, quats, scales, viewmats, Ks, width, height, near_plane, far_plane, eps2d,
                    means2d, conics, depths, valid):
    """Fill means2d [G, 2], conics [G, 3], depths [G], valid [G] (see module docstring)."""
    n_gauss = means.shape[0]
    n_views = viewmats.shape[0]
    for n in prange(n_gauss):
        m = np.empty((3, 3), np.float64)
        w, x, y, z, _ = _unit_quat(quats, n)
        _scaled_rotation(w, x, y, z, np.float64(scales[n, 0]), np.float64(scales[n, 1]),
                         np.float64(scales[n, 2]), m)
        mx = np.float64(means[n, 0])
        my = np.float64(means[n, 1])
        mz = np.float64(means[n, 2])
        for v in range(n_views):
            g = v * n_gauss + n
            r = viewmats[v]
            px = r[0, 0] * mx + r[0, 1] * my + r[0, 2] * mz + r[0, 3]
            py = r[1, 0] * mx + r[1, 1] * my + r[1, 2] * mz + r[1, 3]
            pz = r[2, 0] * mx + r[2, 1] * my + r[2, 2] * mz + r[2, 3]
            depths[g] = pz
            ok = pz > near_plane and pz < far_plane
            valid[g] = ok
            if not ok:
                means2d[g, 0] = 0.0
                means2d[g, 1] = 0.0
                conics[g, 0] = 1.0
                conics[g, 1] = 0.0
                conics[g, 2] = 1.0
                continue
            fx = np.float64(Ks[v, 0, 0])
            fy = np.float64(Ks[v, 1, 1])
            cx = np.float64(Ks[v, 0, 2])
            cy = np.float64(Ks[v, 1, 2])
            rz = 1.0 / pz
            u = px * rz
            q = py * rz
            means2d[g, 0] = fx * u + cx
            means2d[g, 1] = fy * q + cy
            tfx = 0.3 * 0.5 * width / fx
            tfy = 0.3 * 0.5 * height / fy
            uc = min(max(u, -(cx / fx + tfx)), (width - cx) / fx + tfx)
            qc = min(max(q, -(cy / fy + tfy)), (height - cy) / fy + tfy)
            f0 = fx * rz
            f1 = fy * rz
            b00 = 0.0
            b01 = 0.0
            b02 = 0.0
            b10 = 0.0
            b11 = 0.0
            b12 = 0.0
            for k in range(3):
                a0k = f0 * (r[0, k] - uc * r[2, k])
                a1k = f1 * (r[1, k] - qc * r[2, k])
                b00 += a0k * m[k, 0]
                b01 += a0k * m[k, 1]
                b02 += a0k * m[k, 2]
                b10 += a1k * m[k, 0]
                b11 += a1k * m[k, 1]
                b12 += a1k * m[k, 2]
            cxx = b00 * b00 + b01 * b01 + b02 * b02 + eps2d
            cxy = b00 * b10 + b01 * b11 + b02 * b12
            cyy = b10 * b10 + b11 * b11 + b12 * b12 + eps2d
            det = max(cxx * cyy - cxy * cxy, 1e-10)
            conics[g, 0] = cyy / det
            conics[g, 1] = -cxy / det
            conics[g, 2] = cxx / det


@njit(parallel=True, cache=True, fastmath=_FASTMATH)
def project_backward(means, quats, scales, viewmats, Ks, width, height, eps2d, valid,
                     v_means2d, v_conics, v_depths, v_means, v_quats, v_scales, v_viewmats):
    """Chain v_means2d [G, 2], v_conics [G, 3], v_depths [G] back to v_means [N, 3],
    v_quats [N, 4], v_scales [N, 3] (written) and v_viewmats [threads, V, 3, 4] (added
    into, one slice per thread)."""
    n_gauss = means.shape[0]
    n_views = viewmats.shape[0]
    for n in prange(n_gauss):
        tid = numba.get_thread_id()
        m = np.empty((3, 3), np.float64)
        v_m = np.zeros((3, 3), np.float64)
        a0 = np.empty(3, np.float64)
        a1 = np.empty(3, np.float64)
        w, x, y, z, norm = _unit_quat(quats, n)
        s0 = np.float64(scales[n, 0])
        s1 = np.float64(scales[n, 1])
        s2 = np.float64(scales[n, 2])
        _scaled_rotation(w, x, y, z, s0, s1, s2, m)
        mx = np.float64(means[n, 0])
        my = np.float64(means[n, 1])
        mz = np.float64(means[n, 2])
        g_mx = 0.0
        g_my = 0.0
        g_mz = 0.0
        for v in range(n_views):
            g = v * n_gauss + n
            if not valid[g]:
                continue
            r = viewmats[v]
            px = r[0, 0] * mx + r[0, 1] * my + r[0, 2] * mz + r[0, 3]
            py = r[1, 0] * mx + r[1, 1] * my + r[1, 2] * mz + r[1, 3]
            pz = r[2, 0] * mx + r[2, 1] * my + r[2, 2] * mz + r[2, 3]
            fx = np.float64(Ks[v, 0, 0])
            fy = np.float64(Ks[v, 1, 1])
            cx = np.float64(Ks[v, 0, 2])
            cy = np.float64(Ks[v, 1, 2])
            rz = 1.0 / pz
            u = px * rz
            q = py * rz
            tfx = 0.3 * 0.5 * width / fx
            tfy = 0.3 * 0.5 * height / fy
            u_lo = -(cx / fx + tfx)
            u_hi = (width - cx) / fx + tfx
            q_lo = -(cy / fy + tfy)
            q_hi = (height - cy) / fy + tfy
            uc = min(max(u, u_lo), u_hi)
            qc = min(max(q, q_lo), q_hi)
            f0 = fx * rz
            f1 = fy * rz
            for k in range(3):
                a0[k] = f0 * (r[0, k] - uc * r[2, k])
                a1[k] = f1 * (r[1, k] - qc * r[2, k])
            b00 = a0[0] * m[0, 0] + a0[1] * m[1, 0] + a0[2] * m[2, 0]
            b01 = a0[0] * m[0, 1] + a0[1] * m[1, 1] + a0[2] * m[2, 1]
            b02 = a0[0] * m[0, 2] + a0[1] * m[1, 2] + a0[2] * m[2, 2]
            b10 = a1[0] * m[0, 0] + a1[1] * m[1, 0] + a1[2] * m[2, 0]
            b11 = a1[0] * m[0, 1] + a1[1] * m[1, 1] + a1[2] * m[2, 1]
            b12 = a1[0] * m[0, 2] + a1[1] * m[1, 2] + a1[2] * m[2, 2]
            cxx = b00 * b00 + b01 * b01 + b02 * b02 + eps2d
            cxy = b00 * b10 + b01 * b11 + b02 * b12
            cyy = b10 * b10 + b11 * b11 + b12 * b12 + eps2d
            det_raw = cxx * cyy - cxy * cxy
            det = max(det_raw, 1e-10)
            ca = cyy / det
            cb = -cxy / det
            cc = cxx / det
            # conic -> 2D covariance: dL/dSigma = -Q G Q with G = [[ga, gb/2], [gb/2, gc]].
            ga = np.float64(v_conics[g, 0])
            gb = 0.5 * np.float64(v_conics[g, 1])
            gc = np.float64(v_conics[g, 2])
            if det_raw > 1e-10:
                qg00 = ca * ga + cb * gb
                qg01 = ca * gb + cb * gc
                qg10 = cb * ga + cc * gb
                qg11 = cb * gb + cc * gc
                v_cxx = -(qg00 * ca + qg01 * cb)
                v_cxy = -2.0 * (qg00 * cb + qg01 * cc)
                v_cyy = -(qg10 * cb + qg11 * cc)
            else:
                v_cxx = gc / det
                v_cxy = -2.0 * gb / det
                v_cyy = ga / det
            vb00 = 2.0 * v_cxx * b00 + v_cxy * b10
            vb01 = 2.0 * v_cxx * b01 + v_cxy * b11
            vb02 = 2.0 * v_cxx * b02 + v_cxy * b12
            vb10 = 2.0 * v_cyy * b10 + v_cxy * b00
            vb11 = 2.0 * v_cyy * b11 + v_cxy * b01
            vb12 = 2.0 * v_cyy * b12 + v_cxy * b02
            v_f0 = 0.0
            v_f1 = 0.0
            v_uc = 0.0
            v_qc = 0.0
            for k in range(3):
                v_m[k, 0] += a0[k] * vb00 + a1[k] * vb10
                v_m[k, 1] += a0[k] * vb01 + a1[k] * vb11
                v_m[k, 2] += a0[k] * vb02 + a1[k] * vb12
                va0 = vb00 * m[k, 0] + vb01 * m[k, 1] + vb02 * m[k, 2]
                va1 = vb10 * m[k, 0] + vb11 * m[k, 1] + vb12 * m[k, 2]
                # a0[k] = f0 (r0k - uc r2k), a1[k] = f1 (r1k - qc r2k)
                v_f0 += va0 * (r[0, k] - uc * r[2, k])
                v_f1 += va1 * (r[1, k] - qc * r[2, k])
                v_uc -= f0 * va0 * r[2, k]
                v_qc -= f1 * va1 * r[2, k]
                v_viewmats[tid, v, 0, k] += f0 * va0
                v_viewmats[tid, v, 1, k] += f1 * va1
                v_viewmats[tid, v, 2, k] -= f0 * uc * va0 + f1 * qc * va1
            v_u = fx * np.float64(v_means2d[g, 0])
            v_q = fy * np.float64(v_means2d[g, 1])
            if u_lo <= u <= u_hi:
                v_u += v_uc
            if q_lo <= q <= q_hi:
                v_q += v_qc
            v_rz = fx * v_f0 + fy * v_f1 + v_u * px + v_q * py
            v_px = v_u * rz
            v_py = v_q * rz
            v_pz = np.float64(v_depths[g]) - v_rz * rz * rz
            for k in range(3):
                rk = r[0, k] * v_px + r[1, k] * v_py + r[2, k] * v_pz
                if k == 0:
                    g_mx += rk
                elif k == 1:
                    g_my += rk
                else:
                    g_mz += rk
            v_viewmats[tid, v, 0, 0] += v_px * mx
            v_viewmats[tid, v, 0, 1] += v_px * my
            v_viewmats[tid, v, 0, 2] += v_px * mz
            v_viewmats[tid, v, 0, 3] += v_px
            v_viewmats[tid, v, 1, 0] += v_py * mx
            v_viewmats[tid, v, 1, 1] += v_py * my
            v_viewmats[tid, v, 1, 2] += v_py * mz
            v_viewmats[tid, v, 1, 3] += v_py
            v_viewmats[tid, v, 2, 0] += v_pz * mx
            v_viewmats[tid, v, 2, 1] += v_pz * my
            v_viewmats[tid, v, 2, 2] += v_pz * mz
            v_viewmats[tid, v, 2, 3] += v_pz
        v_means[n, 0] = g_mx
        v_means[n, 1] = g_my
        v_means[n, 2] = g_mz
        # m = R diag(s): v_s[c] = sum_k v_m[k, c] R[k, c]; v_R[k, c] = v_m[k, c] s[c]
        r00 = 1.0 - 2.0 * (y * y + z * z)
        r01 = 2.0 * (x * y - w * z)
        r02 = 2.0 * (x * z + w * y)
        r10 = 2.0 * (x * y + w * z)
        r11 = 1.0 - 2.0 * (x * x + z * z)
        r12 = 2.0 * (y * z - w * x)
        r20 = 2.0 * (x * z - w * y)
        r21 = 2.0 * (y * z + w * x)
        r22 = 1.0 - 2.0 * (x * x + y * y)
        v_scales[n, 0] = v_m[0, 0] * r00 + v_m[1, 0] * r10 + v_m[2, 0] * r20
        v_scales[n, 1] = v_m[0, 1] * r01 + v_m[1, 1] * r11 + v_m[2, 1] * r21
        v_scales[n, 2] = v_m[0, 2] * r02 + v_m[1, 2] * r12 + v_m[2, 2] * r22
        V00 = v_m[0, 0] * s0
        V01 = v_m[0, 1] * s1
        V02 = v_m[0, 2] * s2
        V10 = v_m[1, 0] * s0
        V11 = v_m[1, 1] * s1
        V12 = v_m[1, 2] * s2
        V20 = v_m[2, 0] * s0
        V21 = v_m[2, 1] * s1
        V22 = v_m[2, 2] * s2
        gw = 2.0 * (-z * V01 + y * V02 + z * V10 - x * V12 - y * V20 + x * V21)
        gx = 2.0 * (y * V01 + z * V02 + y * V10 - 2.0 * x * V11 - w * V12 + z * V20 + w * V21 - 2.0 * x * V22)
        gy = 2.0 * (-2.0 * y * V00 + x * V01 + w * V02 + x * V10 + z * V12 - w * V20 + z * V21 - 2.0 * y * V22)
        gz = 2.0 * (-2.0 * z * V00 - w * V01 + x * V02 + w * V10 - 2.0 * z * V11 + y * V12 + x * V20 + y * V21)
        # q_unit = q / max(|q|, 1e-12)
        dot = w * gw + x * gx + y * gy + z * gz
        if norm > 1e-12:
            v_quats[n, 0] = (gw - w * dot) / norm
            v_quats[n, 1] = (gx - x * dot) / norm
            v_quats[n, 2] = (gy - y * dot) / norm
            v_quats[n, 3] = (gz - z * dot) / norm
        else:
            v_quats[n, 0] = gw / norm
            v_quats[n, 1] = gx / norm
            v_quats[n, 2] = gy / norm
            v_quats[n, 3] = gz / norm
