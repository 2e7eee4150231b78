"""The synthetic sensor's numba kernels against the whole-image numpy model they replaced.

Both draw the same random numbers in the same order from the same generator, so on a real
rendered frame they must agree up to float rounding: the only allowed differences are
pixels whose disparity lands within rounding of a 1/8-pixel quantisation step, and
OpenCV's 1/32-pixel fixed-point interpolation in ``cv2.remap``.
"""

import numpy as np
import pytest

from gs4.data.synthetic import open_synthetic
from gs4.data.synthetic.sensor import KINECT_BASELINE, finish_rgb, kinect_depth, motion_blur, tone_map
from gs4.data.synthetic import kernels as kn
from tests.data.sensor_reference import finish_rgb_reference, kinect_depth_reference, motion_blur_reference, tone_map_reference


@pytest.fixture(scope="module", params=[(160, 120), (640, 480)], ids=["160x120", "640x480"])
def rendered(request):
    """Clean render pieces of a real frame (both sizes: 640 wide also dilates the depth edges)."""
    w, h = request.param
    seq = open_synthetic(f"seed=11,frames=12,room=office,width={w},height={h}")
    r, T, K = seq.renderer, seq.T_world_camera(7), seq.K
    hits = r.cast(T, K, w, h)
    albedo, mat = r.albedo(hits, float(K[0, 0]))
    radiance = r.shade(hits, albedo, mat, T[:3, 3], shadows=True, width=w, height=h).reshape(h, w, 3)
    flow = seq._blur_flow(hits, 7, K, w, h)
    depth = hits.depth.reshape(h, w)
    shadow = kn.projector_shadow(depth, float(K[0, 0]), float(K[0, 2]), KINECT_BASELINE)
    lum = (albedo @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)).reshape(h, w)
    m = np.maximum(mat, 0)
    ir_dark = np.where(mat >= 0, r.ir_dark[m], 0.0).reshape(h, w)
    glass = ((mat >= 0) & r.glass[m]).reshape(h, w)
    return dict(seq=seq, radiance=radiance, flow=flow, depth=depth, cos=hits.cos.reshape(h, w), lum=lum, ir_dark=ir_dark, glass=glass, shadow=shadow)


def test_kinect_depth_matches_the_numpy_model(rendered):
    d = rendered
    args = (d["depth"], d["cos"], d["lum"], d["ir_dark"], d["glass"], d["shadow"], d["seq"].depth_model)
    fast = kinect_depth(*args, np.random.default_rng(5))
    ref = kinect_depth_reference(*args, np.random.default_rng(5))
    assert fast.dtype == np.float32 and fast.shape == ref.shape
    assert 0.02 < (ref == 0).mean() < 0.6  # the test sees a real amount of missing depth
    assert ((fast > 0) != (ref > 0)).mean() < 1e-3  # the same pixels go missing
    both = (fast > 0) & (ref > 0)
    close = np.abs(fast[both] - ref[both]) <= 1e-5 * ref[both]
    assert close.mean() > 0.999, close.mean()
    # off by at most one 1/8-px disparity step or a flying-pixel neighbourhood elsewhere
    assert np.abs(fast[both] - ref[both]).max() < 0.1


def test_kinect_depth_changes_with_the_generator_state(rendered):
    d = rendered
    args = (d["depth"], d["cos"], d["lum"], d["ir_dark"], d["glass"], d["shadow"], d["seq"].depth_model)
    a = kinect_depth(*args, np.random.default_rng(5))
    b = kinect_depth(*args, np.random.default_rng(6))
    assert ((a > 0) != (b > 0)).mean() > 0.005


def test_motion_blur_matches_remap(rendered):
    img = rendered["radiance"].astype(np.float32)
    flow = rendered["flow"] * 6.0  # a fast swing: several taps
    fast = motion_blur(img, flow)
    ref = motion_blur_reference(img, flow)
    assert not np.allclose(fast, img)  # it really blurs
    scale = float(img.max())
    assert np.abs(fast - ref).max() < 0.02 * scale
    assert np.abs(fast - ref).mean() < 5e-4 * scale
    for taps in (2, 5):
        assert np.abs(motion_blur(img, flow, taps) - motion_blur_reference(img, flow, taps)).mean() < 5e-4 * scale
    still = np.zeros_like(flow)
    assert motion_blur(img, still) is img  # under half a pixel: untouched


def test_tone_map_matches():
    x = np.linspace(0, 20, 3 * 4000, dtype=np.float32).reshape(40, 100, 3)
    np.testing.assert_allclose(tone_map(x), tone_map_reference(x), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("switches", [dict(exposure=True, noise=True, jpeg=True), dict(exposure=False, noise=False, jpeg=False), dict(exposure=True, noise=True, jpeg=False)])
def test_finish_rgb_matches_the_numpy_model(rendered, switches):
    d = rendered
    cam = d["seq"].camera_model
    kw = dict(drift=0.3, flow=d["flow"], **switches)
    fast = finish_rgb(d["radiance"], cam, np.random.default_rng(9), **kw)
    ref = finish_rgb_reference(d["radiance"], cam, np.random.default_rng(9), **kw)
    assert fast.dtype == np.float32 and fast.shape == ref.shape
    err = np.abs(fast - ref)
    tol = 3 / 255 if switches["jpeg"] else 1e-3  # JPEG may flip a quantisation level
    assert np.mean(err > tol) < 0.002, np.mean(err > tol)
    assert err.mean() < 1 / 255


def _shade_reference(hits, albedo, mat, cam, lights, ambient, specular, shininess, emissive):
    """Hemispherical ambient + Lambert + Blinn-Phong per light + emission, whole-image numpy, no culling."""
    p, n = hits.points.astype(np.float64), hits.normals.astype(np.float64)
    v = cam[None] - p
    v /= np.linalg.norm(v, axis=1, keepdims=True) + 1e-9
    m = np.maximum(mat, 0)
    diffuse = ambient[None] * (0.75 + 0.25 * n[:, 2:3])
    spec = np.zeros_like(p)
    for light in lights:
        L = light.position[None] - p
        d2 = (L**2).sum(1)
        L /= np.sqrt(d2)[:, None] + 1e-9
        ndl = (n * L).sum(1)
        w = np.where(ndl > 0, ndl / (d2 + 0.05), 0.0)
        diffuse += w[:, None] * light.color[None]
        hv = L + v
        ndh = (n * hv).sum(1) / (np.linalg.norm(hv, axis=1) + 1e-9)
        sp = specular[m] * np.maximum(ndh, 0.0) ** shininess[m] * w
        spec += sp[:, None] * light.color[None]
    rad = albedo * (diffuse + emissive[m][:, None]) + spec
    rad[~hits.hit] = 0
    return rad


def test_shading_matches_a_reference_without_highlight_culling(rendered):
    seq = rendered["seq"]
    r = seq.renderer
    w, h = rendered["depth"].shape[1], rendered["depth"].shape[0]
    T, K = seq.T_world_camera(7), seq.K
    hits = r.cast(T, K, w, h)
    albedo, mat = r.albedo(hits, float(K[0, 0]))
    fast = r.shade(hits, albedo, mat, T[:3, 3], shadows=False, width=w, height=h)
    ref = _shade_reference(hits, albedo, mat, T[:3, 3], seq.scene.lights, seq.scene.ambient, r.specular, r.shininess, r.emissive)
    assert (r.specular[np.maximum(mat, 0)] > 0).mean() > 0.2  # highlights are really exercised
    err = np.abs(fast - ref)
    assert err.max() < 2e-3 * ref.max(), (err.max(), ref.max())
    assert err.mean() < 1e-4 * ref.mean()
