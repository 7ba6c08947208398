"""INS mechanization and error propagation against autodiff of the nonlinear error map."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from msckf_jax.core import ins
from msckf_jax.core.filter import make_filter
from msckf_jax.core.geometry import quat_from_rotvec, quat_mul, quat_to_rot, so3_log
from msckf_jax.core.state import BG, ImuChunk, NavState, initial_state, nav_state
from tests.helpers import assert_jacobian, compiled_variants

GRAVITY = 9.81
RNG = np.random.default_rng(1)


def _noise(config, tau_gyro, tau_accel):
    return config.noise._replace(tau_gyro=tau_gyro, tau_accel=tau_accel)


def _random_nav(rng, rate_scale=1.0):
    return nav_state(
        t=0.0,
        q_nb=np.asarray(quat_from_rotvec(jnp.asarray(rng.normal(size=3)))),
        v_n=rng.normal(size=3) * 3.0,
        p_n=rng.normal(size=3) * 10.0,
        bg_b=rng.normal(size=3) * 0.05,
        ba_b=rng.normal(size=3) * 0.3,
    )


def inject(true: NavState, dx) -> NavState:
    """Estimate = truth + error, with the error state of `msckf_jax.core.state`."""
    phi, dv, dp, eps, nabla = dx[0:3], dx[3:6], dx[6:9], dx[9:12], dx[12:15]
    return true._replace(
        q_nb=quat_mul(quat_from_rotvec(-phi), true.q_nb),
        v_n=true.v_n + dv,
        p_n=true.p_n + dp,
        bg_b=true.bg_b - eps,
        ba_b=true.ba_b - nabla,
    )


def error(est: NavState, true: NavState):
    """Inverse of `inject`: the 15-D error of ``est`` with respect to ``true``."""
    phi = so3_log(quat_to_rot(true.q_nb) @ quat_to_rot(est.q_nb).T)
    return jnp.concatenate([
        phi, est.v_n - true.v_n, est.p_n - true.p_n, true.bg_b - est.bg_b, true.ba_b - est.ba_b
    ])


def test_inject_error_roundtrip():
    true = _random_nav(RNG)
    dx = jnp.asarray(RNG.normal(size=15) * 0.01)
    assert np.allclose(error(inject(true, dx), true), dx, atol=1e-12)


CASES = [(RNG.integers(1 << 30), dt, scale) for dt in (0.005, 0.02) for scale in (1.0, 8.0)]


@pytest.mark.parametrize("seed,dt,scale", CASES)
def test_transition_matches_autodiff(config, seed, dt, scale):
    """Phi is the exact Jacobian of the discrete error map (random states and rates)."""
    rng = np.random.default_rng(seed)
    noise = _noise(config, *rng.uniform(5.0, 500.0, size=2))
    true = _random_nav(rng)
    gyro = jnp.asarray(rng.normal(size=3) * scale)
    accel = jnp.asarray(rng.normal(size=3) * 3 * scale + np.array([0, 0, GRAVITY]))

    def error_map(dx):
        step = lambda nav: ins.mechanize(nav, dt, gyro, accel, noise, GRAVITY)  # noqa: E731
        return error(step(inject(true, dx)), step(true))

    Phi = ins.transition_matrix(true, dt, gyro, accel, noise)
    jac = assert_jacobian(Phi, error_map, jnp.zeros(15), atol=1e-10, relative=True)
    # The seed's printed eq (11b), +1/tau on the Markov diagonal, is caught:
    Phi_wrong = Phi.at[BG, BG].set(np.exp(dt / noise.tau_gyro) * np.eye(3))
    assert np.abs(Phi_wrong - jac).max() > 1e3 * np.abs(Phi - jac).max() + 1e-9


def _error_rates(true, gyro, accel, noise, dx, w):
    """d/dt of the error at ``dx``, with white noise ``w`` (12-D) driving the truth."""

    def err_after(h):
        est = ins.mechanize(inject(true, dx), h, gyro, accel, noise, GRAVITY)
        tru = ins.mechanize(true, h, gyro - w[0:3], accel - w[3:6], noise, GRAVITY)
        tru = tru._replace(bg_b=tru.bg_b + h * w[6:9], ba_b=tru.ba_b + h * w[9:12])
        return error(est, tru)

    return jax.jvp(err_after, (0.0,), (1.0,))[1]


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_continuous_F_and_G_against_autodiff(config, seed):
    """F eq (11a) with -1/tau and G eq (12) are the linearized continuous error dynamics."""
    rng = np.random.default_rng(seed)
    noise = _noise(config, *rng.uniform(5.0, 500.0, size=2))
    true = _random_nav(rng)
    gyro = jnp.asarray(rng.normal(size=3))
    accel = jnp.asarray(rng.normal(size=3) * 3 + np.array([0, 0, GRAVITY]))
    zeros15, zeros12 = jnp.zeros(15), jnp.zeros(12)
    R_nb = quat_to_rot(true.q_nb)
    F, G = ins.error_model(R_nb, R_nb @ (accel - true.ba_b), noise)
    F_ad = assert_jacobian(F, lambda dx: _error_rates(true, gyro, accel, noise, dx, zeros12),
                           zeros15, atol=1e-10)
    assert_jacobian(G, lambda w: _error_rates(true, gyro, accel, noise, zeros15, w), zeros12,
                    atol=1e-10)
    F_wrong = F.at[BG, BG].set(np.eye(3) / noise.tau_gyro)
    assert np.abs(F_wrong - F_ad).max() > 1e-3


def test_covariance_stays_spd_over_1e5_steps(config):
    """Extreme but valid rates (10 rad/s, 5 g) for 10^5 steps of 5 ms."""
    n = 100_000
    rng = np.random.default_rng(5)
    t = np.arange(n) * 0.005
    gyro = 10.0 * np.sin(np.outer(t, [1.3, 0.7, 2.1]) + rng.uniform(0, 6, 3))
    accel = 50.0 * np.cos(np.outer(t, [0.9, 1.7, 0.4]) + rng.uniform(0, 6, 3))
    chunk = ImuChunk(jnp.full(n, 0.005), jnp.asarray(gyro), jnp.asarray(accel), jnp.zeros(n))
    state = initial_state(_random_nav(rng), config.noise, config.filter.max_clones,
                          config.filter.max_features)
    out = make_filter(config).propagate(state, chunk, config.noise)
    P = np.asarray(out.P[:15, :15])
    assert np.all(np.isfinite(P))
    assert np.abs(P - P.T).max() <= 1e-12 * np.abs(P).max()
    assert np.linalg.eigvalsh(P).min() > 0.0


def test_padding_intervals_are_identity(config):
    state = initial_state(_random_nav(RNG), config.noise, config.filter.max_clones,
                          config.filter.max_features)
    chunk = ImuChunk(jnp.zeros(8), jnp.ones((8, 3)), jnp.ones((8, 3)), jnp.zeros(8))
    out = make_filter(config).propagate(state, chunk, config.noise)
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(state)):
        assert np.array_equal(a, b)


def test_no_recompilation_between_calls(config):
    state = initial_state(_random_nav(RNG), config.noise, config.filter.max_clones,
                          config.filter.max_features)
    K = config.filter.max_imu_per_frame
    propagate = jax.jit(chex.assert_max_traces(ins.propagate, n=1),
                        static_argnames=("gravity",))
    for seed in range(3):
        r = np.random.default_rng(seed)
        chunk = ImuChunk(jnp.asarray(r.uniform(0, 0.01, K)), jnp.asarray(r.normal(size=(K, 3))),
                         jnp.asarray(r.normal(size=(K, 3))), jnp.zeros(K))
        noise = config.noise._replace(gyro_noise_density=float(r.uniform(1e-4, 1e-3)))
        state = propagate(state, chunk, noise, gravity=GRAVITY)
    assert compiled_variants(propagate) == 1


def test_propagated_covariance_gradients_match_finite_differences(config):
    """`jax.test_util.check_grads`: d(propagated P)/d(noise) in forward and reverse mode
    against finite differences in random directions (the gradients tuning relies on)."""
    state = initial_state(_random_nav(np.random.default_rng(5)), config.noise,
                          config.filter.max_clones, config.filter.max_features)
    r = np.random.default_rng(6)
    chunk = ImuChunk(jnp.full(10, 0.005), jnp.asarray(r.normal(size=(10, 3))),
                     jnp.asarray(r.normal(size=(10, 3)) + [0.0, 0.0, GRAVITY]), jnp.zeros(10))
    names = ("gyro_noise_density", "accel_noise_density", "gyro_drift_noise",
             "accel_bias_noise", "tau_gyro", "tau_accel")

    def log_det_P(log_sigmas):
        noise = config.noise._replace(**dict(zip(names, jnp.exp(log_sigmas))))
        P = ins.propagate(state, chunk, noise, GRAVITY).P[:15, :15]
        return jnp.linalg.slogdet(P)[1]

    x0 = jnp.log(jnp.asarray([getattr(config.noise, n) for n in names]))
    check_grads(log_det_P, (x0,), order=1, modes=("fwd", "rev"), atol=1e-6, rtol=1e-6)


def _yaw_direction(nav: NavState) -> np.ndarray:
    """The unobservable yaw direction of the error state at ``nav``: the error of an estimate
    rotated by a small angle about gravity (z), ``[e_z, -e_z x v, -e_z x p, 0, 0]``."""
    e_z = np.array([0.0, 0.0, 1.0])
    return np.concatenate([e_z, -np.cross(e_z, nav.v_n), -np.cross(e_z, nav.p_n), np.zeros(6)])


@pytest.mark.parametrize("seed", [21, 22])
def test_first_estimate_transition_keeps_the_unobservable_directions(config, seed):
    """`transition_matrix_fej` equals the exact transition when the first estimate is the
    step's start, and maps the yaw and position directions at the first estimate exactly onto
    those after the step when it is not (an update moved the state in between); the exact
    transition at the updated state does not."""
    rng = np.random.default_rng(seed)
    noise = config.noise
    first = _random_nav(rng)
    gyro = jnp.asarray(rng.normal(size=3))
    accel = jnp.asarray(rng.normal(size=3) * 3 + np.array([0, 0, GRAVITY]))
    dt = 0.005
    after = ins.mechanize(first, dt, gyro, accel, noise, GRAVITY)
    same = ins.transition_matrix_fej(first, after, dt, gyro, accel, noise, GRAVITY)
    assert np.abs(same - ins.transition_matrix(first, dt, gyro, accel, noise)).max() < 1e-12
    updated = first._replace(v_n=first.v_n + 0.3, p_n=first.p_n - 0.2,
                             q_nb=quat_mul(quat_from_rotvec(jnp.array([0.02, -0.01, 0.03])),
                                           first.q_nb))
    after = ins.mechanize(updated, dt, gyro, accel, noise, GRAVITY)
    Phi = np.asarray(ins.transition_matrix_fej(first, after, dt, gyro, accel, noise, GRAVITY))
    assert np.abs(Phi @ _yaw_direction(first) - _yaw_direction(after)).max() < 1e-12
    for k in range(3):  # global translations
        d = np.zeros(15)
        d[6 + k] = 1.0
        assert np.abs(Phi @ d - d).max() < 1e-15
    exact = np.asarray(ins.transition_matrix(updated, dt, gyro, accel, noise))
    assert np.abs(exact @ _yaw_direction(first) - _yaw_direction(after)).max() > 1e-4
