"""Analytic Jacobians of augmentation, measurement and triangulation against jax.jacfwd."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core.augment import clone_jacobian, clone_pose
from msckf_jax.core.geometry import quat_from_rotvec, quat_mul, quat_to_rot, skew, so3_exp, so3_log
from msckf_jax.core.state import calibration
from msckf_jax.core.triangulate import (
    inverse_depth_jacobian,
    inverse_depth_residual,
    relative_poses,
)
from msckf_jax.core.update import feature_blocks, projection_jacobian
from tests.helpers import assert_jacobian, random_nav

RNG = np.random.default_rng(7)


def _rot(v):
    return quat_from_rotvec(jnp.asarray(v, dtype=float))


def _perturbed_clone(nav, omega_b, calib, delta0, dx):
    """The clone pose of `clone_pose` with the IMU and calibration errors ``dx`` (22,) put into
    the estimate (navigation conventions: estimate = truth + error, ``R_est = (I - [phi x]) R``,
    the gyro drift's ``eps = true - estimate``)."""
    nav_est = nav._replace(q_nb=quat_mul(quat_from_rotvec(-dx[0:3]), nav.q_nb),
                           v_n=nav.v_n + dx[3:6], p_n=nav.p_n + dx[6:9],
                           bg_b=nav.bg_b - dx[9:12])
    calib_est = calib._replace(q_bc=quat_mul(quat_from_rotvec(-dx[15:18]), calib.q_bc),
                               p_bc=calib.p_bc + dx[18:21],
                               time_offset_s=calib.time_offset_s + dx[21])
    return clone_pose(nav_est, omega_b, calib_est, delta0 + dx[21])


@pytest.mark.parametrize("seed,delta", [(0, 0.0), (1, 0.01), (2, -0.03), (3, 1e-5), (4, 0.2)])
def test_clone_jacobian_with_calibration(seed, delta, config):
    """J (6 x 22) of eq (18), extended to the extrinsic and the time offset, is the derivative
    of the clone's error w.r.t. the IMU and calibration errors, for clone extrapolations of
    ``delta`` s (0: eq (18) itself; 0.2 s: far beyond any real offset, so every term shows)."""
    rng = np.random.default_rng(seed)
    nav = random_nav(rng)
    omega_b = jnp.asarray(rng.normal(size=3))
    calib = calibration(config.camera.R_bc @ np.asarray(so3_exp(jnp.asarray(
        rng.normal(size=3) * 0.1))), config.camera.p_bc * (1 + seed), 0.003)

    def clone_error(dx):
        q_c_est, p_c_est = _perturbed_clone(nav, omega_b, calib, delta, dx)
        q_c, p_c = clone_pose(nav, omega_b, calib, delta)
        phi_c = so3_log(quat_to_rot(q_c) @ quat_to_rot(q_c_est).T)
        return jnp.concatenate([phi_c, p_c_est - p_c])

    J = clone_jacobian(nav, omega_b, calib, delta)
    jac = assert_jacobian(J, clone_error, jnp.zeros(22), atol=1e-11)
    # the sign of the lever-arm and time-offset terms matters: the other signs are caught
    assert np.abs(J.at[3:6, 0:3].multiply(-1) - jac).max() > 1e-3
    assert np.abs(J.at[:, 21].multiply(-1) - jac).max() > 1e-3
    # with delta = 0 it is eq (18): phi_C = phi, dp_C = dp + [(R_nb p_bc) x] phi
    if delta == 0.0:
        R_nb = quat_to_rot(nav.q_nb)
        np.testing.assert_allclose(J[3:6, 0:3], skew(R_nb @ calib.p_bc), atol=1e-15)
        np.testing.assert_allclose(J[:, 9:12], 0.0, atol=0)


def _window(rng, n, spread):
    q_nc = jnp.stack([_rot(rng.normal(size=3) * 0.2) for _ in range(n)])
    p_nc = jnp.asarray(rng.normal(size=(n, 3)) * spread)
    return q_nc, p_nc


@pytest.mark.parametrize("depth,spread", [(5.0, 0.5), (40.0, 0.05), (0.5, 0.2)])
def test_measurement_jacobians_eq36(depth, spread):
    """H_x (per clone, w.r.t. [phi_C, dp_C]) and H_f of eq (36), with the 1/Z erratum."""
    n = 5
    q_nc, p_nc = _window(RNG, n, spread)
    R_nc0 = quat_to_rot(q_nc[0])
    p_f = p_nc[0] + R_nc0 @ jnp.array([0.3, -0.2, 1.0]) * depth
    obs = jnp.array([True, True, False, True, True])
    xy = jnp.zeros((n, 2))

    def predict(dx, p):
        d = dx.reshape(n, 6)
        q_true = quat_mul(quat_from_rotvec(d[:, 0:3]), q_nc)  # truth = estimate (-) error
        p_true = p_nc - d[:, 3:6]
        p_c = jnp.einsum("iba,ib->ia", quat_to_rot(q_true), p - p_true)
        return p_c[:, :2] / p_c[:, 2:3]

    b = feature_blocks(p_f, xy, obs, q_nc, p_nc)
    jac_x = jax.jacfwd(predict)(jnp.zeros(6 * n), p_f).reshape(n, 2, n, 6)
    jac_f = jax.jacfwd(lambda p: predict(jnp.zeros(6 * n), p))(p_f)
    for i in range(n):
        expected = jac_x[i, :, i] if obs[i] else np.zeros((2, 6))
        assert np.abs(b.H_c[i] - expected).max() < 1e-10 * max(1, np.abs(expected).max())
        assert np.abs(b.H_f[i] - (jac_f[i] if obs[i] else 0)).max() < 1e-10
        # only the own clone's block is nonzero
        others = np.delete(np.asarray(jac_x[i]), i, axis=1)
        assert np.abs(others).max() == 0.0
    assert np.allclose(b.r, -np.where(obs[:, None], predict(jnp.zeros(6 * n), p_f), 0.0))


def test_projection_jacobian_has_one_over_z():
    p_c = jnp.array([0.4, -0.3, 2.5])
    jac = assert_jacobian(projection_jacobian(p_c), lambda p: p[:2] / p[2], p_c, atol=1e-14)
    x, y, z = p_c
    seed_printed = np.array([[1, 0, -x / z**2], [0, 1, -y / z**2]])
    assert np.abs(seed_printed - jac).max() > 0.1


@pytest.mark.parametrize("spread", [0.5, 1e-4])
def test_triangulation_jacobian(spread):
    """GN Jacobian de/dy on random and near-degenerate (tiny baseline) geometry."""
    n = 6
    q_nc, p_nc = _window(RNG, n, spread)
    R_nc = quat_to_rot(q_nc)
    R_iA, t_iA = relative_poses(R_nc, p_nc, 2)
    y = jnp.array([0.1, -0.05, 0.2])
    xy = jnp.asarray(RNG.normal(size=(n, 2)) * 0.1)
    assert_jacobian(inverse_depth_jacobian(y, R_iA, t_iA),
                    lambda v: inverse_depth_residual(v, xy, R_iA, t_iA), y, atol=1e-10)
