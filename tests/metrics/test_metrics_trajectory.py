import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from gs4.metrics import MetricInputError, align_trajectory, ate_rmse, match_trajectories, relative_pose_error


def _random_trajectory(m, rng):
    T = np.tile(np.eye(4), (m, 1, 1))
    T[:, :3, :3] = Rotation.random(m, random_state=rng.integers(1 << 30)).as_matrix()
    T[:, :3, 3] = np.cumsum(rng.normal(scale=0.05, size=(m, 3)), axis=0) + rng.normal(scale=1.0, size=3)
    return T


def _random_rigid(rng):
    G = np.eye(4)
    G[:3, :3] = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
    G[:3, 3] = rng.normal(scale=2.0, size=3)
    return G


def test_ate_recovers_a_known_rigid_transform():
    rng = np.random.default_rng(0)
    T_ref = _random_trajectory(200, rng)
    G = _random_rigid(rng)  # est world -> ref world
    T_est = np.linalg.inv(G)[None] @ T_ref
    assert ate_rmse(T_est, T_ref) < 1e-9
    a = align_trajectory(T_est[:, :3, 3], T_ref[:, :3, 3])
    np.testing.assert_allclose(a.matrix.numpy(), G, atol=1e-9)
    assert a.scale == 1.0
    # noisy: the error is the noise (minus the little the 6 DoF absorb)
    sigma = 0.01
    T_noisy = T_est.copy()
    T_noisy[:, :3, 3] += rng.normal(scale=sigma, size=(200, 3))
    ate = ate_rmse(torch.as_tensor(T_noisy, dtype=torch.float32), torch.as_tensor(T_ref))
    assert 0.85 * math.sqrt(3) * sigma < ate < 1.1 * math.sqrt(3) * sigma


def test_alignment_matches_scipy_kabsch():
    rng = np.random.default_rng(1)
    est = rng.normal(size=(50, 3))
    ref = est @ Rotation.random(random_state=3).as_matrix().T + 0.3 + rng.normal(scale=0.2, size=(50, 3))
    a = align_trajectory(est, ref)
    rot, _ = Rotation.align_vectors(ref - ref.mean(0), est - est.mean(0))
    np.testing.assert_allclose(a.rotation.numpy(), rot.as_matrix(), atol=1e-8)
    np.testing.assert_allclose(a.translation.numpy(), ref.mean(0) - rot.as_matrix() @ est.mean(0), atol=1e-8)
    assert abs(np.linalg.det(a.rotation.numpy()) - 1) < 1e-10


def test_mirrored_points_still_give_a_rotation():
    rng = np.random.default_rng(2)
    est = rng.normal(size=(30, 3))
    ref = est * np.array([1.0, 1.0, -1.0])  # a reflection: the best rotation is not it
    a = align_trajectory(est, ref)
    assert abs(float(torch.linalg.det(a.rotation)) - 1) < 1e-10


def test_scale_alignment():
    rng = np.random.default_rng(3)
    T_ref = _random_trajectory(40, rng)
    T_est = T_ref.copy()
    T_est[:, :3, 3] = 0.5 * T_ref[:, :3, 3] + 1.0
    assert ate_rmse(T_est, T_ref) > 0.05
    assert ate_rmse(T_est, T_ref, with_scale=True) < 1e-9
    assert abs(align_trajectory(T_est[:, :3, 3], T_ref[:, :3, 3], with_scale=True).scale - 2.0) < 1e-9


def test_relative_pose_error():
    rng = np.random.default_rng(4)
    T_ref = _random_trajectory(20, rng)
    G = _random_rigid(rng)
    assert relative_pose_error(G[None] @ T_ref, T_ref)["trans_rmse"] < 1e-9  # invariant to the world frame
    step = np.eye(4)
    step[0, 3] = 0.01
    step[:3, :3] = Rotation.from_euler("z", 2.0, degrees=True).as_matrix()
    T_est = T_ref.copy()
    for i in range(1, 20):  # each motion gets an extra camera-frame offset
        T_est[i] = T_est[i - 1] @ (np.linalg.inv(T_ref[i - 1]) @ T_ref[i]) @ step
    r = relative_pose_error(T_est, T_ref)
    assert r["pairs"] == 19
    assert abs(r["trans_rmse"] - 0.01) < 1e-9 and abs(r["rot_rmse_deg"] - 2.0) < 1e-6
    assert math.isnan(relative_pose_error(T_ref[:1], T_ref[:1])["trans_rmse"])


def test_match_trajectories_and_bad_input():
    est = {0: np.eye(4), 2: np.eye(4), 5: np.eye(4)}
    ref = {5: 2 * np.eye(4), 0: np.eye(4), 3: np.eye(4)}
    idx, T_est, T_ref = match_trajectories(est, ref)
    assert idx == [0, 5] and T_est.shape == (2, 4, 4) and T_ref[1, 0, 0] == 2
    with pytest.raises(MetricInputError, match=r"\[M, 4, 4\]"):
        ate_rmse(np.eye(4), np.eye(4))
    with pytest.raises(MetricInputError, match="equal"):
        ate_rmse(np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (2, 1, 1)))
    bad = np.tile(np.eye(4), (2, 1, 1))
    bad[0, 0, 3] = np.nan
    with pytest.raises(MetricInputError, match="non-finite"):
        ate_rmse(bad, bad)
