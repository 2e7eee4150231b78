"""Trajectory metrics: Umeyama/Horn alignment, absolute trajectory error, relative pose error.

Trajectories are stacks of camera-to-world poses ``T_world_camera`` [M, 4, 4] (tensors or
arrays); the maths runs in float64 on the inputs' device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from gs4.metrics._checks import MetricInputError, as_tensor

__all__ = ["Alignment", "align_trajectory", "ate_rmse", "relative_pose_error", "match_trajectories"]


@dataclass(frozen=True)
class Alignment:
    """A similarity transform ``x_ref = scale * rotation @ x_est + translation``.

    rotation [3, 3] float64, translation [3] float64, scale (1.0 for a rigid alignment).
    """

    rotation: torch.Tensor
    translation: torch.Tensor
    scale: float

    @property
    def matrix(self) -> torch.Tensor:
        """[4, 4] the transform as a matrix (scale folded into the top-left block)."""
        out = torch.eye(4, dtype=self.rotation.dtype, device=self.rotation.device)
        out[:3, :3] = self.scale * self.rotation
        out[:3, 3] = self.translation
        return out

    def apply(self, points: torch.Tensor) -> torch.Tensor:
        """[M, 3] -> [M, 3] points mapped into the reference frame."""
        return self.scale * points.to(self.rotation) @ self.rotation.T + self.translation


def _positions(T, name: str) -> torch.Tensor:
    t = as_tensor(T, name, dtype=torch.float64).to(torch.float64)
    if t.ndim != 3 or t.shape[1:] != (4, 4):
        raise MetricInputError(f"{name}: expected poses of shape [M, 4, 4], got {list(t.shape)}")
    if not bool(torch.isfinite(t).all()):
        raise MetricInputError(f"{name}: poses hold non-finite values")
    return t


def _check_points(p: torch.Tensor, name: str) -> None:
    if p.ndim != 2 or p.shape[1] != 3:
        raise MetricInputError(f"{name}: expected positions of shape [M, 3], got {list(p.shape)}")


def align_trajectory(positions_est, positions_ref, *, with_scale: bool = False) -> Alignment:
    """Least-squares similarity aligning estimated positions onto reference positions.

    positions_est, positions_ref: [M, 3] corresponding camera centres (M >= 1).
    Umeyama (1991): rotation from the SVD of the cross-covariance with the reflection
    fixed (det = +1), translation between centroids, and with_scale=True also the scale
    (otherwise 1: a rigid alignment, as ATE is reported for RGB-D SLAM). With fewer than
    3 non-collinear points the rotation is not unique; one minimiser is returned.
    """
    est = as_tensor(positions_est, "align_trajectory: positions_est", dtype=torch.float64).to(torch.float64)
    ref = as_tensor(positions_ref, "align_trajectory: positions_ref", dtype=torch.float64).to(est)
    _check_points(est, "align_trajectory: positions_est")
    _check_points(ref, "align_trajectory: positions_ref")
    if est.shape != ref.shape or est.shape[0] < 1:
        raise MetricInputError(
            f"align_trajectory: need the same number (>= 1) of estimated and reference positions, got {est.shape[0]} and {ref.shape[0]}"
        )
    m = est.shape[0]
    mu_e = est.mean(dim=0)
    mu_r = ref.mean(dim=0)
    de = est - mu_e
    dr = ref - mu_r
    cov = dr.T @ de / m  # [3, 3] cross-covariance ref-est
    U, S, Vh = torch.linalg.svd(cov)
    D = torch.ones(3, dtype=est.dtype, device=est.device)
    if torch.linalg.det(U) * torch.linalg.det(Vh) < 0:
        D[2] = -1.0
    R = U @ torch.diag(D) @ Vh
    scale = 1.0
    if with_scale:
        var_e = de.square().sum() / m
        scale = float((S * D).sum() / var_e) if float(var_e) > 0 else 1.0
    t = mu_r - scale * R @ mu_e
    return Alignment(rotation=R, translation=t, scale=scale)


def ate_rmse(T_est, T_ref, *, with_scale: bool = False) -> float:
    """Absolute trajectory error: RMSE in metres of camera positions after alignment.

    T_est, T_ref: [M, 4, 4] camera-to-world poses of the same M frames (in order).
    The estimated positions are aligned to the reference by :func:`align_trajectory`
    (rigid by default; with_scale=True for monocular-style similarity alignment); the
    error is sqrt(mean ||aligned_est_i - ref_i||^2).
    """
    est = _positions(T_est, "ate_rmse: T_est")
    ref = _positions(T_ref, "ate_rmse: T_ref").to(est)
    if est.shape != ref.shape:
        raise MetricInputError(f"ate_rmse: T_est is {list(est.shape)} but T_ref is {list(ref.shape)}; expected equal [M, 4, 4]")
    p_est = est[:, :3, 3]
    p_ref = ref[:, :3, 3]
    a = align_trajectory(p_est, p_ref, with_scale=with_scale)
    err = a.apply(p_est) - p_ref
    return float(err.square().sum(dim=1).mean().sqrt())


def relative_pose_error(T_est, T_ref, *, delta: int = 1) -> dict[str, float]:
    """Relative pose error over frame pairs (i, i + delta), as in the TUM benchmark.

    T_est, T_ref: [M, 4, 4] camera-to-world poses. For each pair the relative motions
    E = inv(Q_i^-1 Q_{i+d}) (P_i^-1 P_{i+d}) are compared (no alignment needed).
    Returns {"trans_rmse": metres, "rot_rmse_deg": degrees, "pairs": count}; NaNs when
    there is no pair.
    """
    est = _positions(T_est, "relative_pose_error: T_est")
    ref = _positions(T_ref, "relative_pose_error: T_ref").to(est)
    if est.shape != ref.shape:
        raise MetricInputError(f"relative_pose_error: T_est is {list(est.shape)} but T_ref is {list(ref.shape)}")
    if delta < 1:
        raise MetricInputError(f"relative_pose_error: delta must be >= 1, got {delta}")
    m = est.shape[0]
    if m <= delta:
        return {"trans_rmse": math.nan, "rot_rmse_deg": math.nan, "pairs": 0}
    rel_est = torch.linalg.solve(est[:-delta], est[delta:])  # [P, 4, 4] P_i^-1 P_{i+d}
    rel_ref = torch.linalg.solve(ref[:-delta], ref[delta:])
    E = torch.linalg.solve(rel_ref, rel_est)
    trans = E[:, :3, 3].norm(dim=1)
    cos = ((E[:, 0, 0] + E[:, 1, 1] + E[:, 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    rot = torch.rad2deg(torch.arccos(cos))
    return {
        "trans_rmse": float(trans.square().mean().sqrt()),
        "rot_rmse_deg": float(rot.square().mean().sqrt()),
        "pairs": int(E.shape[0]),
    }


def match_trajectories(
    est: dict[int, np.ndarray], ref: dict[int, np.ndarray]
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """The frames both trajectories know, in increasing index order.

    est, ref: frame index -> [4, 4] T_world_camera. Returns (indices, T_est [M, 4, 4],
    T_ref [M, 4, 4]) as float64 arrays, ready for :func:`ate_rmse`.
    """
    common = sorted(set(est) & set(ref))
    if not common:
        return [], np.zeros((0, 4, 4)), np.zeros((0, 4, 4))
    T_est = np.stack([np.asarray(est[i], dtype=np.float64) for i in common])
    T_ref = np.stack([np.asarray(ref[i], dtype=np.float64) for i in common])
    return common, T_est, T_ref
