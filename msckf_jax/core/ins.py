"""INS mechanization (eq 2-6), error model (eq 7-12) and covariance propagation.

The error-state transition `transition_matrix` is the exact Jacobian of one step of the
discrete mechanization with respect to the error state (so it agrees with autodiff to machine
precision); to first order in ``dt`` it is ``expm(F dt)`` with F of eq (11) including the
erratum ``-1/tau`` on the Markov diagonal. Process noise enters through G of eq (12) and is
discretized by the trapezoid ``Q_d = 0.5 (Phi G Q G^T Phi^T + G Q G^T) dt``.
Covariance propagation touches only the 15x15 IMU block per sample and applies the accumulated
transition to the IMU-clone cross-covariance once per chunk: O(15^3) per sample plus
O(15^2 6N) per chunk.
"""

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.core.geometry import (
    quat_from_rotvec,
    quat_mul,
    quat_normalize,
    quat_to_rot,
    skew,
    so3_left_jacobian,
)
from msckf_jax.core.state import (
    ATT,
    BA,
    BG,
    IMU_DIM,
    POS,
    VEL,
    FilterState,
    ImuChunk,
    NavState,
    with_rows,
)


def gravity_n(gravity: float) -> jnp.ndarray:
    """Gravity vector in the navigation frame (z up), m/s^2."""
    return jnp.array([0.0, 0.0, -gravity])


def markov_decay(dt, tau):
    """Discrete first-order Markov factor ``exp(-dt / tau)`` of eq (8)."""
    return jnp.exp(-dt / tau)


def mechanize(nav: NavState, dt, gyro_b, accel_b, noise, gravity: float) -> NavState:
    """One INS step of length ``dt`` (s) with bias-corrected rate and specific force, eq (2)-(6)."""
    dtheta_b = (gyro_b - nav.bg_b) * dt
    dv_b = (accel_b - nav.ba_b) * dt
    R_nb = quat_to_rot(nav.q_nb)
    q_nb = quat_normalize(quat_mul(nav.q_nb, quat_from_rotvec(dtheta_b)))
    v_n = nav.v_n + R_nb @ (dv_b + 0.5 * jnp.cross(dtheta_b, dv_b)) + gravity_n(gravity) * dt
    p_n = nav.p_n + 0.5 * (nav.v_n + v_n) * dt
    return NavState(
        t=nav.t + dt,
        q_nb=q_nb,
        v_n=v_n,
        p_n=p_n,
        bg_b=markov_decay(dt, noise.tau_gyro) * nav.bg_b,
        ba_b=markov_decay(dt, noise.tau_accel) * nav.ba_b,
    )


def error_model(R_nb, f_n, noise):
    """Continuous error dynamics ``chi' = F chi + G w``: F eq (11a), G eq (12).

    ``f_n``: bias-corrected specific force in n (m/s^2). ``w`` = [gyro white, accel white,
    gyro Markov driving, accel Markov driving], 12-D.
    """
    F = jnp.zeros((IMU_DIM, IMU_DIM))
    F = F.at[ATT, BG].set(-R_nb)
    F = F.at[VEL, ATT].set(skew(f_n))
    F = F.at[VEL, BA].set(R_nb)
    F = F.at[POS, VEL].set(jnp.eye(3))
    F = F.at[BG, BG].set(-jnp.eye(3) / noise.tau_gyro)
    F = F.at[BA, BA].set(-jnp.eye(3) / noise.tau_accel)
    G = jnp.zeros((IMU_DIM, 12))
    G = G.at[ATT, 0:3].set(-R_nb)
    G = G.at[VEL, 3:6].set(R_nb)
    G = G.at[BG, 6:9].set(jnp.eye(3))
    G = G.at[BA, 9:12].set(jnp.eye(3))
    return F, G


def gap_noise_psd(gyro_density: float, accel_density: float) -> np.ndarray:
    """The densities (12,) of `white_noise_psd`'s ``w`` inside an IMU gap: the interpolated
    rate and specific force with ``gyro_density`` (rad/s/sqrt(Hz)) and ``accel_density``
    (m/s^2/sqrt(Hz)); the biases' random walks as measured (0 here: the larger is kept)."""
    return np.concatenate([np.full(3, gyro_density**2), np.full(3, accel_density**2),
                           np.zeros(6)])  # numpy: a constant the programs close over


def white_noise_psd(noise) -> jnp.ndarray:
    """Diagonal power spectral densities of ``w`` (12-D) for G of eq (12)."""
    return jnp.concatenate([
        jnp.full(3, noise.gyro_noise_density**2),
        jnp.full(3, noise.accel_noise_density**2),
        jnp.full(3, noise.gyro_drift_noise**2),
        jnp.full(3, noise.accel_bias_noise**2),
    ])


def transition_matrix(nav: NavState, dt, gyro_b, accel_b, noise) -> jnp.ndarray:
    """Error-state transition ``Phi`` (15x15) of the step `mechanize` takes from ``nav``."""
    dtheta_b = (gyro_b - nav.bg_b) * dt
    dv_b = (accel_b - nav.ba_b) * dt
    R_nb = quat_to_rot(nav.q_nb)
    dv_sf_n = R_nb @ (dv_b + 0.5 * jnp.cross(dtheta_b, dv_b))
    d_dv_d_eps = -0.5 * dt * R_nb @ skew(dv_b)
    d_dv_d_nabla = dt * R_nb @ (jnp.eye(3) + 0.5 * skew(dtheta_b))
    Phi = jnp.eye(IMU_DIM)
    Phi = Phi.at[ATT, BG].set(-dt * R_nb @ so3_left_jacobian(dtheta_b))
    Phi = Phi.at[VEL, ATT].set(skew(dv_sf_n))
    Phi = Phi.at[VEL, BG].set(d_dv_d_eps)
    Phi = Phi.at[VEL, BA].set(d_dv_d_nabla)
    Phi = Phi.at[POS, ATT].set(0.5 * dt * skew(dv_sf_n))
    Phi = Phi.at[POS, VEL].set(dt * jnp.eye(3))
    Phi = Phi.at[POS, BG].set(0.5 * dt * d_dv_d_eps)
    Phi = Phi.at[POS, BA].set(0.5 * dt * d_dv_d_nabla)
    Phi = Phi.at[BG, BG].set(markov_decay(dt, noise.tau_gyro) * jnp.eye(3))
    Phi = Phi.at[BA, BA].set(markov_decay(dt, noise.tau_accel) * jnp.eye(3))
    return Phi


def transition_matrix_fej(nav_fej: NavState, nav_next: NavState, dt, gyro_b, accel_b, noise,
                          gravity: float) -> jnp.ndarray:
    """``Phi`` of a step that ended at ``nav_next``, at the first estimate ``nav_fej`` of its
    start (first-estimate Jacobians; Huang, Mourikis and Roumeliotis).

    The attitude enters through ``R_nb`` of ``nav_fej`` and the attitude-to-velocity and
    -position blocks through the first estimates' change, ``[(v' - v - g dt) x]`` and
    ``[(p' - p - v dt - g dt^2 / 2) x]``, so that ``Phi`` maps the unobservable directions
    (global position, yaw) at ``nav_fej`` onto those at ``nav_next`` exactly. With
    ``nav_fej`` the step's own start it equals `transition_matrix`.
    """
    Phi = transition_matrix(nav_fej, dt, gyro_b, accel_b, noise)
    g_n = gravity_n(gravity)
    dv_n = nav_next.v_n - nav_fej.v_n - g_n * dt
    dp_n = nav_next.p_n - nav_fej.p_n - nav_fej.v_n * dt - 0.5 * g_n * dt**2
    return Phi.at[VEL, ATT].set(skew(dv_n)).at[POS, ATT].set(skew(dp_n))


def discrete_noise(Phi, nav: NavState, dt, accel_b, noise, unmeasured=0.0,
                   gap_psd=None) -> jnp.ndarray:
    """Trapezoidal ``Q_d`` (15x15, PSD) over a step of ``dt`` s; where ``unmeasured`` (1.0:
    inside an IMU gap) the measurement noise's densities are ``gap_psd`` (12,) instead."""
    R_nb = quat_to_rot(nav.q_nb)
    _, G = error_model(R_nb, R_nb @ (accel_b - nav.ba_b), noise)
    psd = white_noise_psd(noise)
    if gap_psd is not None:
        psd = psd + unmeasured * jnp.maximum(gap_psd - psd, 0.0)
    GQG = (G * psd) @ G.T
    return 0.5 * dt * (Phi @ GQG @ Phi.T + GQG)


def _symmetrize(P):
    return 0.5 * (P + P.T)


def propagate(state: FilterState, chunk: ImuChunk, noise, gravity: float,
              fej: bool = False, gap_psd=None) -> FilterState:
    """Propagate the nominal state and covariance through the intervals of ``chunk``;
    ``gap_psd`` (12,): the noise densities of its ``unmeasured`` intervals (`gap_noise_psd`).

    ``fej``: the transition of each step at the first estimate of its start
    (`transition_matrix_fej`); only the chunk's first step can differ, as updates come between
    chunks. The propagated state is its own first estimate (``state.nav_fej``).

    The nominal states come first (a scan of `mechanize` alone); every step's ``Phi`` and
    ``Q_d`` then at once (vmapped over the steps); the scan over the covariance is left with
    ``P = Phi P Phi^T + Q_d``: a step of the scan costs a few operations, not a hundred."""
    def mechanized(nav, sample):
        nav_next = mechanize(nav, sample.dt, sample.gyro_b, sample.accel_b, noise, gravity)
        return nav_next, nav_next

    nav, navs = jax.lax.scan(mechanized, state.nav, chunk)
    start = jax.tree_util.tree_map(lambda x0, xs: jnp.concatenate([x0[None], xs[:-1]]),
                                   state.nav, navs)  # each step's start
    moved = chunk.dt > 0  # padding (dt = 0) leaves everything as it is
    if fej:  # the first estimate: the chunk's own until a step has moved, then the nominal
        fresh = jnp.concatenate([jnp.zeros(1, bool), jnp.cumsum(moved)[:-1] > 0])
        lin = jax.tree_util.tree_map(
            lambda x0, xs: jnp.where(fresh.reshape((-1,) + (1,) * x0.ndim), xs, x0[None]),
            state.nav_fej, start)._replace(bg_b=start.bg_b, ba_b=start.ba_b)
        Phi = jax.vmap(transition_matrix_fej, (0, 0, 0, 0, 0, None, None))(
            lin, navs, chunk.dt, chunk.gyro_b, chunk.accel_b, noise, gravity)
        Phi = jnp.where(moved[:, None, None], Phi, jnp.eye(IMU_DIM))
        nav_fej = jax.tree_util.tree_map(lambda a, b: jnp.where(jnp.any(moved), a, b), nav,
                                         state.nav_fej)
    else:
        lin, nav_fej = start, nav
        Phi = jax.vmap(transition_matrix, (0, 0, 0, 0, None))(start, chunk.dt, chunk.gyro_b,
                                                              chunk.accel_b, noise)
    Q = jax.vmap(discrete_noise, (0, 0, 0, 0, None, 0, None))(
        Phi, lin, chunk.dt, chunk.accel_b, noise, chunk.unmeasured, gap_psd)

    def covariance(carry, step):
        P_ii, Phi_acc = carry
        Phi_k, Q_k = step
        return (_symmetrize(Phi_k @ P_ii @ Phi_k.T + Q_k), Phi_k @ Phi_acc), None

    P = state.P
    (P_ii, Phi_acc), _ = jax.lax.scan(covariance, (P[:IMU_DIM, :IMU_DIM], jnp.eye(IMU_DIM)),
                                      (Phi, Q))
    omega_b = _last_moved(chunk.gyro_b, moved, state.omega_b)
    P = with_rows(P, 0, jnp.concatenate([P_ii, Phi_acc @ P[:IMU_DIM, IMU_DIM:]], axis=1))
    return state._replace(nav=nav, nav_fej=nav_fej, omega_b=omega_b, P=P)


def _last_moved(rows, moved, default):
    """The last of ``rows`` (K, ...) where ``moved`` (K,), else ``default``."""
    index = jnp.max(jnp.where(moved, jnp.arange(moved.shape[0]), -1))
    return jnp.where(index >= 0, rows[jnp.maximum(index, 0)], default)
