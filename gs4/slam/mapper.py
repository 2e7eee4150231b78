"""Mapping: covisibility insertion, refinement and pruning.

Once per frame, after prediction, :meth:`Mapper.integrate` (the predicted colours first
brought to the map's exposure when the frame was recorded at another, :mod:`gs4.slam.exposure`):

1. **Covisibility.** Renders the map's silhouette (accumulated alpha) and depth at the
   frame. A predicted Gaussian is inserted when the silhouette at its token pixel is below
   ``silhouette_threshold`` OR its depth lies clearly in front of the map's depth there
   (by more than ``depth_margin + depth_margin_relative * map_depth``). The token pixel is
   found by projecting the Gaussian's centre with K and the pose (no extra field needed).
   A frame with no predictions (a non-keyframe) and refinement off skips the render: nothing
   would read it.
2. **Refinement.** The map Gaussians visible in the frame (projecting inside the image,
   in front of the camera and not behind the observed surface by more than
   ``visibility_margin``) that are not frozen (``refine_count < max_refinements``),
   together with the inserted ones (and, as attention context only, the frame's other
   predictions), go through the Gaussian Refinement Network; their
   colours, scales, rotations, opacities and features are written back in place and their
   ``refine_count`` goes up by one.
3. **Pruning.** Gaussians whose opacity is below ``prune_opacity`` (the paper's 0.005) are
   removed.

The map is a :class:`~gs4.gaussians.GaussianMap` (amortised growth, in-place compaction),
so a frame never copies the whole map. The selection rules are plain functions shared
with the refiner's training loop (:mod:`gs4.train.refiner`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F_nn

from gs4.camera import invert_se3, project_points
from gs4.data.frame import Frame, scale_intrinsics
from gs4.errors import ConfigError, DataError
from gs4.gaussians import GaussianMap, Gaussians
from gs4.models.refiner import GaussianRefinementNetwork
from gs4.render import rasterize
from gs4.slam.exposure import check_exposure, to_map_colours

__all__ = [
    "MapperConfig",
    "MapUpdate",
    "Mapper",
    "render_silhouette",
    "token_pixels",
    "insertion_mask",
    "visible_mask",
    "prune_mask",
]


@dataclass
class MapperConfig:
    """Settings of covisibility insertion, refinement and pruning."""

    silhouette_threshold: float = 0.5  # a token pixel with map alpha below this is unmapped
    depth_margin: float = 0.05  # metres: new depth this far in front of the map's is new surface
    depth_margin_relative: float = 0.03  # plus this fraction of the map depth (sensor noise grows with depth)
    visibility_margin: float = 0.05  # metres behind the observed surface a map Gaussian still counts as visible
    prune_opacity: float = 0.005  # prune Gaussians whose opacity is below this (0: keep every one)
    max_refinements: int = 8  # U: a Gaussian refined this many times is frozen
    covisibility_downsample: int = 2  # render the silhouette at 1/this resolution (1 = full)
    #: Give the refiner the frame's predictions over already-mapped pixels as attention
    #: context (not inserted): the map Gaussians there then see the new observation.
    refine_context: bool = True
    near_plane: float = 0.01
    render_backend: Literal["auto", "cpu", "cuda", "reference"] = "auto"

    def __post_init__(self) -> None:
        if not 0.0 < self.silhouette_threshold <= 1.0:
            raise ConfigError(f"MapperConfig.silhouette_threshold: expected a value in (0, 1], got {self.silhouette_threshold}")
        if self.max_refinements < 1:
            raise ConfigError(f"MapperConfig.max_refinements: expected >= 1, got {self.max_refinements}")
        if self.covisibility_downsample < 1:
            raise ConfigError(f"MapperConfig.covisibility_downsample: expected >= 1, got {self.covisibility_downsample}")
        if not 0.0 <= self.prune_opacity < 1.0:
            raise ConfigError(f"MapperConfig.prune_opacity: expected a value in [0, 1), got {self.prune_opacity}")
        for name in ("depth_margin", "depth_margin_relative", "visibility_margin", "near_plane"):
            if getattr(self, name) < 0:
                raise ConfigError(f"MapperConfig.{name}: expected >= 0, got {getattr(self, name)}")


@dataclass
class MapUpdate:
    """What one :meth:`Mapper.integrate` call changed."""

    added: int
    refined: int
    pruned: int
    touched_frame_ids: np.ndarray  # [T] int64 creating-frame ids of every Gaussian added, changed or removed
    #: [H, W] float32 map alpha at the frame before insertion; None when the frame had nothing
    #: to insert or refine (no prediction, refinement off), so the map was not rendered.
    silhouette: np.ndarray | None
    timings: dict[str, float] = field(default_factory=dict)  # covisibility, insertion, refinement, pruning (s)


# -- selection rules (shared with training) --------------------------------------------


def render_silhouette(
    g: Gaussians, K: torch.Tensor, T_world_camera: torch.Tensor, width: int, height: int, config: MapperConfig
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map silhouette and depth at a view.

    g: N Gaussians; K: [3, 3]; T_world_camera: [4, 4]. Rendered at 1/covisibility_downsample
    resolution and brought back to full size (nearest). Returns alpha [H, W] and map depth
    [H, W] (composited z divided by alpha; 0 where alpha < 1e-3).
    """
    assert K.shape == (3, 3) and T_world_camera.shape == (4, 4), (K.shape, T_world_camera.shape)
    dev = g.means.device
    if len(g) == 0:
        z = torch.zeros(height, width, device=dev)
        return z, z.clone()
    s = config.covisibility_downsample
    w_s, h_s = max(1, width // s), max(1, height // s)
    K_s = scale_intrinsics(K.detach().double(), (width, height), (w_s, h_s)).to(g.means)
    viewmat = invert_se3(T_world_camera.to(g.means))[None]
    with torch.no_grad():
        _, alpha, depth = rasterize(
            g.means,
            g.quats,
            g.scales,
            g.opacities,
            torch.zeros(len(g), 1, dtype=g.means.dtype, device=dev),
            viewmat,
            K_s[None],
            w_s,
            h_s,
            near_plane=config.near_plane,
            backend=config.render_backend,
            K_convention="opencv",
        )
    alpha = alpha[0, :, :, 0]
    depth = torch.where(alpha > 1e-3, depth[0, :, :, 0] / alpha.clamp_min(1e-3), torch.zeros_like(alpha))
    if (w_s, h_s) != (width, height):
        alpha = F_nn.interpolate(alpha[None, None], size=(height, width), mode="nearest")[0, 0]
        depth = F_nn.interpolate(depth[None, None], size=(height, width), mode="nearest")[0, 0]
    return alpha, depth


def token_pixels(
    means: torch.Tensor, K: torch.Tensor, T_world_camera: torch.Tensor, width: int, height: int, near_plane: float = 0.01
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pixel of each Gaussian centre. means: [N, 3]; K: [3, 3]; T_world_camera: [4, 4].

    Returns u [N], v [N] (int64, rounded and clamped into the image), z [N] camera depth,
    inside [N] bool (centre projects inside the image in front of the near plane).
    """
    assert means.ndim == 2 and means.shape[1] == 3, means.shape
    uv, z = project_points(means.detach(), K.to(means), T_world_camera.to(means))
    ur = torch.round(uv[:, 0])
    vr = torch.round(uv[:, 1])
    inside = (z > near_plane) & (ur >= 0) & (ur <= width - 1) & (vr >= 0) & (vr <= height - 1)
    u = ur.nan_to_num(0).clamp(0, width - 1).long()
    v = vr.nan_to_num(0).clamp(0, height - 1).long()
    return u, v, z, inside


def insertion_mask(
    pred_means: torch.Tensor,
    silhouette: torch.Tensor,
    map_depth: torch.Tensor,
    K: torch.Tensor,
    T_world_camera: torch.Tensor,
    config: MapperConfig,
) -> torch.Tensor:
    """Which predicted Gaussians are inserted. pred_means: [M, 3]; silhouette, map_depth: [H, W].

    Returns [M] bool: unmapped token pixel (silhouette < threshold) or new depth clearly in
    front of the map's depth there. Centres that project outside the image (their token
    pixel lies inside by construction; only a large dx/dy moves them out) use the clamped
    border pixel.
    """
    h, w = silhouette.shape
    assert map_depth.shape == (h, w), (map_depth.shape, silhouette.shape)
    u, v, z, _ = token_pixels(pred_means, K, T_world_camera, w, h, config.near_plane)
    sil = silhouette[v, u]
    md = map_depth[v, u]
    margin = config.depth_margin + config.depth_margin_relative * md
    in_front = (md > 0) & (z > config.near_plane) & (z < md - margin)
    return (sil < config.silhouette_threshold) | in_front


def visible_mask(
    means: torch.Tensor,
    observed_depth: torch.Tensor,
    map_depth: torch.Tensor,
    K: torch.Tensor,
    T_world_camera: torch.Tensor,
    config: MapperConfig,
) -> torch.Tensor:
    """Map Gaussians visible in the frame. means: [N, 3]; observed_depth, map_depth: [H, W].

    A Gaussian is visible when its centre projects inside the image in front of the near
    plane and is not behind the surface by more than ``visibility_margin`` — the observed
    depth where valid, else the map's rendered depth, else (neither known) it counts as
    visible. Returns [N] bool.
    """
    h, w = observed_depth.shape
    u, v, z, inside = token_pixels(means, K, T_world_camera, w, h, config.near_plane)
    d_obs = observed_depth[v, u]
    d_map = map_depth[v, u]
    surface = torch.where(d_obs > 0, d_obs, d_map)
    not_occluded = (surface <= 0) | (z <= surface + config.visibility_margin + config.depth_margin_relative * surface)
    return inside & not_occluded


def prune_mask(opacities: torch.Tensor, config: MapperConfig) -> torch.Tensor:
    """Gaussians to keep. opacities: [N]. Returns [N] bool (opacity >= prune_opacity)."""
    return opacities >= config.prune_opacity


def _as_tensor(a: np.ndarray, device: torch.device, name: str, shape: tuple[int, ...]) -> torch.Tensor:
    arr = np.asarray(a)
    if arr.shape != shape:
        raise DataError(f"Mapper.integrate: {name} must have shape {list(shape)}, got {list(arr.shape)}")
    if not np.isfinite(arr).all():
        raise DataError(f"Mapper.integrate: {name} contains non-finite values")
    return torch.as_tensor(arr, dtype=torch.float32, device=device)


# -- the mapper -----------------------------------------------------------------------


class Mapper:
    """Maintains a :class:`GaussianMap` frame by frame (see the module docstring)."""

    def __init__(self, config: MapperConfig, refiner: GaussianRefinementNetwork | None, map: GaussianMap) -> None:  # noqa: A002
        self.config = config
        self.refiner = refiner
        self.map = map
        if refiner is not None and refiner.config.feature_dim != map.feature_dim:
            raise ConfigError(
                f"Mapper: the refiner expects F={refiner.config.feature_dim} features, the map holds F={map.feature_dim}"
            )

    @torch.no_grad()
    def integrate(
        self, frame: Frame, T_world_camera: np.ndarray, predicted: Gaussians, *, refine: bool = True, prune: bool = True,
        exposure: np.ndarray | None = None,
    ) -> MapUpdate:
        """Insert, refine and prune for one frame.

        frame: the RGB-D frame (its depth decides visibility); T_world_camera: [4, 4] the
        frame's camera-to-world pose; predicted: the predictor's Gaussians for this frame
        (world frame). ``refine=False`` skips the refiner (prediction-only ablation; also
        when the mapper has none); ``prune=False`` keeps every Gaussian. exposure: [6] the
        frame's (gain r, g, b, bias r, g, b; :mod:`gs4.slam.exposure`), which the predicted
        colours are taken out of; None: recorded at the map's exposure.
        """
        cfg = self.config
        dev = self.map.device
        w, h = frame.width, frame.height
        T = _as_tensor(T_world_camera, dev, "T_world_camera", (4, 4))
        K = torch.as_tensor(frame.K, dtype=torch.float32, device=dev)
        depth_obs = torch.as_tensor(frame.depth, dtype=torch.float32, device=dev)
        predicted = predicted.to(dev)
        if exposure is not None and len(predicted):
            predicted = dataclasses.replace(predicted, colors=to_map_colours(predicted.colors, check_exposure(exposure, "integrate: exposure")))
        timings: dict[str, float] = {}
        touched: list[torch.Tensor] = []

        do_refine = refine and self.refiner is not None
        t0 = time.perf_counter()
        rendered = len(predicted) > 0 or do_refine
        if rendered:
            silhouette, map_depth = render_silhouette(self.map.view(), K, T, w, h, cfg)
        t1 = time.perf_counter()
        timings["covisibility"] = t1 - t0

        n_before = len(self.map)
        visible_idx = torch.zeros(0, dtype=torch.int64, device=dev)
        if do_refine and n_before:
            current = self.map.view()
            # Frozen Gaussians (refined max_refinements times) are never refined: test only the others.
            open_idx = torch.nonzero(current.refine_count < cfg.max_refinements, as_tuple=False)[:, 0]
            vis = visible_mask(current.means[open_idx], depth_obs, map_depth, K, T, cfg)
            visible_idx = open_idx[vis]

        insert = insertion_mask(predicted.means, silhouette, map_depth, K, T, cfg) if rendered else torch.zeros(0, dtype=torch.bool, device=dev)
        new = predicted.select(insert)
        new = dataclasses.replace(
            new,
            frame_id=torch.full((len(new),), int(frame.index), dtype=torch.int64, device=dev),
            refine_count=torch.zeros(len(new), dtype=torch.int64, device=dev),
        )
        new_idx = self.map.append(new) if len(new) else torch.zeros(0, dtype=torch.int64, device=dev)
        if len(new):
            touched.append(new.frame_id[:1])
        t2 = time.perf_counter()
        timings["insertion"] = t2 - t1

        refined = 0
        if do_refine:
            idx = torch.cat([visible_idx, new_idx])
            is_new = torch.cat([torch.zeros(len(visible_idx), dtype=torch.bool, device=dev), torch.ones(len(new_idx), dtype=torch.bool, device=dev)])
            if idx.numel():
                subset = self.map.view().select(idx)
                context = predicted.select(~insert) if cfg.refine_context else None
                out = dataclasses.replace(self.refiner(subset, is_new, context), refine_count=subset.refine_count + 1)
                self.map.update(idx, out)
                touched.append(subset.frame_id)
                refined = int(idx.numel())
        t3 = time.perf_counter()
        timings["refinement"] = t3 - t2

        pruned = 0
        if prune and len(self.map):
            current = self.map.view()
            keep = prune_mask(current.opacities, cfg)
            pruned = int((~keep).sum())
            if pruned:
                touched.append(current.frame_id[~keep])
                self.map.keep(keep)
        timings["pruning"] = time.perf_counter() - t3

        ids = torch.unique(torch.cat(touched)).cpu().numpy().astype(np.int64) if touched else np.zeros(0, dtype=np.int64)
        return MapUpdate(
            added=int(len(new)),
            refined=refined,
            pruned=pruned,
            touched_frame_ids=ids,
            silhouette=silhouette.cpu().numpy().astype(np.float32) if rendered else None,
            timings=timings,
        )
