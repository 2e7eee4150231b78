"""Per-frame exposure: the fit recovers known gains despite outliers and blur and falls back
on its prior without data, two recordings of one surface give the gains between them, map
colours and renders go through an exposure and back, frames between mapped ones
interpolate, the optimiser's exposure gradient matches finite differences and the
optimisation moves a wrong exposure toward the truth, the mapper inserts a frame's
Gaussians at the map's exposure, bad values are refused."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from gs4.data import open_sequence
from gs4.errors import TrackingError
from gs4.gaussians import GaussianMap
from gs4.slam.exposure import GAIN_RANGE, IDENTITY, apply_exposure, check_exposure, exposure_at, fit_exposure, relative_exposure, to_map_colours
from gs4.slam.mapper import Mapper, MapperConfig
from gs4.slam.optimiser import OptimiserConfig, optimise, render_loss
from tests.slam.test_optimiser import C, F, _map, assert_gradient_matches_central_differences, random_render_problem, scene  # noqa: F401  (the ICL scene fixture)

TRUE = np.array([1.25, 0.9, 1.1, 0.03, -0.02, 0.05])
#: What a camera changes between frames: exposure time and white balance, a gain per channel.
GAINS = np.array([1.25, 0.9, 1.1, 0.0, 0.0, 0.0])


def _observed(x: np.ndarray, e: np.ndarray) -> np.ndarray:
    return e[:3] * x + e[3:]


def test_fit_recovers_known_gains_through_outliers_and_blur():
    gen = np.random.default_rng(0)
    x = gen.uniform(0.05, 0.75, (4000, 3))
    y = _observed(x, GAINS) + gen.normal(0, 0.005, x.shape)
    bad = gen.random(len(x)) < 0.1  # specular highlights and disagreeing surfaces
    y[bad] = gen.uniform(0, 1, (bad.sum(), 3))
    e = fit_exposure(x, y, IDENTITY)
    np.testing.assert_allclose(e, GAINS, atol=6e-3)
    # Without the trimmed solves the outliers would bias it.
    naive = y.sum(0) / x.sum(0)
    assert np.abs(naive - GAINS[:3]).max() > 3 * np.abs(e[:3] - GAINS[:3]).max()
    # A blurred render (its detail replaced by the mean) keeps the gains; a slope would not.
    blurred = 0.3 * x + 0.7 * x.mean(0)
    np.testing.assert_allclose(fit_exposure(blurred, _observed(x, GAINS), IDENTITY)[:3], GAINS[:3], atol=0.02)
    # The bias is the prior's: the fit matches what is left.
    prior = np.array([1.0, 1.0, 1.0, 0.02, 0.0, -0.01])
    e = fit_exposure(x, _observed(x, np.r_[GAINS[:3], prior[3:]]), prior)
    np.testing.assert_allclose(e, np.r_[GAINS[:3], prior[3:]], atol=1e-6)


def test_fit_falls_back_on_its_prior():
    prior = np.array([1.1, 1.0, 0.95, 0.01, 0.0, -0.01])
    x = np.full((50, 3), 0.4)
    np.testing.assert_array_equal(fit_exposure(x, x * 1.3, prior), prior)  # too few pixels
    np.testing.assert_array_equal(fit_exposure(np.zeros((500, 3)), np.ones((500, 3)), prior), prior)  # a black render says nothing
    # A response beyond the plausible range is clamped to it.
    x = np.random.default_rng(1).uniform(0.05, 0.3, (3000, 3))
    assert fit_exposure(x, 5.0 * x, IDENTITY)[:3].max() == GAIN_RANGE[1]


def test_map_colours_and_renders_go_through_the_exposure_and_back():
    c = torch.rand(100, 3) * 0.6 + 0.1
    observed = torch.as_tensor(_observed(c.numpy().astype(np.float64), TRUE), dtype=torch.float32)
    torch.testing.assert_close(to_map_colours(observed, TRUE), c, atol=1e-6, rtol=0)
    assert to_map_colours(torch.ones(4, 3), np.array([0.5, 0.5, 0.5, 0.0, 0.0, 0.0])).max() == 1.0  # clamped
    # A render composites alpha-weighted colours: the bias scales with alpha, empty pixels stay black.
    rgb = torch.rand(2, 4, 5, 3)
    alpha = torch.rand(2, 4, 5, 1)
    alpha[0, 0, 0] = 0.0
    rgb[0, 0, 0] = 0.0
    e = torch.as_tensor(np.stack([TRUE, IDENTITY]), dtype=torch.float32)
    out = apply_exposure(rgb, alpha, e)
    torch.testing.assert_close(out[0], e[0, :3] * rgb[0] + e[0, 3:] * alpha[0])
    torch.testing.assert_close(out[1], rgb[1])
    assert out[0, 0, 0].abs().max() == 0


def test_frames_between_mapped_ones_interpolate():
    a, b = np.array([1.0, 1, 1, 0, 0, 0]), np.array([1.4, 1.2, 1.0, 0.1, 0.0, -0.1])
    ex = {10: a, 20: b}
    np.testing.assert_allclose(exposure_at(ex, 15), 0.5 * (a + b))
    np.testing.assert_allclose(exposure_at(ex, 12), 0.8 * a + 0.2 * b)
    np.testing.assert_array_equal(exposure_at(ex, 20), b)
    np.testing.assert_array_equal(exposure_at(ex, 3), a)
    np.testing.assert_array_equal(exposure_at(ex, 99), b)
    np.testing.assert_array_equal(exposure_at({}, 5), IDENTITY)


def test_bad_exposures_are_refused(scene):
    with pytest.raises(ValueError, match="my exposure"):
        check_exposure(np.ones(5), "my exposure")
    with pytest.raises(ValueError, match="gain"):
        check_exposure(np.array([1.0, 0.0, 1.0, 0, 0, 0]))
    g, targets = scene
    m = _map(g)
    T = np.stack([t.T_world_camera for t in targets])
    with pytest.raises(TrackingError, match=r"\[2, 6\]"):
        optimise(m, targets, T, 1, OptimiserConfig(), exposures=np.ones((1, 6)))
    with pytest.raises(TrackingError, match="frame 8: exposure"):
        optimise(m, targets, T, 1, OptimiserConfig(), exposures=np.stack([IDENTITY, [1.0, -1.0, 1.0, 0, 0, 0]]))


def test_exposure_gradient_matches_finite_differences():
    """d loss / d exposure through the render's gain and alpha-weighted bias and the loss, float64."""
    means, quats, log_scales, opacity_logits, colors, Ks, rgb, depth = random_render_problem()
    vm0 = torch.eye(4, dtype=torch.float64)[None]
    cfg = OptimiserConfig(render_backend="reference", ssim_weight=0.2)
    xi = torch.zeros(1, 6, dtype=torch.float64)

    def loss_of(e):
        return render_loss(means, quats, log_scales, opacity_logits, colors, xi, vm0, Ks, rgb, depth, cfg, exposure=e)

    assert_gradient_matches_central_differences(loss_of, torch.tensor([[1.1, 0.9, 1.2, 0.02, -0.03, 0.01]], dtype=torch.float64))


def test_optimisation_moves_a_wrong_exposure_toward_the_truth(scene):
    g, targets = scene
    frame = targets[1]
    # The target is the map's own render recorded brighter; the optimisation starts at the map's exposure.
    gain = 1.15
    bright = dataclasses.replace(frame, rgb=np.clip(gain * frame.rgb, 0, 1).astype(np.float32))
    m = _map(g)
    res = optimise(m, [bright], frame.T_world_camera[None], 5, OptimiserConfig(lr_exposure=0.01, lr_colors=0.0), exposures=IDENTITY[None])
    assert res.exposures.shape == (1, 6)
    assert (res.exposures[0, :3] > 1.02).all(), res.exposures
    # Fixed exposures (lr 0) come back as given.
    res = optimise(_map(g), [bright], frame.T_world_camera[None], 2, OptimiserConfig(lr_exposure=0.0), exposures=TRUE[None])
    np.testing.assert_array_equal(res.exposures[0], TRUE)


def test_two_recordings_of_one_surface_give_the_gains_between_them(shared_data):
    seq = open_sequence(shared_data / "icl_livingroom1_micro", width=160, height=120)
    ref, new = seq[0], seq[8]
    T_ref_new = np.linalg.inv(ref.T_world_camera) @ new.T_world_camera
    ref_exposure = np.array([1.1, 1.0, 0.9, 0.01, 0.0, -0.02])
    gains = np.array([0.8, 1.15, 1.05])
    dim = 0.8 * new.rgb  # keep the brighter channels from clipping
    e = relative_exposure(gains * dim, new.depth, new.K, dim, ref.depth, T_ref_new, ref_exposure)
    # new / ref = gains where they see the same surface; the earlier exposure scaled by them.
    np.testing.assert_allclose(e[:3], ref_exposure[:3] * gains, atol=0.02)
    np.testing.assert_allclose(e[3:], ref_exposure[3:] * gains, atol=1e-3)
    # The colours of the two frames differ (different views): the gains still come out of the overlap.
    e = relative_exposure(np.clip(gains * new.rgb, 0, 1), new.depth, new.K, ref.rgb, ref.depth, T_ref_new, IDENTITY)
    np.testing.assert_allclose(e[:3], gains, atol=0.04)
    # A wrong relative pose puts the pixels on other surfaces: their depths disagree, too
    # little is left and the earlier exposure stands.
    far = T_ref_new.copy()
    far[:3, 3] += [0.0, 0.0, 3.0]
    np.testing.assert_array_equal(relative_exposure(gains * dim, new.depth, new.K, dim, ref.depth, far, ref_exposure), ref_exposure)


def test_the_mapper_inserts_a_frames_gaussians_at_the_maps_exposure(scene):
    g, targets = scene
    frame = targets[1]
    response = np.array([1.2, 1.1, 0.9, 0.02, 0.0, 0.03])
    new = g.select(torch.arange(0, len(g), 40)).clone()
    original = new.colors.clone()
    cam = torch.as_tensor(frame.T_world_camera, dtype=torch.float32)
    new.means = new.means + 0.3 * (cam[:3, 3] - new.means)  # new surface in front of the map
    new.colors = torch.as_tensor(_observed(original.double().numpy(), response), dtype=torch.float32).clamp(0, 1)
    unclipped = (new.colors < 0.999).all(-1) & (new.colors > 0.03 + 1e-3).all(-1)

    def run(exposure):
        m = GaussianMap(C, F)
        m.append(g)
        update = Mapper(MapperConfig(), None, m).integrate(frame, frame.T_world_camera, new, refine=False, prune=False, exposure=exposure)
        ins = m.view().select(torch.arange(len(g), len(m)))
        return update, ins, torch.cdist(ins.means, new.means).argmin(dim=1)  # which new Gaussian each inserted one is

    update, ins, j = run(response)
    assert update.added >= len(new) // 2
    ok = unclipped[j]
    torch.testing.assert_close(ins.colors[ok], original[j][ok], atol=1e-5, rtol=0)
    # Without an exposure the colours go in as recorded.
    update, ins, j = run(None)
    torch.testing.assert_close(ins.colors, new.colors[j])
    with pytest.raises(ValueError, match="integrate: exposure"):
        run(np.ones(3))
