"""The few-iteration joint Gaussian-pose optimisation that follows pose corrections.

When tracking (loop closure / pose graph) moves keyframe poses by more than a threshold, or
when the user asks for it, GS4 takes the top-k frames by pose change plus the current
frame, renders the map in those k views in one batched call (RGB + depth, no semantics),
and takes N (1-5) Adam steps on all map Gaussian parameters (means, colours, log-scales,
rotations, opacity logits) and on one se(3) increment per pose, minimising

    L = 1.0 * ((1 - 0.2) * L1 + 0.2 * (1 - SSIM)) + 1.0 * depth L1 (valid depth only).

Pose parameterisation: ``T_camera_world = se3_exp(xi) @ T0_camera_world`` with ``xi =
(rho, omega)`` [V, 6] (translation first) a leaf tensor, i.e. an increment in the camera
frame (well conditioned however far the camera is from the world origin). Each view's
exposure (gain and bias per channel, :mod:`gs4.slam.exposure`) is applied to its render
and optimised too (``lr_exposure``; 0 keeps them). The optimised
Gaussians are written back into the :class:`~gs4.gaussians.GaussianMap` (``update`` of
the rows that were optimised) and the refined ``T_world_camera`` are returned for the
tracker (:meth:`gs4.slam.tracking.Tracker.apply_refined_poses`). "Gaussian-only" mode
(``optimise_poses=False``) keeps the poses fixed, for the paper's ablation.

:func:`apply_pose_corrections` moves each Gaussian rigidly with the pose correction of
the frame that created it (``Gaussians.frame_id``): the cheap, exact part of keeping the
map consistent after a loop closure, to run before the few optimisation steps.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import torch

from gs4.camera import invert_se3, is_rigid, quat_multiply, rotmat_to_quat, se3_exp
from gs4.data.frame import Frame
from gs4.errors import ConfigError, TrackingError
from gs4.gaussians import GaussianMap, Gaussians

__all__ = [
    "OptimiserConfig",
    "OptimiseResult",
    "optimise",
    "optimisation_loss",
    "render_loss",
    "downsample_targets",
    "loss_eps2d",
    "needs_optimisation",
    "select_frames",
    "apply_pose_corrections",
]


@dataclass
class OptimiserConfig:
    """Settings of the few-iteration optimisation (``optimiser:`` in the system config)."""

    #: Optimiser steps per triggered run (the paper uses 1-5; 0 switches the step off).
    iterations: int = 1
    #: Frames taken by pose change (the current frame is added on top).
    top_k: int = 6
    #: When no keyframe was corrected (a keyframe's run, the on-demand button), this many of
    #: the ``top_k`` frames (at most all of them) are the keyframes optimised least recently
    #: (never optimised first, then the longest ago) instead of the most recent ones, so
    #: that older views are not forgotten while the map changes for the newer ones.
    history_frames: int = 3
    #: Run when a keyframe was corrected by more than either threshold. 1 cm is ~1.3 px
    #: at 2 m for a 320x240 camera (fx ~ 260); 0.5 degrees is ~2 px of image motion.
    trigger_translation_m: float = 0.01
    trigger_rotation_deg: float = 0.5
    #: Loss weights: rgb_weight * ((1 - ssim_weight) * L1 + ssim_weight * (1 - SSIM)) + depth_weight * depth L1.
    rgb_weight: float = 1.0
    ssim_weight: float = 0.2
    depth_weight: float = 1.0
    #: Views rendered per step (0: every view of the run). With fewer than the run's views,
    #: step t renders views t*n .. t*n+n-1 (cyclically) of one random order of them, seeded by
    #: the run's frame indices: every view gets about iterations * n / V steps, at n / V of
    #: the cost per step.
    views_per_step: int = 0
    #: The loss is rendered at 1 / loss_downsample of the frames' size (intrinsics scaled):
    #: the targets are the means over loss_downsample x loss_downsample pixel blocks (depth
    #: over the block's valid pixels), and the render is blurred as a full-size render averaged
    #: over those blocks would be (:func:`loss_eps2d`), so each Gaussian is fitted at the
    #: footprint it has at full size. The renderer's pixel work and the SSIM fall with the
    #: square of the factor. 1 = full size.
    loss_downsample: int = 2
    #: Joint Gaussian-pose optimisation (False: Gaussian-only, the ablation).
    optimise_poses: bool = True
    #: Adam learning rates per parameter group (pose translation in metres, rotation in
    #: radians per step). The Gaussians' are 3 x 3DGS's values: those are tuned for 30k
    #: steps, a run here takes 1-5.
    lr_means: float = 4.8e-4
    lr_colors: float = 7.5e-3
    lr_log_scales: float = 1.5e-2
    lr_quats: float = 3e-3
    lr_opacity_logits: float = 0.15
    lr_pose_translation: float = 5e-4
    lr_pose_rotation: float = 5e-4
    #: Views' exposures (gains and biases; 0: fixed at what the caller gives).
    lr_exposure: float = 1e-3
    #: Only Gaussians whose centre projects into at least one of the views (with this
    #: margin, a fraction of the image size) are optimised; the rest cannot get a gradient.
    cull_margin: float = 0.15
    near_plane: float = 0.01
    render_backend: Literal["auto", "cpu", "cuda", "reference"] = "auto"

    def __post_init__(self) -> None:
        if self.iterations < 0:
            raise ConfigError(f"optimiser.iterations: must be >= 0, got {self.iterations}")
        if self.top_k < 0:
            raise ConfigError(f"optimiser.top_k: must be >= 0, got {self.top_k}")
        if self.loss_downsample < 1:
            raise ConfigError(f"optimiser.loss_downsample: must be >= 1 (1 = full size), got {self.loss_downsample}")
        if self.views_per_step < 0:
            raise ConfigError(f"optimiser.views_per_step: must be >= 0 (0 = every view), got {self.views_per_step}")
        if self.history_frames < 0:
            raise ConfigError(f"optimiser.history_frames: must be >= 0, got {self.history_frames}")
        if not 0.0 <= self.ssim_weight <= 1.0:
            raise ConfigError(f"optimiser.ssim_weight: must lie in [0, 1], got {self.ssim_weight}")
        for name in ("rgb_weight", "depth_weight", "trigger_translation_m", "trigger_rotation_deg", "cull_margin", "near_plane",
                     "lr_means", "lr_colors", "lr_log_scales", "lr_quats", "lr_opacity_logits", "lr_pose_translation", "lr_pose_rotation", "lr_exposure"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"optimiser.{name}: must be >= 0, got {getattr(self, name)}")


@dataclass
class OptimiseResult:
    """Outcome of :func:`optimise`.

    T_world_cameras [V, 4, 4] float64: refined poses (the inputs when poses are fixed);
    losses: the loss at each iteration, before its step; ``num_gaussians``: how many map
    rows were optimised (and written back); ``touched_frame_ids`` [T] int64: the creating
    frames of those rows (what a viewer must re-send); exposures [V, 6] float64: the views'
    refined exposures (the inputs when they are fixed).
    """

    T_world_cameras: np.ndarray
    losses: list[float]
    timings: dict[str, float] = field(default_factory=dict)
    num_gaussians: int = 0
    frame_indices: list[int] = field(default_factory=list)
    touched_frame_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    exposures: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


def optimisation_loss(
    render_rgb: torch.Tensor,  # [V, H, W, 3]
    render_depth: torch.Tensor,  # [V, H, W]
    rgb: torch.Tensor,  # [V, H, W, 3]
    depth: torch.Tensor,  # [V, H, W] metres, 0 = missing
    config: OptimiserConfig,
) -> torch.Tensor:
    """rgb_weight * ((1 - s) * L1 + s * (1 - SSIM)) + depth_weight * depth L1 over valid depth. Returns a 0-dim tensor."""
    from gs4.metrics import ssim

    assert render_rgb.shape == rgb.shape and render_rgb.shape[-1] == 3, (render_rgb.shape, rgb.shape)
    assert render_depth.shape == depth.shape == rgb.shape[:-1], (render_depth.shape, depth.shape)
    l1 = (render_rgb - rgb).abs().mean()
    s = config.ssim_weight
    photometric = (1.0 - s) * l1
    if s > 0:
        photometric = photometric + s * (1.0 - ssim(render_rgb, rgb, padding="same").mean())
    valid = (depth > 0).to(render_depth.dtype)
    depth_term = ((render_depth - depth).abs() * valid).sum() / valid.sum().clamp_min(1.0)
    return config.rgb_weight * photometric + config.depth_weight * depth_term


def render_loss(
    means: torch.Tensor,  # [N, 3]
    quats: torch.Tensor,  # [N, 4] wxyz
    log_scales: torch.Tensor,  # [N, 3]
    opacity_logits: torch.Tensor,  # [N]
    colors: torch.Tensor,  # [N, 3]
    xi: torch.Tensor,  # [V, 6] se(3) increments (rho, omega), camera frame
    viewmats0: torch.Tensor,  # [V, 4, 4] T_camera_world before the increment
    Ks: torch.Tensor,  # [V, 3, 3] OpenCV intrinsics (pixel u's centre at u)
    rgb: torch.Tensor,  # [V, H, W, 3]
    depth: torch.Tensor,  # [V, H, W]
    config: OptimiserConfig,
    eps2d: float | None = None,
    exposure: torch.Tensor | None = None,  # [V, 6] gain r, g, b, bias r, g, b
) -> torch.Tensor:
    """Render the Gaussians at ``se3_exp(xi) @ viewmats0`` (one batched call, 2D dilation
    ``eps2d`` px^2, None: the renderer's 0.3), through each view's exposure (None: as the map
    is) and return :func:`optimisation_loss`."""
    from gs4.render import rasterize
    from gs4.render.projection import EPS2D
    from gs4.slam.exposure import apply_exposure

    v, h, w, _ = rgb.shape
    assert xi.shape == (v, 6) and viewmats0.shape == (v, 4, 4) and Ks.shape == (v, 3, 3), (xi.shape, viewmats0.shape, Ks.shape)
    viewmats = (se3_exp(xi.to(viewmats0.dtype)) @ viewmats0).to(means.dtype)  # [V, 4, 4]
    out_rgb, out_alpha, out_depth = rasterize(
        means, quats, torch.exp(log_scales), torch.sigmoid(opacity_logits), colors, viewmats, Ks.to(means.dtype), w, h,
        near_plane=config.near_plane, backend=config.render_backend, K_convention="opencv", eps2d=EPS2D if eps2d is None else eps2d,
    )
    if exposure is not None:
        assert exposure.shape == (v, 6), exposure.shape
        out_rgb = apply_exposure(out_rgb, out_alpha, exposure)
    return optimisation_loss(out_rgb, out_depth[..., 0], rgb.to(means.dtype), depth.to(means.dtype), config)


def downsample_targets(
    rgb: np.ndarray,  # [H, W, 3]
    depth: np.ndarray,  # [H, W] metres, 0 = missing
    K: np.ndarray,  # [3, 3] OpenCV intrinsics (pixel u's centre at u)
    factor: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One view's loss targets and intrinsics at 1 / factor of the size.

    Returns rgb [H', W', 3] float32 (the mean over each factor x factor block), depth [H', W']
    float32 (the mean over the block's valid pixels, 0 where it has none) and K [3, 3], with
    H' = H // factor, W' = W // factor (a remainder of rows / columns at the bottom / right is
    left out). Small pixel u' covers full pixels f u' .. f u' + f - 1, whose centre is at
    f u' + (f - 1) / 2, so fx' = fx / f and cx' = (cx - (f - 1) / 2) / f (likewise y).
    """
    import cv2

    h, w = depth.shape
    assert rgb.shape == (h, w, 3) and np.shape(K) == (3, 3), (rgb.shape, depth.shape, np.shape(K))
    f = int(factor)
    assert f >= 1 and h >= f and w >= f, (factor, h, w)
    K_s = np.array(K, dtype=np.float64)
    if f == 1:
        return rgb.astype(np.float32, copy=False), depth.astype(np.float32, copy=False), K_s
    h2, w2 = h // f, w // f

    def area(x: np.ndarray) -> np.ndarray:  # block means (OpenCV's area resize at a whole factor)
        return cv2.resize(np.ascontiguousarray(x[: h2 * f, : w2 * f], dtype=np.float32), (w2, h2), interpolation=cv2.INTER_AREA)

    valid = (depth > 0).astype(np.float32)
    share = area(valid)
    depth_s = np.where(share > 0, area(depth * valid) / np.maximum(share, 1e-12), 0.0).astype(np.float32)
    K_s[:2, :2] /= f
    K_s[:2, 2] = (K_s[:2, 2] - 0.5 * (f - 1)) / f
    return area(rgb), depth_s, K_s


def loss_eps2d(factor: int) -> float:
    """The 2D dilation (px^2 of the small image) under which a render at 1 / factor of the
    size matches the full-size render (dilated by the renderer's 0.3 px^2) averaged over
    factor x factor blocks: the block mean adds the variance of a uniform over factor pixel
    centres, (factor^2 - 1) / 12 full-size px^2, and a full-size px^2 is 1 / factor^2 of a
    small one. factor 1 gives 0.3."""
    from gs4.render.projection import EPS2D

    f2 = float(factor) ** 2
    return (EPS2D + (f2 - 1.0) / 12.0) / f2


def needs_optimisation(correction_sizes: dict[int, tuple[float, float]], config: OptimiserConfig) -> bool:
    """Whether a step's pose corrections (frame -> (metres, degrees)) call for the optimisation."""
    if config.iterations <= 0:
        return False
    return any(dt > config.trigger_translation_m or dr > config.trigger_rotation_deg for dt, dr in correction_sizes.values())


def select_frames(
    pose_changes: dict[int, tuple[float, float]],
    current_index: int,
    config: OptimiserConfig,
    keyframe_indices: list[int] | None = None,
    last_optimised: dict[int, int] | None = None,
) -> list[int]:
    """Frame indices to optimise: the top-k by pose change, plus the current frame.

    pose_changes: frame index -> (translation m, rotation deg) of the latest correction
    (score = translation / trigger_translation_m + rotation / trigger_rotation_deg). When it
    is empty (a keyframe's run, the on-demand button), the k most recent keyframes are taken
    instead, ``history_frames`` of them replaced by the keyframes optimised least recently:
    last_optimised maps frame index -> the number of the last run that optimised it (keyframes
    missing from it were never optimised and come first, oldest first).
    Returns a sorted list without duplicates.
    """
    k = config.top_k
    tt = max(config.trigger_translation_m, 1e-9)
    tr = max(config.trigger_rotation_deg, 1e-9)
    if pose_changes:
        ranked = sorted(pose_changes, key=lambda i: -(pose_changes[i][0] / tt + pose_changes[i][1] / tr))
        chosen = ranked[:k]
    else:
        recent = [i for i in (keyframe_indices or []) if i != current_index]
        n_recent = k - min(config.history_frames, k)
        chosen = recent[-n_recent:] if n_recent > 0 else []
        older = [i for i in recent if i not in chosen]
        runs = last_optimised or {}
        older.sort(key=lambda i: (runs.get(i, -1), i))
        chosen = chosen + older[: k - len(chosen)]
    return sorted(set(chosen) | {int(current_index)})


def _check_poses(T_world_cameras: np.ndarray | torch.Tensor, frames: list[Frame]) -> np.ndarray:
    T = np.asarray(T_world_cameras.detach().cpu() if isinstance(T_world_cameras, torch.Tensor) else T_world_cameras, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or T.shape[0] != len(frames):
        raise TrackingError(f"optimise: T_world_cameras must have shape [{len(frames)}, 4, 4] (one per frame), got {list(T.shape)}")
    for v in range(T.shape[0]):
        if not is_rigid(T[v]):
            raise TrackingError(f"optimise: frame {frames[v].index}: T_world_camera is not a finite rigid transform: {np.array2string(T[v], precision=4)}")
    return T


class _PoseAdam:
    """Adam whose second moment is shared by the three coordinates of each vector.

    params: tensors [V, 3] (translation rho, rotation omega), one learning rate each. Plain
    Adam normalises every coordinate on its own, so its first steps move each coordinate by
    about lr whatever its gradient (a sign step), which throws a nearly right rotation off
    in a few-iteration run; sharing the normaliser over each 3-vector keeps the gradient's
    direction and still makes the step length about lr.
    """

    def __init__(self, params: list[torch.Tensor], lrs: list[float], betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-15) -> None:
        self.params, self.lrs, self.betas, self.eps = params, lrs, betas, eps
        self.m = [torch.zeros_like(p) for p in params]
        self.v = [torch.zeros(p.shape[:-1] + (1,), dtype=p.dtype, device=p.device) for p in params]
        self.t = 0

    @torch.no_grad()
    def step(self) -> None:
        self.t += 1
        b1, b2 = self.betas
        for p, lr, m, v in zip(self.params, self.lrs, self.m, self.v):
            if p.grad is None:
                continue
            g = p.grad
            m.mul_(b1).add_(g, alpha=1 - b1)
            v.mul_(b2).add_((g * g).mean(dim=-1, keepdim=True), alpha=1 - b2)
            m_hat = m / (1 - b1**self.t)
            v_hat = v / (1 - b2**self.t)
            p.sub_(lr * m_hat / (v_hat.sqrt() + self.eps))


def _cull(means: torch.Tensor, Ks: torch.Tensor, viewmats: torch.Tensor, width: int, height: int, config: OptimiserConfig) -> torch.Tensor:
    """Rows whose centre projects into any view (with a margin). means [N, 3]; Ks [V, 3, 3]; viewmats [V, 4, 4]. Returns [M] int64."""
    p = means[None] @ viewmats[:, :3, :3].transpose(1, 2) + viewmats[:, None, :3, 3]  # [V, N, 3]
    z = p[..., 2]
    zs = z.clamp_min(1e-6)
    u = Ks[:, None, 0, 0] * p[..., 0] / zs + Ks[:, None, 0, 2]
    v = Ks[:, None, 1, 1] * p[..., 1] / zs + Ks[:, None, 1, 2]
    mu, mv = config.cull_margin * width, config.cull_margin * height
    inside = (z > config.near_plane) & (u > -mu) & (u < width + mu) & (v > -mv) & (v < height + mv)
    return torch.nonzero(inside.any(dim=0), as_tuple=False)[:, 0]


def optimise(
    gaussian_map: GaussianMap,
    frames: list[Frame],
    T_world_cameras: np.ndarray | torch.Tensor,  # [V, 4, 4]
    iterations: int,
    config: OptimiserConfig,
    optimise_poses: bool | None = None,
    exposures: np.ndarray | None = None,  # [V, 6]
) -> OptimiseResult:
    """Take ``iterations`` Adam steps on the map's Gaussians (and the V poses and exposures) against ``frames``.

    frames: V frames of one resolution (their rgb / depth are the targets, their K the
    intrinsics); T_world_cameras [V, 4, 4] the current pose estimates; optimise_poses:
    None takes ``config.optimise_poses``; exposures: the views' exposures [V, 6] (gain r,
    g, b, bias r, g, b; :mod:`gs4.slam.exposure`), None: every view as the map is. The map
    rows that can be seen are updated in place (colours clamped to [0, 1], quaternions
    renormalised).
    """
    from gs4.slam.exposure import BIAS_RANGE, GAIN_RANGE, IDENTITY, check_exposure

    t_start = time.perf_counter()
    if not frames:
        raise TrackingError("optimise: no frames given")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 0:
        raise ConfigError(f"optimise: iterations must be a non-negative integer, got {iterations!r}")
    joint = config.optimise_poses if optimise_poses is None else bool(optimise_poses)
    h, w = frames[0].height, frames[0].width
    for f in frames:
        if (f.height, f.width) != (h, w):
            raise TrackingError(f"optimise: frame {f.index} is {f.width}x{f.height}, frame {frames[0].index} is {w}x{h}; all views need one size")
    T0 = _check_poses(T_world_cameras, frames)
    indices = [int(f.index) for f in frames]
    if exposures is None:
        E0 = np.tile(IDENTITY, (len(frames), 1))
    else:
        E0 = np.asarray(exposures, dtype=np.float64)
        if E0.shape != (len(frames), 6):
            raise TrackingError(f"optimise: exposures must have shape [{len(frames)}, 6] (one per frame), got {list(E0.shape)}")
        for v in range(len(frames)):
            try:
                check_exposure(E0[v], f"optimise: frame {frames[v].index}: exposure")
            except ValueError as exc:
                raise TrackingError(str(exc)) from exc
    timings: dict[str, float] = {"render": 0.0, "backward": 0.0, "step": 0.0}
    if iterations == 0 or len(gaussian_map) == 0:
        timings["total"] = time.perf_counter() - t_start
        return OptimiseResult(T0.copy(), [], timings, 0, indices, exposures=E0.copy())

    device = gaussian_map.device
    factor = config.loss_downsample if min(h, w) >= config.loss_downsample else 1
    targets = [downsample_targets(f.rgb, np.where(np.isfinite(f.depth), f.depth, 0.0), f.K, factor) for f in frames]
    rgb = torch.as_tensor(np.stack([t[0] for t in targets]), device=device)  # [V, H, W, 3] at the loss's size
    depth = torch.as_tensor(np.stack([t[1] for t in targets]), dtype=torch.float32, device=device)
    Ks = torch.as_tensor(np.stack([t[2] for t in targets]), dtype=torch.float32, device=device)  # [V, 3, 3] OpenCV
    h, w = rgb.shape[1], rgb.shape[2]
    eps2d = loss_eps2d(factor)
    viewmats0 = invert_se3(torch.as_tensor(T0, dtype=torch.float64, device=device))  # [V, 4, 4]

    g = gaussian_map.view()
    rows = _cull(g.means, Ks, viewmats0.float(), w, h, config)
    if rows.numel() == 0:
        timings["total"] = time.perf_counter() - t_start
        return OptimiseResult(T0.copy(), [], timings, 0, indices, exposures=E0.copy())
    sub = g.select(rows)
    means = sub.means.detach().clone().requires_grad_(True)
    log_scales = sub.log_scales.detach().clone().requires_grad_(True)
    quats = sub.quats.detach().clone().requires_grad_(True)
    opacity_logits = sub.opacity_logits.detach().clone().requires_grad_(True)
    colors = sub.colors.detach().clone().requires_grad_(True)
    groups = [
        {"params": [means], "lr": config.lr_means},
        {"params": [colors], "lr": config.lr_colors},
        {"params": [log_scales], "lr": config.lr_log_scales},
        {"params": [quats], "lr": config.lr_quats},
        {"params": [opacity_logits], "lr": config.lr_opacity_logits},
    ]
    n_views = len(frames)
    rho = torch.zeros(n_views, 3, dtype=torch.float64, device=device, requires_grad=joint)
    omega = torch.zeros(n_views, 3, dtype=torch.float64, device=device, requires_grad=joint)
    # Exposures enter only when the caller gave them: without, the loss is the plain one.
    expo = None
    if exposures is not None:
        expo = torch.as_tensor(E0, dtype=torch.float32, device=device).requires_grad_(config.lr_exposure > 0)
        if config.lr_exposure > 0:
            groups.append({"params": [expo], "lr": config.lr_exposure})
    opt = torch.optim.Adam(groups, eps=1e-15)
    pose_opt = _PoseAdam([rho, omega], [config.lr_pose_translation, config.lr_pose_rotation]) if joint else None

    n_step = config.views_per_step
    subset = 0 < n_step < n_views
    if subset:
        seed = zlib.crc32(np.asarray(indices, np.int64).tobytes())
        order = torch.randperm(n_views, generator=torch.Generator().manual_seed(seed)).to(device)

    losses: list[float] = []
    for it in range(int(iterations)):
        t0 = time.perf_counter()
        sel = order[(torch.arange(n_step, device=device) + it * n_step) % n_views] if subset else slice(None)  # [n_step] or all
        xi = torch.cat([rho, omega], dim=1)[sel]  # [n_step or V, 6]
        loss = render_loss(means, quats, log_scales, opacity_logits, colors, xi, viewmats0[sel], Ks[sel], rgb[sel], depth[sel], config, eps2d,
                           None if expo is None else expo[sel])
        t1 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        rho.grad = omega.grad = None
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        if pose_opt is not None:
            pose_opt.step()
        timings["render"] += t1 - t0
        timings["backward"] += t2 - t1
        timings["step"] += time.perf_counter() - t2
        losses.append(float(loss.detach()))
        if not np.isfinite(losses[-1]):
            raise TrackingError(f"optimise: the loss became non-finite ({losses[-1]}) over frames {indices}; the map was left unchanged")

    with torch.no_grad():
        q = quats / quats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        new = Gaussians(
            means=means.detach(),
            log_scales=log_scales.detach(),
            quats=q,
            opacity_logits=opacity_logits.detach(),
            colors=colors.detach().clamp(0.0, 1.0),
            sem_logits=sub.sem_logits,
            features=sub.features,
            refine_count=sub.refine_count,
            frame_id=sub.frame_id,
            measured=sub.measured,
        )
        finite = all(torch.isfinite(getattr(new, n)).all() for n in ("means", "log_scales", "quats", "opacity_logits", "colors"))
        T_new = invert_se3(se3_exp(torch.cat([rho, omega], dim=1)) @ viewmats0).cpu().numpy()
        E_new = expo.detach().double().cpu().numpy() if expo is not None and config.lr_exposure > 0 else E0.copy()
        E_new[:, :3] = np.clip(E_new[:, :3], *GAIN_RANGE)
        E_new[:, 3:] = np.clip(E_new[:, 3:], *BIAS_RANGE)
        if not finite or not np.isfinite(E_new).all() or not all(is_rigid(T) for T in T_new):
            raise TrackingError(f"optimise: the optimised Gaussians or poses of frames {indices} are not finite; the map was left unchanged")
        gaussian_map.update(rows, new)
    timings["total"] = time.perf_counter() - t_start
    touched = torch.unique(sub.frame_id).cpu().numpy().astype(np.int64)
    return OptimiseResult(T_new if joint else T0.copy(), losses, timings, int(rows.numel()), indices, touched, E_new)


def apply_pose_corrections(
    gaussian_map: GaussianMap,
    T_before: dict[int, np.ndarray],
    T_after: dict[int, np.ndarray],
    min_translation_m: float = 1e-5,
    min_rotation_deg: float = 1e-3,
) -> int:
    """Move every Gaussian rigidly with the pose correction of the frame that created it.

    T_before / T_after: frame index -> T_world_camera [4, 4] before and after a correction
    (e.g. the tracker's trajectory before and after a pose-graph solve). Gaussians whose
    ``frame_id`` moved by more than the thresholds get ``mu <- D mu``, ``q <- q_D * q`` with
    ``D = T_after @ inv(T_before)``. Returns the number of Gaussians moved.
    """
    moved_frames, deltas = [], []
    for i, Ta in T_after.items():
        Tb = T_before.get(i)
        if Tb is None:
            continue
        Ta = np.asarray(Ta, dtype=np.float64)
        Tb = np.asarray(Tb, dtype=np.float64)
        if not (is_rigid(Ta) and is_rigid(Tb)):
            raise TrackingError(f"apply_pose_corrections: frame {i}: poses must be finite rigid transforms")
        D = Ta @ np.linalg.inv(Tb)
        dt = float(np.linalg.norm(D[:3, 3]))
        dr = float(np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0))))
        if dt > min_translation_m or dr > min_rotation_deg:
            moved_frames.append(int(i))
            deltas.append(D)
    n = len(gaussian_map)
    if not moved_frames or n == 0:
        return 0
    g = gaussian_map.view()
    device = gaussian_map.device
    ids = torch.as_tensor(moved_frames, dtype=torch.int64, device=device)
    order = torch.argsort(ids)
    ids_sorted = ids[order]
    pos = torch.searchsorted(ids_sorted, g.frame_id).clamp_max(len(moved_frames) - 1)
    hit = ids_sorted[pos] == g.frame_id
    rows = torch.nonzero(hit, as_tuple=False)[:, 0]
    if rows.numel() == 0:
        return 0
    D_all = torch.as_tensor(np.stack(deltas), dtype=torch.float32, device=device)[order]  # [F, 4, 4]
    D = D_all[pos[rows]]  # [M, 4, 4]
    sub = g.select(rows)
    means = (D[:, :3, :3] @ sub.means[:, :, None])[:, :, 0] + D[:, :3, 3]
    quats = quat_multiply(rotmat_to_quat(D[:, :3, :3]), sub.quats)
    gaussian_map.update(rows, replace(sub, means=means, quats=quats))
    return int(rows.numel())
