import math
import sys
import types

import numpy as np
import pytest
import torch
from scipy import ndimage
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from gs4.errors import GS4Error
from gs4.metrics import LPIPS_UNAVAILABLE, MetricInputError, depth_l1, lpips_or_none, psnr, ssim
from gs4.metrics import image as image_metrics


def _image_pair(b, h, w, dtype=torch.float64, noise=0.08, seed=0):
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(b, h // 4 + 1, w // 4 + 1, 3, generator=g, dtype=dtype)
    smooth = torch.nn.functional.interpolate(base.permute(0, 3, 1, 2), size=(h, w), mode="bilinear", align_corners=False)
    gt = smooth.permute(0, 2, 3, 1).contiguous()  # [B, H, W, 3]
    pred = (gt + noise * torch.randn(gt.shape, generator=g, dtype=dtype)).clamp(0, 1)
    return pred, gt


def _skimage_ssim(a, b):
    return structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0, channel_axis=-1
    )


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_ssim_matches_skimage(dtype):
    pred, gt = _image_pair(3, 37, 52, dtype=dtype)
    pred[2] = gt[2]  # one identical pair
    ours = ssim(pred, gt)
    assert ours.shape == (3,) and ours.dtype == dtype
    ref = [_skimage_ssim(pred[i].double().numpy(), gt[i].double().numpy()) for i in range(3)]
    np.testing.assert_allclose(ours.double().numpy(), ref, atol=1e-3 if dtype == torch.float32 else 1e-9)
    assert ours[0] < 0.99 and abs(float(ours[2]) - 1.0) < 1e-5


def test_ssim_same_padding_matches_zero_padded_reference():
    pred, gt = _image_pair(1, 20, 24)
    x, y = pred[0].numpy(), gt[0].numpy()
    g1 = image_metrics.gaussian_window_1d(dtype=torch.float64).numpy()
    win = np.outer(g1, g1)[:, :, None]  # [11, 11, 1]: filter each channel separately

    def filt(a):
        return ndimage.correlate(a, win, mode="constant", cval=0.0)

    mx, my = filt(x), filt(y)
    vx, vy, cxy = filt(x * x) - mx * mx, filt(y * y) - my * my, filt(x * y) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    ref = ((2 * mx * my + c1) * (2 * cxy + c2) / ((mx * mx + my * my + c1) * (vx + vy + c2))).mean()
    ours = ssim(pred, gt, padding="same")
    assert abs(float(ours[0]) - ref) < 1e-9
    assert abs(float(ours[0]) - float(ssim(pred, gt)[0])) > 1e-4  # the border really differs


def test_ssim_is_differentiable():
    pred, gt = _image_pair(1, 12, 13, noise=0.1)
    pred = pred.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: ssim(p, gt), (pred,), eps=1e-6, atol=1e-5)
    # both inputs, both paddings, through the CPU kernel's own backward (finite differences)
    for padding in ("valid", "same"):
        p2, g2 = _image_pair(2, 14, 12, noise=0.1, seed=3)
        p2.requires_grad_(True)
        g2.requires_grad_(True)
        assert torch.autograd.gradcheck(lambda a, b: ssim(a, b, padding=padding), (p2, g2), eps=1e-6, atol=1e-5)
    loss = 1 - ssim(pred, gt, padding="same").mean()
    loss.backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0


@pytest.mark.parametrize("padding", ["valid", "same"])
@pytest.mark.parametrize("channels", [1, 3])
def test_ssim_cpu_kernel_matches_the_torch_implementation(padding, channels):
    # the CPU path (OpenCV filter + numba map, own backward) against plain torch conv2d + autograd
    pred, gt = _image_pair(3, 41, 57, dtype=torch.float32, noise=0.1, seed=5)
    pred, gt = pred[..., :channels].contiguous(), gt[..., :channels].contiguous()
    weights = torch.tensor([0.3, -1.0, 2.0])
    grads = []
    for fn in (lambda a, b: ssim(a, b, padding=padding), lambda a, b: image_metrics._ssim_torch(a, b, padding, 1.0)):
        a, b = pred.clone().requires_grad_(True), gt.clone().requires_grad_(True)
        value = fn(a, b)
        (value * weights).sum().backward()
        grads.append((value.detach(), a.grad, b.grad))
    (v0, ga0, gb0), (v1, ga1, gb1) = grads
    torch.testing.assert_close(v0, v1, atol=1e-6, rtol=1e-5)
    scale = float(ga1.abs().max())
    assert scale > 0 and float(gb1.abs().max()) > 0
    torch.testing.assert_close(ga0, ga1, atol=1e-5 * scale, rtol=1e-4)
    torch.testing.assert_close(gb0, gb1, atol=1e-5 * scale, rtol=1e-4)


def test_ssim_rejects_bad_input():
    pred, gt = _image_pair(1, 16, 16)
    with pytest.raises(MetricInputError, match="shape"):
        ssim(pred, gt[:, :15])
    with pytest.raises(MetricInputError, match="smaller than the 11x11"):
        ssim(pred[:, :8], gt[:, :8])
    with pytest.raises(MetricInputError, match=r"\[B, H, W, D\]"):
        ssim(pred[0], gt[0])
    with pytest.raises(GS4Error):
        ssim(pred, gt, padding="reflect")


def test_psnr_matches_skimage_per_image():
    pred, gt = _image_pair(2, 30, 40)
    ours = psnr(pred, gt)
    assert ours.shape == (2,)
    ref = [peak_signal_noise_ratio(gt[i].numpy(), pred[i].numpy(), data_range=1.0) for i in range(2)]
    np.testing.assert_allclose(ours.numpy(), ref, rtol=1e-10)
    single = psnr(pred[0].float(), gt[0].float())
    assert single.ndim == 0 and abs(float(single) - ref[0]) < 1e-3
    assert math.isinf(float(psnr(gt[0], gt[0])))


def test_psnr_mask_uses_only_masked_pixels():
    pred, gt = _image_pair(1, 20, 20)
    mask = torch.zeros(1, 20, 20, dtype=torch.bool)
    mask[0, 3:11, 5:17] = True
    ref = peak_signal_noise_ratio(gt[0, 3:11, 5:17].numpy(), pred[0, 3:11, 5:17].numpy(), data_range=1.0)
    assert abs(float(psnr(pred, gt, mask)[0]) - ref) < 1e-9
    pred.requires_grad_(True)
    psnr(pred, gt, mask).sum().backward()
    assert pred.grad[0, 0, 0].abs().sum() == 0 and pred.grad[0, 5, 8].abs().sum() > 0
    with pytest.raises(MetricInputError, match="mask"):
        psnr(pred, gt, mask[0])


def test_depth_l1_ignores_missing_depth():
    g = torch.Generator().manual_seed(1)
    gt = torch.rand(2, 9, 11, generator=g) * 4
    gt[gt < 1.0] = 0.0  # missing depth
    pred = (gt + 0.05 * torch.randn(gt.shape, generator=g)).requires_grad_(True)
    ours = depth_l1(pred, gt)
    err = np.abs(pred.detach().numpy() - gt.numpy())
    valid = gt.numpy() > 0
    ref = [err[i][valid[i]].mean() for i in range(2)]
    assert ours.shape == (2,)
    np.testing.assert_allclose(ours.detach().numpy(), ref, rtol=1e-6)
    single = depth_l1(pred[1].detach(), gt[1])
    assert single.ndim == 0 and abs(float(single) - ref[1]) < 1e-6
    ours.mean().backward()
    assert (pred.grad[gt == 0] == 0).all() and (pred.grad[gt > 0] != 0).all()
    mask = torch.zeros_like(gt, dtype=torch.bool)
    mask[:, :4] = True
    masked = depth_l1(pred.detach(), gt, mask)
    np.testing.assert_allclose(masked.numpy(), [err[i, :4][valid[i, :4]].mean() for i in range(2)], rtol=1e-6)
    empty = gt.clone()
    empty[0] = 0.0
    out = depth_l1(pred.detach(), empty)
    assert math.isnan(float(out[0])) and abs(float(out[1]) - ref[1]) < 1e-6
    with pytest.raises(MetricInputError, match="shape"):
        depth_l1(pred[..., None], gt)


def test_lpips_absent_returns_none_with_note(monkeypatch):
    monkeypatch.setattr(image_metrics, "_lpips_weights", lambda: None)
    pred, gt = _image_pair(1, 16, 16)
    assert lpips_or_none(pred, gt) == (None, LPIPS_UNAVAILABLE)
    assert LPIPS_UNAVAILABLE == "LPIPS weights are not available offline here"


def test_lpips_uses_a_local_package_when_present(monkeypatch, tmp_path):
    seen = {}

    class FakeLPIPS(torch.nn.Module):
        def __init__(self, net, verbose):
            super().__init__()
            seen["net"] = net

        def forward(self, x, y):
            seen["range"] = (float(x.min()), float(x.max()), tuple(x.shape))
            return (x - y).abs().mean(dim=(1, 2, 3), keepdim=True)  # [B, 1, 1, 1]

    monkeypatch.setitem(sys.modules, "lpips", types.SimpleNamespace(LPIPS=FakeLPIPS))
    monkeypatch.setattr(image_metrics, "_lpips_weights", lambda: str(tmp_path / "alex.pth"))
    monkeypatch.setattr(image_metrics, "_alexnet_checkpoint", lambda: str(tmp_path / "alexnet.pth"))
    monkeypatch.setattr(image_metrics, "_lpips_models", {})
    pred, gt = _image_pair(2, 16, 18)
    value, note = lpips_or_none(pred, gt)
    assert seen["net"] == "alex" and seen["range"][2] == (2, 3, 16, 18)
    assert -1.0 <= seen["range"][0] and seen["range"][1] <= 1.0
    assert abs(value - float(2 * (pred - gt).abs().mean())) < 1e-5
    assert "lpips" in note
