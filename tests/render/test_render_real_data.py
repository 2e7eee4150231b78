"""A map back-projected from a real depth frame renders its own depth back."""

import cv2
import numpy as np
import torch

from gs4.render import rasterize, rasterize_reference

WIDTH, HEIGHT = 80, 60


def _frame_gaussians(shared_data):
    folder = shared_data / "icl_livingroom1_noisy5"
    depth = cv2.imread(str(folder / "depth" / "00000.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    color = cv2.imread(str(folder / "color" / "00000.jpg"), cv2.IMREAD_COLOR)[:, :, ::-1].astype(np.float32) / 255.0
    depth = cv2.resize(depth, (WIDTH, HEIGHT), interpolation=cv2.INTER_NEAREST)
    color = cv2.resize(color, (WIDTH, HEIGHT), interpolation=cv2.INTER_AREA)
    f = 525.0 * WIDTH / 640.0
    cx, cy = WIDTH / 2.0, HEIGHT / 2.0  # the renderer's convention: pixel j's centre at j + 0.5
    i, j = np.nonzero(depth > 0)
    z = depth[i, j]
    means = np.stack([(j + 0.5 - cx) / f * z, (i + 0.5 - cy) / f * z, z], -1)
    scales = np.repeat((z / f * 0.6)[:, None], 3, 1)
    scales[:, 2] *= 0.2
    gen = np.random.default_rng(0)
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (z.shape[0], 1)) + gen.normal(scale=0.05, size=(z.shape[0], 4))
    K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]])

    def t(a):
        return torch.tensor(a, dtype=torch.float32)

    scene = [t(means), t(quats), t(scales), torch.full((z.shape[0],), 0.95), t(color[i, j]), torch.eye(4)[None], t(K)[None]]
    return scene, depth, color


def test_depth_map_renders_back(shared_data):
    scene, depth, color = _frame_gaussians(shared_data)
    colors, alphas, depths = rasterize(*scene, WIDTH, HEIGHT, backend="cpu")
    a = alphas[0, :, :, 0].numpy()
    covered = (a > 0.95) & (depth > 0)
    assert covered.mean() > 0.8
    expected = depths[0, :, :, 0].numpy() / np.maximum(a, 1e-6)
    err = np.abs(expected - depth)[covered]
    # the frame carries simulated Kinect noise (about 1-3 cm here), and each pixel blends
    # its neighbours, so the rendered depth agrees to the noise level
    assert np.median(err) < 0.03, np.median(err)
    rgb_err = np.abs(colors[0].numpy() / np.maximum(a, 1e-6)[..., None] - color)[covered]
    assert np.median(rgb_err) < 0.05

    ref = rasterize_reference(*scene, WIDTH, HEIGHT, tile_size=16)
    for out, r in zip((colors, alphas, depths), ref):
        assert (out - r).abs().max().item() < 1e-3
