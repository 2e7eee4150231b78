import numpy as np
import pytest
import torch

from gs4.metrics import ate_rmse, confusion_matrix, depth_l1, miou, psnr, ssim

DEVICES = [pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU"))]


def _check_on(device: str) -> None:
    g = torch.Generator().manual_seed(0)
    gt = torch.rand(2, 24, 32, 3, generator=g)
    pred = (gt + 0.05 * torch.randn(gt.shape, generator=g)).clamp(0, 1)
    d_gt = torch.rand(2, 24, 32, generator=g) + 0.5
    d_pred = d_gt + 0.01 * torch.randn(d_gt.shape, generator=g)
    lab_gt = torch.randint(0, 5, (2, 24, 32), generator=g)
    lab_pred = torch.randint(0, 5, (2, 24, 32), generator=g)
    on = lambda t: t.to(device)  # noqa: E731
    for fn, args in ((psnr, (pred, gt)), (ssim, (pred, gt)), (depth_l1, (d_pred, d_gt))):
        out = fn(*map(on, args))
        assert out.device.type == torch.device(device).type
        torch.testing.assert_close(out.cpu(), fn(*args), rtol=1e-5, atol=1e-5)
    conf = confusion_matrix(on(lab_pred), on(lab_gt), 5)
    assert conf.device.type == torch.device(device).type
    assert torch.equal(conf.cpu(), confusion_matrix(lab_pred, lab_gt, 5))
    assert miou(conf) == miou(conf.cpu())
    T = torch.eye(4, dtype=torch.float64).repeat(5, 1, 1)
    T[:, :3, 3] = torch.randn(5, 3, generator=g, dtype=torch.float64)
    T2 = T.clone()
    T2[:, :3, 3] += 0.01 * torch.randn(5, 3, generator=g, dtype=torch.float64)
    assert np.isclose(ate_rmse(on(T2), on(T)), ate_rmse(T2, T), atol=1e-12)


@pytest.mark.parametrize("device", DEVICES)
def test_metrics_on_the_gpu_match_the_cpu(device):
    _check_on(device)
