import numpy as np
import pytest

from gs4.data.frame import SceneGeometry
from gs4.metrics import MetricInputError, miou_3d, observed_samples, reconstruction_metrics, sample_mesh_points, vote_labels

SAMPLES = 20_000


def _square(labels=(0, 0, 1, 1)):
    """The unit square z = 0 as four triangles: two on the left half (x < 0.5), two on the right."""
    v = np.array([[0, 0, 0], [0.5, 0, 0], [0.5, 1, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0]], dtype=np.float64)
    t = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]], dtype=np.int64)
    return SceneGeometry(vertices=v, triangles=t, face_labels=np.array(labels, dtype=np.int64))


def _grid(x0, x1, step=0.01, z=0.0):
    xs = np.arange(x0 + step / 2, x1, step)
    ys = np.arange(step / 2, 1.0, step)
    X, Y = np.meshgrid(xs, ys)
    return np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], axis=1)


def test_sampling_is_uniform_by_area_and_seeded():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [3, 0, 1], [0, 1, 1]], dtype=np.float64)
    t = np.array([[0, 1, 2], [3, 4, 5], [0, 0, 1]])  # areas 0.5, 1.5 and a degenerate face
    geo = SceneGeometry(vertices=v, triangles=t, face_labels=np.zeros(3, dtype=np.int64))
    pts, face = sample_mesh_points(geo, SAMPLES, seed=5)
    assert pts.shape == (SAMPLES, 3) and face.shape == (SAMPLES,)
    assert abs((face == 0).mean() - 0.25) < 0.015 and not (face == 2).any()
    first = pts[face == 0]
    assert np.all(first[:, 2] == 0) and np.all(first[:, :2].sum(1) <= 1 + 1e-12) and np.all(first[:, :2] >= 0)
    np.testing.assert_allclose(first[:, :2].mean(0), [1 / 3, 1 / 3], atol=0.01)  # centroid of the triangle
    again, _ = sample_mesh_points(geo, SAMPLES, seed=5)
    np.testing.assert_array_equal(pts, again)


def test_reconstruction_metrics_perfect_shifted_and_partial():
    geo = _square()
    perfect = reconstruction_metrics(_grid(0, 1), geo, num_samples=SAMPLES)
    assert perfect["accuracy"] < 0.006 and perfect["completion"] < 0.006
    assert perfect["completion_ratio"] == 1.0 and perfect["fscore"] == 1.0

    shifted = reconstruction_metrics(_grid(0, 1, z=0.1), geo, num_samples=SAMPLES)
    assert abs(shifted["accuracy"] - 0.1) < 0.002 and abs(shifted["completion"] - 0.1) < 0.002
    assert shifted["completion_ratio"] == 0.0 and shifted["fscore"] == 0.0
    assert reconstruction_metrics(_grid(0, 1, z=0.05), geo, num_samples=SAMPLES)["fscore"] == 1.0

    half = reconstruction_metrics(_grid(0, 0.5), geo, threshold=0.07, num_samples=SAMPLES)
    assert half["precision"] == 1.0
    # samples with x < 0.57 are within 7 cm of the left half
    assert abs(half["completion_ratio"] - 0.57) < 0.02
    assert abs(half["fscore"] - 2 * 0.57 / 1.57) < 0.02
    assert half["completion"] > 0.05


def test_vote_labels_majority_ties_and_radius():
    query = np.zeros((1, 3))
    pts = np.array([[0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0]])
    assert vote_labels(query, pts, np.array([4, 2, 2]), k=3, radius=0.1)[0] == 2
    assert vote_labels(query, pts, np.array([4, 2, 7]), k=3, radius=0.1)[0] == 4  # tie: the nearest
    assert vote_labels(query, pts, np.array([255, 2, 7]), k=3, radius=0.1)[0] == 2  # unlabelled does not vote
    assert vote_labels(query, pts, np.array([4, 2, 2]), k=3, radius=0.015)[0] == 4
    assert vote_labels(query, pts + 1, np.array([4, 2, 2]), k=3, radius=0.1)[0] == 255


def test_miou_3d():
    geo = _square()
    pts = _grid(0, 1)
    right = (pts[:, 0] > 0.5).astype(np.int64)
    assert miou_3d(pts, right, geo, num_samples=SAMPLES) > 0.98
    assert miou_3d(pts, 1 - right, geo, num_samples=SAMPLES) < 0.02
    # only the left half reconstructed: right-half samples within 7 cm are voted class 0 (false
    # positives of 0), the rest are misses of class 1 -> IoU_0 = 0.5 / 0.57, IoU_1 = 0
    left = pts[:, 0] < 0.5
    partial = miou_3d(pts[left], right[left], geo, radius=0.07, num_samples=SAMPLES)
    assert abs(partial - (0.5 / 0.57) / 2) < 0.02
    # unlabelled faces are not scored
    assert miou_3d(pts, np.zeros(len(pts), dtype=np.int64), _square((0, 0, 255, 255)), num_samples=SAMPLES) == 1.0
    with pytest.raises(MetricInputError, match="one per point"):
        miou_3d(pts, right[:-1], geo)


def test_bad_points_are_rejected():
    with pytest.raises(MetricInputError, match=r"\[P, 3\]"):
        reconstruction_metrics(np.zeros((4, 2)), _square())
    with pytest.raises(MetricInputError, match="non-finite"):
        reconstruction_metrics(np.full((4, 3), np.nan), _square())
    empty = reconstruction_metrics(np.zeros((0, 3)), _square(), num_samples=100)
    assert empty["fscore"] == 0.0 and empty["completion_ratio"] == 0.0


def _top_view(depth_value=1.0, size=64):
    """A camera 1 m above (0.25, 0.5) on the unit square, looking straight down (-z), 100 px focal:
    it sees x in [-0.07, 0.57] and y in [0.18, 0.82]; depth [size, size] filled with depth_value."""
    K = np.array([[100.0, 0, (size - 1) / 2], [0, 100.0, (size - 1) / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera x = world x, y = -world y, forward = -world z
    T[:3, 3] = [0.25, 0.5, 1.0]
    return K, T, np.full((size, size), depth_value)


def test_observed_samples_frustum_occlusion_and_holes():
    pts, _ = sample_mesh_points(_square(), SAMPLES, seed=1)
    K, T, depth = _top_view()
    seen = observed_samples(pts, [(K, T, depth)])
    in_view = (pts[:, 0] < 0.25 + 0.32 - 0.01) & (np.abs(pts[:, 1] - 0.5) < 0.32 - 0.01)
    out_view = (pts[:, 0] > 0.25 + 0.32 + 0.01) | (np.abs(pts[:, 1] - 0.5) > 0.32 + 0.01)
    assert seen[in_view].all() and not seen[out_view].any()
    assert abs(seen.mean() - 0.57 * 0.64) < 0.02
    # a surface 0.5 m in front hides the square; depth holes observe nothing; nor does a camera facing away
    assert not observed_samples(pts, [(K, T, np.full_like(depth, 0.5))]).any()
    holes = depth.copy()
    holes[:, :32] = 0.0  # image columns u < 32: world x < 0.25 + 0.005
    seen_h = observed_samples(pts, [(K, T, holes)])
    assert not seen_h[pts[:, 0] < 0.24].any() and seen_h[in_view & (pts[:, 0] > 0.26)].all()
    away = T.copy()
    away[:3, :3] = np.diag([1.0, 1.0, 1.0])  # forward = +z, away from the square
    assert not observed_samples(pts, [(K, away, depth)]).any()
    # two views: the union
    K2, T2, d2 = _top_view()
    T2[:3, 3] = [0.75, 0.5, 1.0]
    both = observed_samples(pts, [(K, T, depth), (K2, T2, d2)])
    assert both.mean() > seen.mean() + 0.25 and (both | ~seen).all()
    with pytest.raises(MetricInputError, match="view 0"):
        observed_samples(pts, [(K[:2], T, depth)])


def test_metrics_against_the_observed_surface():
    """A map of the left half, seen by a camera over the left half: complete on what it saw."""
    geo = _square((0, 0, 0, 0))
    left = _grid(0, 0.5)
    view = _top_view()
    full = reconstruction_metrics(left, geo, num_samples=SAMPLES)
    seen = reconstruction_metrics(left, geo, num_samples=SAMPLES, views=[view])
    assert abs(full["completion_ratio"] - 0.57) < 0.02 and "observed_fraction" not in full
    assert seen["completion_ratio"] > 0.99 and abs(seen["observed_fraction"] - 0.57 * 0.64) < 0.02
    assert seen["accuracy"] == full["accuracy"] and seen["precision"] == full["precision"]
    assert seen["completion"] < full["completion"]
    labels = np.zeros(len(left), dtype=np.int64)
    assert abs(miou_3d(left, labels, geo, num_samples=SAMPLES) - 0.57) < 0.02
    assert miou_3d(left, labels, geo, num_samples=SAMPLES, views=[view]) > 0.99
    # nothing observed: completion infinite, ratios 0
    none = reconstruction_metrics(left, geo, num_samples=SAMPLES, views=[(view[0], view[1], np.zeros((64, 64)))])
    assert none["observed_fraction"] == 0.0 and none["completion_ratio"] == 0.0 and none["completion"] == float("inf")
