"""Trajectory metrics (evo) on estimates made from the shipped V1_01 ground truth by a known
rigid transform and known noise."""

import numpy as np
import pytest

from msckf_jax.pipeline.evaluation import ate_rmse, evaluate
from tests.helpers import N_POSES, moved


@pytest.fixture(scope="module")
def gt(v101_groundtruth):
    return v101_groundtruth


def kabsch_errors(p, p_ref):
    """Position errors (m) after the least-squares rigid fit of ``p`` onto ``p_ref``: an
    independent reference for evo's Umeyama alignment."""
    mu, mu_ref = p.mean(axis=0), p_ref.mean(axis=0)
    U, _, Vt = np.linalg.svd((p_ref - mu_ref).T @ (p - mu))
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return np.linalg.norm((p - mu) @ R.T + mu_ref - p_ref, axis=1)


def test_se3_ate_is_the_noise_and_matches_a_kabsch_fit(gt):
    est = moved(gt, [0.1, -0.2, 1.0], [3.0, -1.0, 0.5], noise_m=0.05)
    exact = moved(gt, [0.1, -0.2, 1.0], [3.0, -1.0, 0.5])
    noise_rms = np.sqrt(np.mean(np.sum((est.p_n - exact.p_n) ** 2, axis=1)))
    ev = evaluate(est, gt)
    se3 = ev.ate["SE(3)"]
    assert se3.count == N_POSES
    # the true transform is one candidate, so the fit can only lower the error, by ~6/(3N)
    assert noise_rms * 0.99 < se3.rmse <= noise_rms + 1e-12
    err = kabsch_errors(est.p_n, gt.p_n[:N_POSES])
    assert abs(se3.rmse - np.sqrt(np.mean(err**2))) < 1e-9
    assert abs(se3.max - err.max()) < 1e-9 and abs(se3.mean - err.mean()) < 1e-9
    assert ate_rmse(est, gt) == se3.rmse


def test_position_yaw_alignment_recovers_yaw_and_translation_but_not_roll(gt):
    yawed = evaluate(moved(gt, [0.0, 0.0, 2.5], [-4.0, 2.0, 1.0]), gt)
    assert yawed.ate["position+yaw"].rmse < 1e-9
    assert yawed.ate["SE(3)"].rmse < 1e-9
    rolled = evaluate(moved(gt, [0.05, 0.0, 2.5], [-4.0, 2.0, 1.0]), gt)
    assert rolled.ate["SE(3)"].rmse < 1e-9
    assert rolled.ate["position+yaw"].rmse > 0.02  # 0.05 rad of roll over a few metres


def test_rpe_of_a_rigidly_offset_trajectory_is_zero(gt):
    ev = evaluate(moved(gt, [0.3, -0.1, 2.0], [10.0, 5.0, -2.0]), gt)
    assert ev.rpe_delta_m == 1.0 and ev.rpe.count > 5
    assert ev.rpe.max < 1e-9
    noisy = evaluate(moved(gt, [0.3, -0.1, 2.0], [10.0, 5.0, -2.0], noise_m=0.05), gt)
    assert 0.03 < noisy.rpe.rmse < 0.15  # difference of two 0.05 m-per-axis noises: ~0.12 m
