"""EWA projection of 3D Gaussians to image-space ellipses (gsplat's pinhole model).

Plain differentiable PyTorch, the readable statement of the maths that the numba
projection in ``_project_kernels`` (forward and hand-written backward, used by the CPU
backend) is tested against; usable on any device where autograd of the projection alone
is wanted.
"""

from __future__ import annotations

import torch

from gs4.camera import quat_to_rotmat

EPS2D = 0.3


def project_gaussians(
    means: torch.Tensor,  # [N, 3]
    quats: torch.Tensor,  # [N, 4] wxyz, any norm
    scales: torch.Tensor,  # [N, 3] linear
    viewmats: torch.Tensor,  # [V, 4, 4] world-to-camera
    Ks: torch.Tensor,  # [V, 3, 3] pixel j's centre at j + 0.5
    width: int,
    height: int,
    near_plane: float,
    far_plane: float,
    eps2d: float = EPS2D,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project Gaussians into every view.

    Returns means2d [V, N, 2] (pixels), conics [V, N, 3] (a, b, c of the inverse of the
    2D covariance dilated by eps2d on its diagonal), depths [V, N] (camera z) and
    valid [V, N] bool (near_plane < z < far_plane). Entries of invalid Gaussians are
    set to finite values that receive zero gradient.
    """
    n = means.shape[0]
    v = viewmats.shape[0]
    assert means.shape == (n, 3) and quats.shape == (n, 4) and scales.shape == (n, 3)
    assert viewmats.shape == (v, 4, 4) and Ks.shape == (v, 3, 3)
    rot_cw = viewmats[:, :3, :3]  # [V, 3, 3]
    t_cw = viewmats[:, :3, 3]  # [V, 3]
    p_cam = torch.matmul(means.unsqueeze(0), rot_cw.transpose(1, 2)) + t_cw[:, None, :]  # [V, N, 3]
    x, y, z = p_cam.unbind(-1)  # [V, N] each
    valid = (z > near_plane) & (z < far_plane)  # [V, N]
    z_safe = torch.where(valid, z, torch.ones_like(z))
    rz = 1.0 / z_safe
    fx = Ks[:, 0, 0, None]  # [V, 1]
    fy = Ks[:, 1, 1, None]
    cx = Ks[:, 0, 2, None]
    cy = Ks[:, 1, 2, None]
    u = x * rz
    w = y * rz
    means2d = torch.stack([fx * u + cx, fy * w + cy], dim=-1)  # [V, N, 2]

    tan_fovx = 0.5 * width / fx
    tan_fovy = 0.5 * height / fy
    u_c = torch.clamp(u, min=-(cx / fx + 0.3 * tan_fovx), max=(width - cx) / fx + 0.3 * tan_fovx)
    w_c = torch.clamp(w, min=-(cy / fy + 0.3 * tan_fovy), max=(height - cy) / fy + 0.3 * tan_fovy)
    # Rows of J @ R_cw with J = [[fx/z, 0, -fx u_c/z], [0, fy/z, -fy w_c/z]].
    r0 = rot_cw[:, None, 0, :]  # [V, 1, 3]
    r1 = rot_cw[:, None, 1, :]
    r2 = rot_cw[:, None, 2, :]
    a0 = (fx * rz)[..., None] * (r0 - u_c[..., None] * r2)  # [V, N, 3]
    a1 = (fy * rz)[..., None] * (r1 - w_c[..., None] * r2)  # [V, N, 3]
    m = quat_to_rotmat(quats) * scales[:, None, :]  # [N, 3, 3] = R diag(s)
    b0 = torch.einsum("vnk,nkc->vnc", a0, m)  # [V, N, 3]
    b1 = torch.einsum("vnk,nkc->vnc", a1, m)
    cxx = (b0 * b0).sum(-1) + eps2d  # [V, N]
    cxy = (b0 * b1).sum(-1)
    cyy = (b1 * b1).sum(-1) + eps2d
    det = (cxx * cyy - cxy * cxy).clamp_min(1e-10)
    conics = torch.stack([cyy / det, -cxy / det, cxx / det], dim=-1)  # [V, N, 3]
    return means2d, conics, z, valid
