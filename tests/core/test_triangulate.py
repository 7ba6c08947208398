"""Triangulation: exact on noiseless views, statistically consistent with its information."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.core.geometry import quat_from_rotvec, quat_to_rot
from msckf_jax.core.triangulate import (
    BAD_DEPTH,
    BAD_REPROJECTION,
    LOW_PARALLAX,
    NOT_CONVERGED,
    OK,
    TOO_FEW_OBSERVATIONS,
    inverse_depth_jacobian,
    relative_poses,
    triangulate,
)

N = 8


def _views(rng, baseline):
    """Cameras along a line looking roughly at +z (n-frame), a point 4 m ahead."""
    rotvecs = rng.normal(size=(N, 3)) * 0.05
    q_nc = jnp.stack([quat_from_rotvec(jnp.asarray(r)) for r in rotvecs])
    p_nc = jnp.asarray(np.linspace(0, baseline, N)[:, None] * np.array([1.0, 0.3, 0.1]))
    p_f = jnp.array([0.4, -0.2, 4.0])
    p_c = jnp.einsum("iba,ib->ia", quat_to_rot(q_nc), p_f - p_nc)
    return q_nc, p_nc, p_f, p_c[:, :2] / p_c[:, 2:3]


def _tri(xy, obs, q_nc, p_nc, cfg):
    frame = jnp.arange(N, dtype=jnp.int32)
    return triangulate(xy, obs, frame, q_nc, p_nc, jnp.ones(N, bool), cfg)


def test_exact_on_noiseless_views(config):
    rng = np.random.default_rng(0)
    q_nc, p_nc, p_f, xy = _views(rng, 1.0)
    obs = jnp.ones(N, bool).at[3].set(False)
    tri = _tri(xy, obs, q_nc, p_nc, config.filter)
    assert int(tri.status) == OK
    assert np.abs(tri.p_f_n - p_f).max() < 1e-9


def test_noise_consistent_with_information(config):
    """1 px noise: the error NEES of y under sigma^2 (J^T J)^-1 averages 3 (3 DoF)."""
    rng = np.random.default_rng(1)
    q_nc, p_nc, p_f, xy = _views(rng, 1.0)
    sigma = 1.0 / 458.0
    obs = jnp.ones(N, bool)
    run = jax.jit(jax.vmap(lambda z: _tri(z, obs, q_nc, p_nc, config.filter)))
    truth = _tri(xy, obs, q_nc, p_nc, config.filter)
    noisy = xy[None] + sigma * jnp.asarray(rng.normal(size=(2000, N, 2)))
    tri = run(noisy)
    assert np.all(np.asarray(tri.status) == OK)
    err = np.asarray(tri.y - truth.y)
    R_iA, t_iA = relative_poses(quat_to_rot(q_nc), p_nc, truth.anchor)
    J = np.asarray(inverse_depth_jacobian(truth.y, R_iA, t_iA)).reshape(-1, 3)
    cov = sigma**2 * np.linalg.inv(J.T @ J)  # the Gauss-Newton information J^T J at the optimum
    nees = np.einsum("ki,ij,kj->k", err, np.linalg.inv(cov), err)
    print(f"\n[triangulation 1 px] mean NEES {nees.mean():.3f} (3 expected), "
          f"depth std {np.std(1 / np.asarray(tri.y[:, 2])):.4f} m")
    assert 2.7 < nees.mean() < 3.3


def test_status_codes(config):
    rng = np.random.default_rng(2)
    q_nc, p_nc, p_f, xy = _views(rng, 1e-4)  # no baseline: no parallax
    assert int(_tri(xy, jnp.ones(N, bool), q_nc, p_nc, config.filter).status) in (
        LOW_PARALLAX, BAD_DEPTH)
    q_nc, p_nc, p_f, xy = _views(rng, 1.0)
    two = jnp.zeros(N, bool).at[0].set(True).at[5].set(True)
    assert int(_tri(xy, two, q_nc, p_nc, config.filter).status) == TOO_FEW_OBSERVATIONS


def test_fit_checks_reject_an_outlier_and_an_unconverged_solve(config):
    """One observation 40 px off: the reprojection check (10 px) rejects the feature; the
    two-view initial guess, not iterated, has not converged on noisy views."""
    rng = np.random.default_rng(4)
    q_nc, p_nc, p_f, xy = _views(rng, 1.0)
    obs = jnp.ones(N, bool)
    frame = jnp.arange(N, dtype=jnp.int32)
    limit = config.filter.max_reprojection_px / 458.0
    ok = triangulate(xy, obs, frame, q_nc, p_nc, obs, config.filter, limit)
    assert int(ok.status) == OK
    bad = xy.at[4, 0].add(40.0 / 458.0)
    assert int(triangulate(bad, obs, frame, q_nc, p_nc, obs, config.filter, limit).status) == (
        BAD_REPROJECTION)
    noisy = xy + jnp.asarray(rng.normal(size=(N, 2))) * 2.0 / 458.0
    no_iterations = dataclasses.replace(config.filter, gn_iterations=0)
    assert int(triangulate(noisy, obs, frame, q_nc, p_nc, obs, no_iterations, limit).status) == (
        NOT_CONVERGED)
    assert int(triangulate(noisy, obs, frame, q_nc, p_nc, obs, config.filter, limit).status) == OK
