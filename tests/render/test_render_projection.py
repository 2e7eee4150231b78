"""The numba EWA projection and its hand-written backward against the torch projection + autograd."""

import numba
import numpy as np
import pytest
import torch

from gs4.render import _project_kernels
from gs4.render.projection import EPS2D, project_gaussians


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_projection_matches_torch(random_scene, dtype):
    scene, w, h = random_scene(200, 3, dtype=dtype, n_views=3)
    means, quats, scales, _, _, viewmats, Ks = scene
    means = means.clone()
    means[:5, 2] = -1.0  # behind every camera
    means[5:10, 0] = 30.0  # far off to the side: the Jacobian clamp is active
    scales[10:15] = 0.0
    m2_t, cn_t, dp_t, vd_t = project_gaussians(means, quats, scales, viewmats, Ks, w, h, 0.01, 1e10)
    n, v = means.shape[0], viewmats.shape[0]
    arrays = [t.numpy() for t in (means, quats, scales, viewmats, Ks)]
    m2 = np.empty((v * n, 2), arrays[0].dtype)
    cn = np.empty((v * n, 3), arrays[0].dtype)
    dp = np.empty(v * n, arrays[0].dtype)
    vd = np.empty(v * n, np.bool_)
    _project_kernels.project_forward(*arrays, w, h, 0.01, 1e10, EPS2D, m2, cn, dp, vd)
    assert np.array_equal(vd, vd_t.reshape(-1).numpy())
    assert not vd[:5].any()
    tol = dict(rtol=1e-5, atol=1e-5) if dtype == torch.float32 else dict(rtol=1e-12, atol=1e-12)
    ok = vd_t.reshape(-1)
    torch.testing.assert_close(torch.from_numpy(m2)[ok], m2_t.reshape(-1, 2)[ok], **tol)
    torch.testing.assert_close(torch.from_numpy(cn)[ok], cn_t.reshape(-1, 3)[ok], **tol)
    torch.testing.assert_close(torch.from_numpy(dp), dp_t.reshape(-1), **tol)


def test_projection_backward_matches_autograd(random_scene):
    scene, w, h = random_scene(150, 4, dtype=torch.float64, n_views=2)
    means, quats, scales, _, _, viewmats, Ks = scene
    means = means.clone()
    means[:5, 2] = -1.0
    means[5:10, 0] = 30.0
    quats = quats * 3.0  # not normalised
    leaves = [t.clone().requires_grad_(True) for t in (means, quats, scales, viewmats)]
    m2, cn, dp, valid = project_gaussians(leaves[0], leaves[1], leaves[2], leaves[3], Ks, w, h, 0.01, 1e10)
    gen = torch.Generator().manual_seed(0)
    v_m2 = torch.randn(m2.shape, generator=gen, dtype=torch.float64) * valid[..., None]
    v_cn = torch.randn(cn.shape, generator=gen, dtype=torch.float64) * valid[..., None]
    v_dp = torch.randn(dp.shape, generator=gen, dtype=torch.float64) * valid
    loss = (m2 * v_m2).sum() + (cn * v_cn).sum() + (dp * v_dp).sum()
    expected = torch.autograd.grad(loss, leaves)
    n, v = means.shape[0], viewmats.shape[0]
    out = [np.empty((n, 3)), np.empty((n, 4)), np.empty((n, 3)), np.zeros((numba.config.NUMBA_NUM_THREADS, v, 3, 4))]
    _project_kernels.project_backward(
        means.numpy(), quats.numpy(), scales.numpy(), viewmats.numpy(), Ks.numpy(), w, h, EPS2D,
        valid.reshape(-1).numpy(), v_m2.reshape(-1, 2).numpy(), v_cn.reshape(-1, 3).numpy(),
        v_dp.reshape(-1).numpy(), *out,
    )
    got = [torch.from_numpy(a) for a in out[:3]] + [torch.from_numpy(out[3].sum(0))]
    for name, g, e in zip(("means", "quats", "scales", "viewmats"), got, expected):
        if name == "viewmats":
            assert torch.count_nonzero(e[:, 3, :]) == 0
            e = e[:, :3, :]
        torch.testing.assert_close(g, e, rtol=1e-9, atol=1e-9, msg=name)
