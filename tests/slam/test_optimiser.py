"""Few-iteration optimisation: loss goes down, a perturbed pose moves toward the truth,
the pose gradient matches finite differences, Gaussian-only mode keeps poses, the map is
written back, corrections move Gaussians with their frame, bad input is refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gs4.camera import backproject_depth, invert_se3, quat_to_rotmat, se3_exp
from gs4.data import open_sequence
from gs4.errors import ConfigError, TrackingError
from gs4.gaussians import GaussianMap, Gaussians
from gs4.render import rasterize
from gs4.slam.optimiser import (
    OptimiserConfig,
    apply_pose_corrections,
    needs_optimisation,
    optimise,
    render_loss,
    select_frames,
)
from gs4.slam.tracking import pose_change

W, H = 80, 60
C, F = 20, 8


def _gaussians_from_frame(frame, frame_id: int, stride: int = 1) -> Gaussians:
    """One isotropic Gaussian per valid pixel, radius 1.5 pixel footprints."""
    d = torch.as_tensor(frame.depth)
    K = torch.as_tensor(frame.K)
    pts = backproject_depth(d, K, torch.as_tensor(frame.T_world_camera))
    valid = d > 0
    keep = torch.zeros_like(valid)
    keep[::stride, ::stride] = True
    valid &= keep
    p = pts[valid].float()
    n = p.shape[0]
    r = (1.5 * stride * d[valid] / K[0, 0]).float()
    return Gaussians(
        means=p,
        log_scales=torch.log(r)[:, None].repeat(1, 3),
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1),
        opacity_logits=torch.full((n,), 4.0),
        colors=torch.as_tensor(frame.rgb)[valid],
        sem_logits=torch.zeros(n, C),
        features=torch.zeros(n, F),
        refine_count=torch.zeros(n, dtype=torch.int64),
        frame_id=torch.full((n,), frame_id, dtype=torch.int64),
    )


def _render_target(g: Gaussians, frame):
    """The frame with rgb / depth replaced by the map's own render at the true pose."""
    vm = invert_se3(torch.as_tensor(frame.T_world_camera)).float()[None]
    Ks = torch.as_tensor(frame.K).float()[None]
    with torch.no_grad():
        c, _, d = rasterize(g.means, g.quats, g.scales, g.opacities, g.colors, vm, Ks, frame.width, frame.height, K_convention="opencv")
    depth = np.where(frame.depth > 0, d[0, ..., 0].numpy(), 0.0).astype(np.float32)
    return dataclasses.replace(frame, rgb=np.clip(c[0].numpy(), 0, 1).astype(np.float32), depth=depth)


@pytest.fixture(scope="module")
def scene(shared_data):
    seq = open_sequence(shared_data / "icl_livingroom1_micro", width=W, height=H)
    frames = [seq[0], seq[8]]
    g = Gaussians.cat([_gaussians_from_frame(f, f.index) for f in frames])
    targets = [_render_target(g, f) for f in frames]
    return g, targets


def _map(g: Gaussians) -> GaussianMap:
    m = GaussianMap(C, F)
    m.append(g)
    return m


def _perturb(T: np.ndarray, xi) -> np.ndarray:
    return (torch.as_tensor(T) @ se3_exp(torch.as_tensor(xi, dtype=torch.float64))).numpy()


PERTURBATIONS = [
    [0.012, -0.006, 0.004, 0.004, -0.003, 0.002],
    [-0.005, 0.010, -0.008, -0.002, 0.005, 0.004],
]


@pytest.mark.parametrize("xi", PERTURBATIONS)
def test_joint_optimisation_lowers_loss_and_moves_pose_toward_truth(scene, xi):
    g, targets = scene
    frame = targets[1]
    T_bad = _perturb(frame.T_world_camera, xi)
    m = _map(g)
    res = optimise(m, [frame], T_bad[None], 5, OptimiserConfig())
    assert len(res.losses) == 5
    assert res.losses[-1] < 0.8 * res.losses[0]
    before = pose_change(frame.T_world_camera, T_bad)
    after = pose_change(frame.T_world_camera, res.T_world_cameras[0])
    # Translation error shrinks and rotation error does not grow (it shrinks in total).
    assert after[0] < before[0] - 1e-3
    assert after[0] / 0.01 + after[1] / 0.5 < before[0] / 0.01 + before[1] / 0.5
    assert res.num_gaussians > 0 and res.frame_indices == [frame.index]


def test_gaussian_only_mode_keeps_poses_and_updates_the_map(scene):
    g, targets = scene
    T_bad = np.stack([_perturb(t.T_world_camera, PERTURBATIONS[0]) for t in targets])
    g = Gaussians(**{**g.__dict__, "measured": torch.arange(len(g)) % 3 > 0})
    m = _map(g)
    res = optimise(m, targets, T_bad, 3, OptimiserConfig(), optimise_poses=False)
    np.testing.assert_array_equal(res.T_world_cameras, T_bad)
    assert res.losses[-1] < res.losses[0]
    after = m.view()
    assert len(m) == len(g)
    assert not torch.equal(after.means, g.means) and not torch.equal(after.colors, g.colors)
    assert after.colors.min() >= 0 and after.colors.max() <= 1
    torch.testing.assert_close(after.quats.norm(dim=-1), torch.ones(len(g)))
    # Semantics, features and bookkeeping are not touched.
    torch.testing.assert_close(after.sem_logits, g.sem_logits)
    torch.testing.assert_close(after.frame_id, g.frame_id)
    assert torch.equal(after.measured, g.measured)


def test_gaussians_outside_every_view_are_left_alone(scene):
    g, targets = scene
    far = g.select(torch.arange(10)).clone()
    far.means = far.means + torch.tensor([0.0, 0.0, -50.0])  # behind every camera
    m = _map(Gaussians.cat([g, far]))
    res = optimise(m, targets[:1], targets[0].T_world_camera[None], 2, OptimiserConfig())
    assert res.num_gaussians <= len(g)
    torch.testing.assert_close(m.view().means[len(g):], far.means)


def random_render_problem(n: int = 80, w: int = 24, h: int = 18) -> tuple[torch.Tensor, ...]:
    """Random float64 Gaussians in front of a 24x18 camera and random targets, far from the L1
    kink: means, quats, log_scales, opacity_logits, colors, Ks [1, 3, 3], rgb [1, h, w, 3], depth [1, h, w]."""
    gen = torch.Generator().manual_seed(0)
    means = torch.randn(n, 3, generator=gen, dtype=torch.float64) * 0.3 + torch.tensor([0.0, 0.0, 2.0], dtype=torch.float64)
    quats = torch.randn(n, 4, generator=gen, dtype=torch.float64)
    log_scales = torch.log(torch.rand(n, 3, generator=gen, dtype=torch.float64) * 0.1 + 0.05)
    opacity_logits = torch.randn(n, generator=gen, dtype=torch.float64)
    colors = torch.rand(n, 3, generator=gen, dtype=torch.float64)
    Ks = torch.tensor([[[22.0, 0.0, 12.0], [0.0, 22.0, 9.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    rgb = torch.rand(1, h, w, 3, generator=gen, dtype=torch.float64) * 2.0
    depth = torch.rand(1, h, w, generator=gen, dtype=torch.float64) * 4.0
    return means, quats, log_scales, opacity_logits, colors, Ks, rgb, depth


def assert_gradient_matches_central_differences(loss_of, x0: torch.Tensor, eps: float = 1e-6) -> None:
    """Autograd's d loss_of / dx at x0 [1, K] (float64) is not ~0 and matches central differences."""
    x = x0.detach().clone().requires_grad_(True)
    loss_of(x).backward()
    fd = torch.zeros(x0.shape[1], dtype=torch.float64)
    for k in range(x0.shape[1]):
        d = torch.zeros_like(x0)
        d[0, k] = eps
        with torch.no_grad():
            fd[k] = (loss_of(x0 + d) - loss_of(x0 - d)) / (2 * eps)
    assert x.grad.abs().max() > 1e-3
    torch.testing.assert_close(x.grad[0], fd, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("backend", ["reference", "cpu"])
def test_pose_gradient_matches_finite_differences(backend):
    """d loss / d xi through se3_exp, the renderer and the loss, in float64, vs central differences.

    Random Gaussians in front of the camera and random targets keep every residual away
    from the L1 kink, so the loss is smooth at the scale of the differences.
    """
    means, quats, log_scales, opacity_logits, colors, Ks, rgb, depth = random_render_problem()
    vm0 = se3_exp(torch.tensor([[0.02, -0.01, 0.03, 0.01, -0.02, 0.015]], dtype=torch.float64))
    depth[0, :3] = 0.0  # missing depth is ignored
    cfg = OptimiserConfig(render_backend=backend, ssim_weight=0.2)

    def loss_of(xi):
        return render_loss(means, quats, log_scales, opacity_logits, colors, xi, vm0, Ks, rgb, depth, cfg)

    assert_gradient_matches_central_differences(loss_of, torch.zeros(1, 6, dtype=torch.float64))


def test_apply_pose_corrections_moves_gaussians_with_their_frame(scene):
    g, targets = scene
    g = g.clone()
    g.quats = torch.randn(len(g), 4, generator=torch.Generator().manual_seed(1))
    g.measured = torch.arange(len(g)) % 2 == 0
    m = _map(g)
    f0, f1 = targets[0].index, targets[1].index
    T0, T1 = targets[0].T_world_camera, targets[1].T_world_camera
    D = se3_exp(torch.tensor([0.02, 0.0, -0.01, 0.0, 0.03, 0.0], dtype=torch.float64)).numpy()
    moved = apply_pose_corrections(m, {f0: T0, f1: T1}, {f0: T0, f1: D @ T1})
    sel = g.frame_id == f1
    assert moved == int(sel.sum()) > 0
    after = m.view()
    torch.testing.assert_close(after.means[~sel], g.means[~sel])
    torch.testing.assert_close(after.quats[~sel], g.quats[~sel])
    assert torch.equal(after.measured, g.measured)
    # Seen from the corrected camera, the corrected frame's Gaussians are where they were
    # seen from the old camera: same camera-frame centres and orientations.
    vm_new = invert_se3(torch.as_tensor(D @ T1))
    vm_old = invert_se3(torch.as_tensor(T1))
    p_new = after.means[sel].double() @ vm_new[:3, :3].T + vm_new[:3, 3]
    p_old = g.means[sel].double() @ vm_old[:3, :3].T + vm_old[:3, 3]
    torch.testing.assert_close(p_new, p_old, atol=2e-6, rtol=0)
    R_new = vm_new[:3, :3] @ quat_to_rotmat(after.quats[sel].double())
    R_old = vm_old[:3, :3] @ quat_to_rotmat(g.quats[sel].double())
    torch.testing.assert_close(R_new, R_old, atol=1e-5, rtol=0)
    # No change, no move.
    assert apply_pose_corrections(m, {f1: T1}, {f1: T1}) == 0
    with pytest.raises(TrackingError, match=f"frame {f1}"):
        apply_pose_corrections(m, {f1: T1}, {f1: np.full((4, 4), np.nan)})


def test_trigger_and_frame_selection():
    cfg = OptimiserConfig(top_k=2, trigger_translation_m=0.01, trigger_rotation_deg=0.5, history_frames=0)
    assert not needs_optimisation({3: (0.004, 0.1)}, cfg)
    assert needs_optimisation({3: (0.004, 0.1), 7: (0.02, 0.0)}, cfg)
    assert needs_optimisation({3: (0.0, 0.8)}, cfg)
    assert not needs_optimisation({3: (1.0, 10.0)}, dataclasses.replace(cfg, iterations=0))
    changes = {0: (0.001, 0.0), 10: (0.03, 0.1), 20: (0.002, 0.9), 30: (0.0, 0.01)}
    assert select_frames(changes, 42, cfg) == [10, 20, 42]
    # On demand, without corrections: the most recent keyframes plus the current frame.
    assert select_frames({}, 42, cfg, keyframe_indices=[0, 10, 20, 30, 42]) == [20, 30, 42]


def test_history_frames_replace_recent_keyframes_by_the_least_recently_optimised():
    cfg = OptimiserConfig(top_k=4, history_frames=2)
    kfs = [0, 10, 20, 30, 40, 50, 60]
    # Nothing optimised yet: the 2 most recent, then the oldest never-optimised ones.
    assert select_frames({}, 60, cfg, kfs, {}) == [0, 10, 40, 50, 60]
    # 20 was never optimised, 0 the longest ago, 10 more recently.
    assert select_frames({}, 60, cfg, kfs, {0: 1, 10: 2, 30: 2, 40: 3, 50: 3}) == [0, 20, 40, 50, 60]
    # Fewer keyframes than top_k: all of them.
    assert select_frames({}, 60, cfg, [0, 50, 60], {}) == [0, 50, 60]
    # All history: the least recently optimised ones only (50, never optimised, first).
    assert select_frames({}, 60, dataclasses.replace(cfg, history_frames=4), kfs, {0: 5, 10: 4, 20: 3, 30: 2, 40: 1}) == [20, 30, 40, 50, 60]
    # Corrections still rank by pose change.
    assert select_frames({10: (0.03, 0.0), 20: (0.0, 0.0)}, 60, cfg, kfs, {}) == [10, 20, 60]
    with pytest.raises(ConfigError, match="optimiser.history_frames"):
        optimise(GaussianMap(2, 0), [], np.zeros((0, 4, 4)), 1, OptimiserConfig(history_frames=-1))
    # More history frames than top_k: all top_k are history.
    assert select_frames({}, 60, OptimiserConfig(top_k=2, history_frames=3), kfs, {}) == [0, 10, 60]


def test_views_per_step_renders_a_cycling_subset_of_the_views(scene, monkeypatch):
    import gs4.render

    g, targets = scene
    views = [targets[0], targets[1], dataclasses.replace(targets[0], index=5)]
    xis = [PERTURBATIONS[0], PERTURBATIONS[1], [-v for v in PERTURBATIONS[1]]]  # three different poses
    T_bad = np.stack([_perturb(v.T_world_camera, xi) for v, xi in zip(views, xis)])
    rendered = []
    real = gs4.render.rasterize

    def counting(means, quats, scales, opacities, colors, viewmats, *args, **kwargs):
        rendered.append(viewmats.detach().clone())
        return real(means, quats, scales, opacities, colors, viewmats, *args, **kwargs)

    monkeypatch.setattr(gs4.render, "rasterize", counting)
    res = optimise(_map(g), views, T_bad, 3, OptimiserConfig(views_per_step=2))
    assert [v.shape[0] for v in rendered] == [2, 2, 2]
    # 3 steps of 2 views go round the 3 views twice: each is rendered in exactly two steps
    first = torch.cat(rendered)  # [6, 4, 4]
    start = invert_se3(torch.as_tensor(T_bad)).float()  # [3, 4, 4], the poses before any step
    nearest = (first[:, None] - start[None]).abs().amax(dim=(-1, -2)).argmin(dim=1)  # [6]: which view each render was
    assert sorted(nearest.tolist()) == [0, 0, 1, 1, 2, 2]
    assert nearest[0] != nearest[1]  # a step renders two different views
    assert all(not np.allclose(a, b) for a, b in zip(res.T_world_cameras, T_bad))  # every pose moved
    again = optimise(_map(g), views, T_bad, 3, OptimiserConfig(views_per_step=2))
    np.testing.assert_array_equal(res.T_world_cameras, again.T_world_cameras)  # seeded by the frame indices
    rendered.clear()
    optimise(_map(g), views, T_bad, 2, OptimiserConfig(views_per_step=5))  # more than the run has: all
    assert [v.shape[0] for v in rendered] == [3, 3]
    with pytest.raises(ConfigError, match="views_per_step"):
        optimise(_map(g), views, T_bad, 1, OptimiserConfig(views_per_step=-1))


def test_bad_input_is_refused(scene):
    g, targets = scene
    m = _map(g)
    T = targets[0].T_world_camera
    with pytest.raises(TrackingError, match="frame 0"):
        optimise(m, targets[:1], np.full((1, 4, 4), np.nan), 1, OptimiserConfig())
    with pytest.raises(TrackingError, match=r"\[2, 4, 4\]"):
        optimise(m, targets, T[None], 1, OptimiserConfig())
    with pytest.raises(ConfigError, match="iterations"):
        optimise(m, targets[:1], T[None], -1, OptimiserConfig())
    with pytest.raises(ConfigError, match="ssim_weight"):
        optimise(m, targets[:1], T[None], 1, OptimiserConfig(ssim_weight=2.0))
    torch.testing.assert_close(m.view().means, g.means)
    res = optimise(m, targets[:1], T[None], 0, OptimiserConfig())
    assert res.losses == [] and np.array_equal(res.T_world_cameras[0], T)


def test_downsampled_targets_are_block_means_seen_through_scaled_intrinsics():
    """downsample_targets: RGB block means, depth means over the valid pixels only, and
    intrinsics under which a point lands on the small pixel whose block holds its full-size
    pixel, at the block's centre."""
    from gs4.slam.optimiser import downsample_targets

    rng = np.random.default_rng(0)
    f = 3
    rgb = rng.random((13, 20, 3)).astype(np.float32)  # remainders of 1 row and 2 columns
    depth = (rng.random((13, 20)) + 0.5).astype(np.float32)
    depth[:3, :3] = 0.0  # a block without depth
    depth[3, 3] = 0.0  # a block with a hole
    K = np.array([[30.0, 0.5, 9.3], [0.0, 31.0, 6.1], [0.0, 0.0, 1.0]])
    rgb_s, depth_s, K_s = downsample_targets(rgb, depth, K, f)
    assert rgb_s.shape == (4, 6, 3) and depth_s.shape == (4, 6) and K_s.shape == (3, 3)
    blocks = rgb[:12, :18].reshape(4, 3, 6, 3, 3).mean(axis=(1, 3))
    np.testing.assert_allclose(rgb_s, blocks, atol=1e-6)
    assert depth_s[0, 0] == 0.0
    np.testing.assert_allclose(depth_s[1, 1], depth[3:6, 3:6].flatten()[1:].mean(), rtol=1e-6)
    np.testing.assert_allclose(depth_s[2, 3], depth[6:9, 9:12].mean(), rtol=1e-6)
    # a point at full-size pixel (f u' + 1, f v' + 1), the centre of block (u', v'), lands on (u', v')
    for u_s, v_s in [(0, 0), (4, 2), (5, 3)]:
        ray = np.linalg.solve(K, [f * u_s + 1.0, f * v_s + 1.0, 1.0])  # camera point at z = 1
        p = K_s @ ray
        np.testing.assert_allclose(p[:2] / p[2], [u_s, v_s], atol=1e-9)
    same = downsample_targets(rgb, depth, K, 1)
    assert same[0] is rgb and same[1] is depth and np.array_equal(same[2], K)


def test_loss_downsample_renders_the_loss_at_a_fraction_of_the_size(scene, monkeypatch):
    import gs4.render

    g, targets = scene
    sizes = []
    real = gs4.render.rasterize

    def recording(*args, **kwargs):
        sizes.append(args[7:9])
        return real(*args, **kwargs)

    monkeypatch.setattr(gs4.render, "rasterize", recording)
    T = np.stack([_perturb(t.T_world_camera, PERTURBATIONS[0]) for t in targets])
    for factor in (1, 2, 4):
        res = optimise(_map(g), targets, T, 2, OptimiserConfig(loss_downsample=factor))
        assert res.losses[-1] < res.losses[0]
    assert sizes == [(W, H)] * 2 + [(W // 2, H // 2)] * 2 + [(W // 4, H // 4)] * 2
    with pytest.raises(ConfigError, match="loss_downsample"):
        OptimiserConfig(loss_downsample=0)


def test_a_small_render_with_the_loss_dilation_matches_the_block_mean_of_the_full_render():
    """loss_eps2d: rendered at half size with it, a map of small Gaussians (0.5-2 px) looks
    like its full-size render averaged over 2x2 blocks, much closer than with the full-size 0.3."""
    from gs4.slam.optimiser import downsample_targets, loss_eps2d

    assert loss_eps2d(1) == pytest.approx(0.3)
    gen = torch.Generator().manual_seed(3)
    n, w, h, fx = 400, 64, 48, 60.0
    means = torch.rand(n, 3, generator=gen) * torch.tensor([2.0, 1.5, 0.0]) - torch.tensor([1.0, 0.75, -2.0])
    scales = (torch.rand(n, 3, generator=gen) * 1.5 + 0.5) * 2.0 / fx  # 0.5-2 px at z = 2
    quats = torch.randn(n, 4, generator=gen)
    opac = torch.rand(n, generator=gen) * 0.8 + 0.1
    cols = torch.rand(n, 3, generator=gen)
    K = np.array([[fx, 0.0, (w - 1) / 2], [0.0, fx, (h - 1) / 2], [0.0, 0.0, 1.0]])
    vm = torch.eye(4)[None]
    full, _, _ = rasterize(means, quats, scales, opac, cols, vm, torch.as_tensor(K).float()[None], w, h, K_convention="opencv")
    target, _, K_s = downsample_targets(full[0].numpy(), np.ones((h, w), np.float32), K, 2)
    errors = {}
    for eps in (0.3, loss_eps2d(2)):
        small, _, _ = rasterize(means, quats, scales, opac, cols, vm, torch.as_tensor(K_s).float()[None], w // 2, h // 2,
                                K_convention="opencv", eps2d=eps)
        errors[eps] = float((small[0] - torch.as_tensor(target)).abs().mean())
    assert errors[loss_eps2d(2)] < 0.6 * errors[0.3], errors
