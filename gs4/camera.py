"""Camera and pose maths: intrinsics, SE(3), quaternions (wxyz), projection.

Poses are ``T_world_camera`` (camera-to-world) 4x4 matrices in metres; camera axes are
OpenCV's (x right, y down, z forward); pixel u's centre is at u. Functions take torch
tensors and work on any device and float dtype; batch dimensions lead.
"""

from __future__ import annotations

import numpy as np
import torch

from gs4.data.frame import scale_intrinsics

__all__ = [
    "make_K",
    "scale_intrinsics",
    "invert_se3",
    "transform_points",
    "backproject_depth",
    "project_points",
    "quat_to_rotmat",
    "rotmat_to_quat",
    "quat_multiply",
    "skew",
    "so3_exp",
    "so3_log",
    "se3_exp",
    "se3_log",
    "pose_distance",
    "is_rigid",
    "pixel_grid",
]


def make_K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """[3, 3] float64 pinhole intrinsics."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def invert_se3(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms. T: [..., 4, 4] -> [..., 4, 4]."""
    assert T.shape[-2:] == (4, 4), T.shape
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply T [4, 4] to points [N, 3] -> [N, 3]."""
    assert T.shape == (4, 4), T.shape
    assert points.shape[-1] == 3, points.shape
    return points @ T[:3, :3].T + T[:3, 3]


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixel-centre coordinates (OpenCV: pixel u's centre at u). Returns u [H, W], v [H, W]."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return u, v


def backproject_depth(depth: torch.Tensor, K: torch.Tensor, T_world_camera: torch.Tensor | None = None) -> torch.Tensor:
    """Back-project a depth map to 3D points.

    depth: [H, W] metres (z-depth); K: [3, 3]; T_world_camera: [4, 4] or None (camera frame).
    Returns points [H, W, 3] (zero depth gives the camera centre; mask with depth > 0).
    """
    assert depth.ndim == 2, depth.shape
    assert K.shape == (3, 3), K.shape
    h, w = depth.shape
    u, v = pixel_grid(h, w, device=depth.device, dtype=depth.dtype)
    K = K.to(depth)
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    pts = torch.stack([x, y, depth], dim=-1)
    if T_world_camera is not None:
        assert T_world_camera.shape == (4, 4), T_world_camera.shape
        pts = transform_points(T_world_camera.to(depth), pts.reshape(-1, 3)).reshape(h, w, 3)
    return pts


def project_points(points_world: torch.Tensor, K: torch.Tensor, T_world_camera: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points into a camera.

    points_world: [N, 3]; K: [3, 3]; T_world_camera: [4, 4].
    Returns uv [N, 2] pixel coordinates (OpenCV centres) and z [N] camera depth.
    """
    assert points_world.ndim == 2 and points_world.shape[1] == 3, points_world.shape
    T_camera_world = invert_se3(T_world_camera.to(points_world))
    p = transform_points(T_camera_world, points_world)
    z = p[:, 2]
    K = K.to(points_world)
    zs = torch.where(z.abs() < 1e-12, torch.full_like(z, 1e-12), z)
    u = K[0, 0] * p[:, 0] / zs + K[0, 2]
    v = K[1, 1] * p[:, 1] / zs + K[1, 2]
    return torch.stack([u, v], dim=-1), z


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices from quaternions (wxyz, normalised here). [..., 4] -> [..., 3, 3]."""
    assert quats.shape[-1] == 4, quats.shape
    q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    R = torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    )
    return R.reshape(quats.shape[:-1] + (3, 3))


def rotmat_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Quaternions (wxyz, w >= 0) from rotation matrices. [..., 3, 3] -> [..., 4]."""
    assert R.shape[-2:] == (3, 3), R.shape
    m = R.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    cand = torch.stack(
        [
            1 + tr,
            1 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2],
            1 - m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2],
        ],
        dim=-1,
    )
    k = cand.argmax(dim=-1)
    q = torch.empty(m.shape[0], 4, dtype=m.dtype, device=m.device)
    s = torch.sqrt(cand.gather(1, k[:, None]).squeeze(1).clamp_min(1e-12)) * 2  # 4 * |component|
    # Each branch recovers the largest component first for numerical stability.
    q0 = torch.stack([s / 4, (m[:, 2, 1] - m[:, 1, 2]) / s, (m[:, 0, 2] - m[:, 2, 0]) / s, (m[:, 1, 0] - m[:, 0, 1]) / s], -1)
    q1 = torch.stack([(m[:, 2, 1] - m[:, 1, 2]) / s, s / 4, (m[:, 0, 1] + m[:, 1, 0]) / s, (m[:, 0, 2] + m[:, 2, 0]) / s], -1)
    q2 = torch.stack([(m[:, 0, 2] - m[:, 2, 0]) / s, (m[:, 0, 1] + m[:, 1, 0]) / s, s / 4, (m[:, 1, 2] + m[:, 2, 1]) / s], -1)
    q3 = torch.stack([(m[:, 1, 0] - m[:, 0, 1]) / s, (m[:, 0, 2] + m[:, 2, 0]) / s, (m[:, 1, 2] + m[:, 2, 1]) / s, s / 4], -1)
    q = torch.where((k == 0)[:, None], q0, torch.where((k == 1)[:, None], q1, torch.where((k == 2)[:, None], q2, q3)))
    q = q * torch.where(q[:, :1] < 0, -1.0, 1.0).to(q)
    q = q / q.norm(dim=-1, keepdim=True)
    return q.reshape(R.shape[:-2] + (4,))


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a * b of wxyz quaternions. [..., 4] x [..., 4] -> [..., 4]."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def skew(v: torch.Tensor) -> torch.Tensor:
    """Skew-symmetric matrices. [..., 3] -> [..., 3, 3]."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


def so3_exp(omega: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, differentiable at zero. [..., 3] -> [..., 3, 3]."""
    theta2 = (omega * omega).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-8
    A = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    B = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    Wx = skew(omega)
    eye = torch.eye(3, dtype=omega.dtype, device=omega.device).expand(Wx.shape)
    return eye + A * Wx + B * (Wx @ Wx)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Axis-angle vectors of rotation matrices. [..., 3, 3] -> [..., 3]."""
    q = rotmat_to_quat(R)
    w = q[..., 0].clamp(-1.0, 1.0)
    v = q[..., 1:]
    n = v.norm(dim=-1)
    angle = 2 * torch.atan2(n, w)
    scale = torch.where(n < 1e-12, 2.0 / w.clamp_min(1e-12), angle / n.clamp_min(1e-12))
    return v * scale[..., None]


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Exponential map of se(3) twists (rho, omega) (translation first). [..., 6] -> [..., 4, 4]."""
    assert xi.shape[-1] == 6, xi.shape
    rho, omega = xi[..., :3], xi[..., 3:]
    R = so3_exp(omega)
    theta2 = (omega * omega).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-8
    B = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    C = torch.where(small, 1.0 / 6 - theta2 / 120, (theta - torch.sin(theta)) / (theta2 * theta).clamp_min(1e-36))
    Wx = skew(omega)
    eye = torch.eye(3, dtype=xi.dtype, device=xi.device).expand(Wx.shape)
    Vm = eye + B * Wx + C * (Wx @ Wx)
    t = (Vm @ rho[..., None])[..., 0]
    T = torch.zeros(xi.shape[:-1] + (4, 4), dtype=xi.dtype, device=xi.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """Logarithm of rigid transforms, inverse of :func:`se3_exp`. [..., 4, 4] -> [..., 6]."""
    assert T.shape[-2:] == (4, 4), T.shape
    omega = so3_log(T[..., :3, :3])
    theta2 = (omega * omega).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-8
    Wx = skew(omega)
    eye = torch.eye(3, dtype=T.dtype, device=T.device).expand(Wx.shape)
    half_cot = torch.where(
        small, 1.0 / 12 + theta2 / 720, (1 - theta * torch.sin(theta) / (2 * (1 - torch.cos(theta)).clamp_min(1e-24))) / theta2.clamp_min(1e-24)
    )
    Vinv = eye - 0.5 * Wx + half_cot * (Wx @ Wx)
    rho = (Vinv @ T[..., :3, 3:])[..., 0]
    return torch.cat([rho, omega], dim=-1)


def pose_distance(T_a: torch.Tensor, T_b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Translation (metres) and rotation (radians) between poses. [..., 4, 4] x2 -> ([...], [...])."""
    d = invert_se3(T_a) @ T_b
    trans = d[..., :3, 3].norm(dim=-1)
    cos = ((d[..., 0, 0] + d[..., 1, 1] + d[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    return trans, torch.arccos(cos)


def is_rigid(T: np.ndarray, tol: float = 1e-3) -> bool:
    """Whether a 4x4 matrix is a finite rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return False
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol)
    )
