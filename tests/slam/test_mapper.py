"""Mapper: covisibility insertion, refinement, pruning, the update limit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gs4.camera import make_K
from gs4.data.frame import Frame
from gs4.errors import ConfigError, DataError
from gs4.gaussians import GaussianMap, Gaussians
from gs4.models.refiner import GaussianRefinementNetwork, RefinerConfig
from gs4.slam.mapper import Mapper, MapperConfig, insertion_mask, render_silhouette, visible_mask

W, H, F, C = 64, 48, 16, 20
K = make_K(50.0, 50.0, 31.5, 23.5)
STRIDE = 4


def pose(tx: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = tx
    return T


def wall_frame(index: int, depth_m: float = 2.0, T_world_camera: np.ndarray | None = None) -> Frame:
    depth = np.full((H, W), depth_m, np.float32)
    return Frame(
        rgb=np.full((H, W, 3), 0.5, np.float32), depth=depth, K=K, T_world_camera=T_world_camera, labels=None, index=index, timestamp=float(index)
    )


def token_gaussians(depth: np.ndarray, T_world_camera: np.ndarray, opacity: float = 0.9, seed: int = 0) -> Gaussians:
    """One Gaussian per STRIDE x STRIDE token, back-projected, radius ~ the token footprint."""
    v, u = np.meshgrid(np.arange(STRIDE // 2, H, STRIDE), np.arange(STRIDE // 2, W, STRIDE), indexing="ij")
    z = depth[v, u]
    keep = z > 0
    u, v, z = u[keep], v[keep], z[keep]
    p_cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], -1)
    p = p_cam @ T_world_camera[:3, :3].T + T_world_camera[:3, 3]
    n = len(p)
    r = STRIDE * z / K[0, 0] * 0.8
    g = torch.Generator().manual_seed(seed)
    return Gaussians(
        means=torch.tensor(p, dtype=torch.float32),
        log_scales=torch.tensor(np.log(r), dtype=torch.float32)[:, None].repeat(1, 3),
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1),
        opacity_logits=torch.full((n,), float(np.log(opacity / (1 - opacity)))),
        colors=torch.rand(n, 3, generator=g),
        sem_logits=torch.randn(n, C, generator=g),
        features=torch.randn(n, F, generator=g),
        refine_count=torch.zeros(n, dtype=torch.int64),
        frame_id=torch.zeros(n, dtype=torch.int64),
    )


def make_mapper(refiner: GaussianRefinementNetwork | None = None, **kw) -> Mapper:
    return Mapper(MapperConfig(**kw), refiner, GaussianMap(C, F, capacity=16))


def small_refiner() -> GaussianRefinementNetwork:
    return GaussianRefinementNetwork(RefinerConfig(feature_dim=F, dim=32, heads=4, layers=1, knn=8)).eval()


def test_empty_map_inserts_everything_and_sets_frame_ids():
    mapper = make_mapper()
    frame = wall_frame(7)
    pred = token_gaussians(frame.depth, pose())
    up = mapper.integrate(frame, pose(), pred)
    assert up.added == len(pred) == len(mapper.map)
    assert up.silhouette.shape == (H, W) and up.silhouette.max() == 0.0
    assert torch.equal(mapper.map.view().frame_id, torch.full((len(pred),), 7))
    assert list(up.touched_frame_ids) == [7]
    assert up.refined == 0 and up.pruned == 0
    assert set(up.timings) == {"covisibility", "insertion", "refinement", "pruning"}


def test_second_view_of_the_same_surface_adds_only_the_newly_seen_strip():
    mapper = make_mapper()
    f0 = wall_frame(0)
    mapper.integrate(f0, pose(), token_gaussians(f0.depth, pose()))
    n0 = len(mapper.map)
    up = mapper.integrate(wall_frame(1), pose(), token_gaussians(f0.depth, pose(), seed=1))
    assert up.added == 0 and len(mapper.map) == n0
    assert up.silhouette[4:-4, 4:-4].min() > 0.9
    # Move right by 0.4 m at 2 m depth (10 px): only the new strip on the right is unmapped.
    T = pose(0.4)
    up = mapper.integrate(wall_frame(2, T_world_camera=T), T, token_gaussians(f0.depth, T, seed=2))
    cols = W // STRIDE
    assert 0 < up.added <= 4 * (H // STRIDE)
    assert up.silhouette[:, -3:].max() < 0.5 < up.silhouette[:, : W - 14].min()
    new = mapper.map.view().select(mapper.map.view().frame_id == 2)
    assert (new.means[:, 0] > 0.4 + 2.0 * (W - 1 - K[0, 2] - 12) / K[0, 0]).all(), cols


def test_a_frame_without_predictions_is_not_rendered_unless_it_refines(monkeypatch):
    import gs4.slam.mapper

    calls = []
    real = gs4.slam.mapper.render_silhouette
    monkeypatch.setattr(gs4.slam.mapper, "render_silhouette", lambda *a, **k: (calls.append(1), real(*a, **k))[1])
    f0 = wall_frame(0)
    empty = Gaussians.empty(C, F)
    mapper = make_mapper()
    mapper.integrate(f0, pose(), token_gaussians(f0.depth, pose()))
    n0, calls_before = len(mapper.map), len(calls)
    up = mapper.integrate(wall_frame(1), pose(), empty)
    assert up.silhouette is None and up.added == 0 and len(mapper.map) == n0 and len(calls) == calls_before
    refining = make_mapper(small_refiner())
    refining.integrate(f0, pose(), token_gaussians(f0.depth, pose()))
    up = refining.integrate(wall_frame(1), pose(), empty)
    assert up.silhouette is not None and up.silhouette[4:-4, 4:-4].min() > 0.9 and up.refined > 0


def test_surface_in_front_of_the_map_is_inserted_despite_the_silhouette():
    mapper = make_mapper()
    f0 = wall_frame(0)
    mapper.integrate(f0, pose(), token_gaussians(f0.depth, pose()))
    n0 = len(mapper.map)
    depth = f0.depth.copy()
    depth[16:32, 24:40] = 1.0  # a box 1 m in front of the wall
    f1 = Frame(rgb=f0.rgb, depth=depth, K=K, T_world_camera=None, labels=None, index=1, timestamp=1.0)
    up = mapper.integrate(f1, pose(), token_gaussians(depth, pose(), seed=1))
    assert up.added == 4 * 4
    assert len(mapper.map) == n0 + 16
    new = mapper.map.view().select(mapper.map.view().frame_id == 1)
    torch.testing.assert_close(new.means[:, 2], torch.ones(16))


def test_insertion_and_visibility_rules_directly():
    cfg = MapperConfig(covisibility_downsample=1)
    sil = torch.zeros(H, W)
    sil[:, : W // 2] = 1.0
    map_depth = torch.where(sil > 0, torch.full((H, W), 2.0), torch.zeros(H, W))
    Kt = torch.tensor(K, dtype=torch.float32)
    T = torch.eye(4)
    # centres at pixel (10, 20) and (50, 20): mapped / unmapped; plus one in front at (10, 20)
    pts = torch.tensor([[(10 - K[0, 2]) / K[0, 0] * 2, (20 - K[1, 2]) / K[1, 1] * 2, 2.0], [(50 - K[0, 2]) / K[0, 0] * 2, 0.0, 2.0], [(10 - K[0, 2]) / K[0, 0], 0.0, 1.0]], dtype=torch.float32)
    assert insertion_mask(pts, sil, map_depth, Kt, T, cfg).tolist() == [False, True, True]
    obs = torch.full((H, W), 1.5)
    behind = torch.tensor([[0.0, 0.0, 3.0], [0.0, 0.0, 1.52], [0.0, 0.0, 1.0], [5.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    assert visible_mask(behind, obs, map_depth, Kt, T, cfg).tolist() == [False, True, True, False, False]
    # Missing observed depth falls back to the map's depth.
    left = torch.tensor([[-0.5, 0.0, 3.0], [-0.5, 0.0, 2.02]])
    assert visible_mask(left, torch.zeros(H, W), map_depth, Kt, T, cfg).tolist() == [False, True]


def test_silhouette_downsampling_agrees_with_full_resolution():
    f0 = wall_frame(0)
    g = token_gaussians(f0.depth, pose())
    Kt, T = torch.tensor(K, dtype=torch.float32), torch.eye(4)
    a1, d1 = render_silhouette(g, Kt, T, W, H, MapperConfig(covisibility_downsample=1))
    a2, d2 = render_silhouette(g, Kt, T, W, H, MapperConfig(covisibility_downsample=2))
    assert a1.shape == a2.shape == (H, W)
    assert (a1 > 0.5).float().mean() > 0.9 and ((a1 > 0.5) == (a2 > 0.5)).float().mean() > 0.95
    valid = (a1 > 0.5) & (a2 > 0.5)
    torch.testing.assert_close(d1[valid], torch.full_like(d1[valid], 2.0), atol=0.02, rtol=0)
    torch.testing.assert_close(d2[valid], torch.full_like(d2[valid], 2.0), atol=0.02, rtol=0)


def test_refinement_counts_and_freezing():
    mapper = make_mapper(small_refiner(), max_refinements=3)
    f0 = wall_frame(0)
    n = len(token_gaussians(f0.depth, pose()))
    refined = []
    for i in range(5):
        up = mapper.integrate(wall_frame(i), pose(), token_gaussians(f0.depth, pose(), seed=i))
        refined.append(up.refined)
    assert refined == [n, n, n, 0, 0]
    assert torch.equal(mapper.map.view().refine_count, torch.full((n,), 3))


def test_refiner_output_is_written_back_and_pruning_removes_faded_gaussians():
    refiner = small_refiner()
    with torch.no_grad():
        refiner.head[-1].bias[10] = -12.0  # d_opacity: every refined Gaussian fades out
    mapper = make_mapper(refiner)
    f0 = wall_frame(0)
    mapper.integrate(f0, pose(), token_gaussians(f0.depth, pose()), prune=False)
    op = mapper.map.view().opacities
    assert op.max() < 0.005 and len(mapper.map) > 0
    up = mapper.integrate(wall_frame(3), pose(), token_gaussians(f0.depth, pose()), refine=False)
    # The faded map no longer covers the view: everything is re-inserted, the faded ones pruned.
    assert up.added > 0 and up.pruned == up.added
    assert len(mapper.map) == up.added
    assert list(up.touched_frame_ids) == [0, 3]
    assert torch.equal(mapper.map.view().frame_id.unique(), torch.tensor([3]))
    assert (mapper.map.view().refine_count == 0).all()


def test_prediction_only_still_prunes_transparent_predictions():
    mapper = make_mapper(None)
    f0 = wall_frame(0)
    pred = token_gaussians(f0.depth, pose())
    pred.opacity_logits[::2] = -8.0
    up = mapper.integrate(f0, pose(), pred)
    assert up.refined == 0
    assert up.pruned == (len(pred) + 1) // 2
    assert len(mapper.map) == len(pred) - up.pruned
    up = mapper.integrate(f0, pose(), token_gaussians(f0.depth, pose()), prune=False, refine=True)
    assert up.pruned == 0 and up.refined == 0


def test_bad_inputs():
    with pytest.raises(ConfigError, match="silhouette_threshold"):
        MapperConfig(silhouette_threshold=0.0)
    with pytest.raises(ConfigError, match="max_refinements"):
        MapperConfig(max_refinements=0)
    with pytest.raises(ConfigError, match="F=16"):
        Mapper(MapperConfig(), GaussianRefinementNetwork(RefinerConfig(feature_dim=8, dim=16, heads=2)), GaussianMap(C, F))
    mapper = make_mapper()
    f0 = wall_frame(0)
    with pytest.raises(DataError, match=r"T_world_camera must have shape \[4, 4\]"):
        mapper.integrate(f0, np.eye(3), token_gaussians(f0.depth, pose()))
    with pytest.raises(DataError, match="non-finite"):
        mapper.integrate(f0, np.full((4, 4), np.nan), token_gaussians(f0.depth, pose()))
