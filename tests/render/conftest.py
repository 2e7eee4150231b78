import pytest
import torch


def _random_scene(n: int, seed: int, dtype=torch.float32, n_dim: int = 3, n_views: int = 1,
                  width: int = 24, height: int = 18, max_opacity: float = 0.95):
    """Random Gaussians in front of V cameras looking down +z (a small image)."""
    gen = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=gen, dtype=torch.float64) * torch.tensor([0.6, 0.45, 0.4])
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    scales = torch.rand(n, 3, generator=gen, dtype=torch.float64) * 0.15 + 0.02
    opacities = torch.rand(n, generator=gen, dtype=torch.float64) * max_opacity
    colors = torch.rand(n, n_dim, generator=gen, dtype=torch.float64)
    viewmats = torch.eye(4, dtype=torch.float64).repeat(n_views, 1, 1)
    for v in range(n_views):
        angle = 0.04 * v
        c, s = torch.cos(torch.tensor(angle)), torch.sin(torch.tensor(angle))
        viewmats[v, :3, :3] = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
        viewmats[v, :3, 3] = torch.tensor([0.05 * v, -0.02 * v, 0.03])
    fx = 1.1 * width
    Ks = torch.tensor([[fx, 0, width / 2], [0, fx, height / 2], [0, 0, 1]], dtype=torch.float64).repeat(n_views, 1, 1)
    out = [t.to(dtype) for t in (means, quats, scales, opacities, colors, viewmats, Ks)]
    return out, width, height


@pytest.fixture
def random_scene():
    """random_scene(n, seed, dtype=..., n_dim=..., n_views=..., width=..., height=...) ->
    ([means, quats, scales, opacities, colors, viewmats, Ks], width, height)."""
    return _random_scene
