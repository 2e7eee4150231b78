import numpy as np
import torch

from gs4 import camera


def _random_T(gen, dtype=torch.float64):
    xi = torch.randn(6, generator=gen, dtype=dtype)
    return camera.se3_exp(xi)


def test_backproject_project_round_trip():
    gen = torch.Generator().manual_seed(0)
    depth = torch.rand(12, 16, generator=gen, dtype=torch.float64) * 3 + 0.5
    K = torch.tensor(camera.make_K(20.0, 21.0, 7.5, 5.5))
    T = _random_T(gen)
    pts = camera.backproject_depth(depth, K, T).reshape(-1, 3)
    uv, z = camera.project_points(pts, K, T)
    u, v = camera.pixel_grid(12, 16, dtype=torch.float64)
    torch.testing.assert_close(uv[:, 0], u.reshape(-1))
    torch.testing.assert_close(uv[:, 1], v.reshape(-1))
    torch.testing.assert_close(z, depth.reshape(-1))


def test_quaternion_rotation_round_trip_and_multiply():
    gen = torch.Generator().manual_seed(1)
    q = torch.randn(50, 4, generator=gen, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    q = q * torch.sign(q[:, :1])
    R = camera.quat_to_rotmat(q)
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(50, 3, 3))
    torch.testing.assert_close(camera.rotmat_to_quat(R), q)
    a, b = q[:25], q[25:]
    torch.testing.assert_close(camera.quat_to_rotmat(camera.quat_multiply(a, b)), camera.quat_to_rotmat(a) @ camera.quat_to_rotmat(b))


def test_quat_wxyz_convention():
    # 90 degrees about z: w = cos(45), z = sin(45)
    q = torch.tensor([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)], dtype=torch.float64)
    R = camera.quat_to_rotmat(q)
    torch.testing.assert_close(R @ torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([0.0, 1, 0], dtype=torch.float64))


def test_se3_exp_log_inverse_and_small_angles():
    gen = torch.Generator().manual_seed(2)
    xi = torch.randn(20, 6, generator=gen, dtype=torch.float64)
    xi[:5, 3:] *= 1e-6  # near-zero rotations
    T = camera.se3_exp(xi)
    torch.testing.assert_close(camera.se3_log(T), xi, atol=1e-9, rtol=1e-7)
    torch.testing.assert_close(camera.invert_se3(T) @ T, torch.eye(4, dtype=torch.float64).expand(20, 4, 4))
    assert all(camera.is_rigid(t.numpy()) for t in T)


def test_se3_exp_gradient_matches_finite_differences():
    xi = torch.tensor([0.1, -0.2, 0.3, 0.05, -0.02, 0.01], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: camera.se3_exp(x), (xi,))
    zero = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: camera.se3_exp(x), (zero,))


def test_pose_distance_and_rigidity():
    T = camera.se3_exp(torch.tensor([0.3, 0.0, 0.4, 0.0, 0.0, 0.5], dtype=torch.float64))
    t, r = camera.pose_distance(torch.eye(4, dtype=torch.float64), T)
    assert abs(float(r) - 0.5) < 1e-9
    assert float(t) > 0
    bad = np.eye(4)
    bad[0, 0] = 2.0
    assert not camera.is_rigid(bad)
    nan = np.eye(4)
    nan[0, 3] = np.nan
    assert not camera.is_rigid(nan)


def test_scale_intrinsics_keeps_pixel_centres():
    K = camera.make_K(525.0, 525.0, 319.5, 239.5)
    K2 = camera.scale_intrinsics(K, (640, 480), (320, 240))
    np.testing.assert_allclose(K2, camera.make_K(262.5, 262.5, 159.5, 119.5))
    # A batch of torch intrinsics gives the same, in their dtype.
    import torch

    Kt = camera.scale_intrinsics(torch.tensor(np.stack([K, K * 2]), dtype=torch.float32), (640, 480), (320, 240))
    assert Kt.dtype == torch.float32 and Kt.shape == (2, 3, 3)
    np.testing.assert_allclose(Kt[0].numpy(), K2, rtol=1e-6)
