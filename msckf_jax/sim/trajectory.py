"""Smooth body trajectories: uniform B-splines of position and attitude quaternion.

The body (IMU) pose is ``p_n(t)`` and ``q_nb(t) = s(t) / |s(t)|``, where ``p_n`` and ``s`` (a
sign-continuous quaternion curve, Hamilton ``[w, x, y, z]``) are uniform B-splines of degree 5 by
default, so position, attitude, velocity, acceleration and angular rate are smooth (C4), analytic
and free of singularities at any rotation angle. A trajectory is fitted by linear least squares to
ground truth (EuRoC csv or TUM) or to a generated path (figure-eight, circle, hover). Every
function is vectorized over time (numpy, float64); times are seconds from the first sample, with
``epoch_ns`` the absolute time of ``t = 0``.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.core.geometry import quat_conj, quat_mul, quat_to_rot, rot_to_quat
from msckf_jax.datasets.groundtruth import load_groundtruth


class Trajectory(NamedTuple):
    """Body (IMU) pose in the navigation frame n as uniform B-splines of time (s)."""

    t_start: float  # s, start of the valid interval
    knot_spacing: float  # s
    ctrl_p_n: np.ndarray  # (M, 3) m, position control points
    ctrl_q: np.ndarray  # (M, 4) quaternion control points; q_nb = s / |s|
    degree: int
    epoch_ns: int  # absolute time (ns) of t = 0; 0 for generated trajectories


class TrajectorySample(NamedTuple):
    """Body kinematics at times ``t``, all in n except the body rate."""

    t: np.ndarray  # (N,) s
    p_n: np.ndarray  # (N, 3) m, body origin
    v_n: np.ndarray  # (N, 3) m/s
    a_n: np.ndarray  # (N, 3) m/s^2, kinematic acceleration (gravity not included)
    R_nb: np.ndarray  # (N, 3, 3) body -> nav
    omega_b: np.ndarray  # (N, 3) rad/s, angular rate of b relative to n, in body axes


@functools.cache
def _basis_matrix(degree: int) -> np.ndarray:
    """Uniform B-spline matrix M: a segment is ``[1, u, .., u^k] @ M @ ctrl[i:i+k+1]``."""
    k = degree
    M = np.zeros((k + 1, k + 1))
    for r in range(k + 1):
        for j in range(k + 1):
            M[r, j] = math.comb(k, r) / math.factorial(k) * sum(
                (-1) ** (s - j) * math.comb(k + 1, s - j) * (k - s) ** (k - r)
                for s in range(j, k + 1)
            )
    return M


def time_span(traj: Trajectory) -> tuple[float, float]:
    """Interval ``(t0, t1)`` (s) on which the trajectory is defined."""
    segments = len(traj.ctrl_p_n) - traj.degree
    return traj.t_start, traj.t_start + segments * traj.knot_spacing


def _segment_weights(t, t_start, knot_spacing, n_ctrl, degree, order):
    """First control index (N,) and basis weights (order+1, N, k+1) of each time's segment."""
    segments = n_ctrl - degree
    s = (np.asarray(t, dtype=np.float64) - t_start) / knot_spacing
    i = np.clip(np.floor(s).astype(np.int64), 0, segments - 1)
    u = s - i
    k = degree
    powers = np.arange(k + 1)
    weights = []
    for r in range(order + 1):
        coef = np.array([math.perm(p, r) if p >= r else 0 for p in powers], dtype=np.float64)
        U = coef * u[:, None] ** np.maximum(powers - r, 0) / knot_spacing**r
        weights.append(U @ _basis_matrix(degree))
    return i, np.stack(weights)


def _spline_eval(ctrl, t, t_start, knot_spacing, degree, order):
    """Value and derivatives up to ``order`` (order+1, N, D) of a spline at times ``t``."""
    i, W = _segment_weights(t, t_start, knot_spacing, len(ctrl), degree, order)
    window = ctrl[i[:, None] + np.arange(degree + 1)]  # (N, k+1, D)
    return np.einsum("rnj,njd->rnd", W, window)


def fit_spline(t, y, t_start, t_end, knot_spacing, degree=5, smoothing=1e-6) -> np.ndarray:
    """Control points (M, D) of the least-squares uniform B-spline through samples ``y`` (N, D).

    ``smoothing`` weighs a second-difference penalty on the control points (relative to the
    data density), which keeps spans without samples well posed.
    """
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n_ctrl = int(math.ceil((t_end - t_start) / knot_spacing - 1e-9)) + degree
    i, W = _segment_weights(t, t_start, knot_spacing, n_ctrl, degree, 0)
    cols = i[:, None] + np.arange(degree + 1)
    AtA = np.zeros((n_ctrl, n_ctrl))
    np.add.at(AtA, (cols[:, :, None], cols[:, None, :]), W[0][:, :, None] * W[0][:, None, :])
    Aty = np.zeros((n_ctrl, y.shape[1]))
    np.add.at(Aty, cols, W[0][:, :, None] * y[:, None, :])
    D2 = np.diff(np.eye(n_ctrl), n=2, axis=0)
    AtA += smoothing * len(t) / n_ctrl * (D2.T @ D2)
    return np.linalg.solve(AtA, Aty)


def sign_continuous(q) -> np.ndarray:
    """Quaternions (N, 4) with signs flipped so that consecutive ones have a positive dot."""
    q = np.asarray(q, dtype=np.float64)
    flips = np.cumprod(np.where(np.sum(q[1:] * q[:-1], axis=-1) < 0.0, -1.0, 1.0))
    return np.concatenate([q[:1], q[1:] * flips[:, None]])


def trajectory_from_samples(
    t, p_n, q_nb, knot_spacing=0.1, degree=5, smoothing=1e-6, epoch_ns=0
) -> Trajectory:
    """Fit a `Trajectory` to body positions ``p_n`` (N, 3) m and attitudes ``q_nb`` (N, 4)."""
    t = np.asarray(t, dtype=np.float64)
    fit = functools.partial(
        fit_spline, t, t_start=t[0], t_end=t[-1], knot_spacing=knot_spacing, degree=degree,
        smoothing=smoothing,
    )
    return Trajectory(
        t_start=float(t[0]),
        knot_spacing=float(knot_spacing),
        ctrl_p_n=fit(np.asarray(p_n, dtype=np.float64)),
        ctrl_q=fit(sign_continuous(q_nb)),
        degree=degree,
        epoch_ns=int(epoch_ns),
    )


def trajectory_from_file(path, t_offset_s=0.0, duration_s=None, knot_spacing=0.1) -> Trajectory:
    """Fit a `Trajectory` to ground truth (EuRoC csv or TUM) from ``t_offset_s`` after its start.

    The returned times start at 0 at the first sample used; ``epoch_ns`` holds its stamp.
    """
    gt = load_groundtruth(path)
    t_rel = gt.t - gt.t[0]
    t_end = t_rel[-1] if duration_s is None else t_offset_s + duration_s
    keep = (t_rel >= t_offset_s) & (t_rel <= t_end + 1e-9)
    if keep.sum() < 2:
        raise ValueError(f"{path}: no ground truth in [{t_offset_s}, {t_end}] s")
    t = gt.t[keep]
    return trajectory_from_samples(
        t - t[0], gt.p_n[keep], gt.q_nb[keep],
        knot_spacing=knot_spacing, epoch_ns=int(round(t[0] * 1e9)),
    )


def quaternions(R_ab) -> np.ndarray:
    """Unit quaternions ``q_ab`` (..., 4) of rotation matrices (..., 3, 3), host side."""
    return np.asarray(_rot_to_quat_jit(jnp.asarray(R_ab, dtype=jnp.float64)))


_rot_to_quat_jit = jax.jit(rot_to_quat)


@jax.jit
def _attitude_and_rate(s, s_dot):
    """``R_nb`` and ``omega_b = 2 vec(q* q_dot)`` (rad/s) of ``q_nb = s / |s|``."""
    norm = jnp.linalg.norm(s, axis=-1, keepdims=True)
    q_nb = s / norm
    q_dot = s_dot / norm - q_nb * jnp.sum(q_nb * s_dot, axis=-1, keepdims=True) / norm
    return quat_to_rot(q_nb), 2.0 * quat_mul(quat_conj(q_nb), q_dot)[..., 1:]


def evaluate(traj: Trajectory, t) -> TrajectorySample:
    """Position, velocity, acceleration, attitude and body rate at times ``t`` (N,) s."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    t0, t1 = time_span(traj)
    if np.any(t < t0 - 1e-9) or np.any(t > t1 + 1e-9):
        raise ValueError(f"trajectory defined on [{t0:.6f}, {t1:.6f}] s only")
    spline = functools.partial(
        _spline_eval, t=t, t_start=traj.t_start, knot_spacing=traj.knot_spacing,
        degree=traj.degree,
    )
    p_n, v_n, a_n = spline(traj.ctrl_p_n, order=2)
    R_nb, omega_b = _attitude_and_rate(*spline(traj.ctrl_q, order=1))
    return TrajectorySample(t, p_n, v_n, a_n, np.asarray(R_nb), np.asarray(omega_b))


def _camera_heading_attitude(yaw, pitch, roll, R_bc):
    """Body attitudes R_nb (N, 3, 3) of a camera looking along ``yaw``/``pitch`` (rad), z up.

    At zero angles the camera's optical axis (z) is along n's x, its x along -y and its y down.
    """
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (np.cos, np.sin))
    forward = np.stack([cy * cp, sy * cp, -sp], axis=-1)
    right0 = np.stack([sy, -cy, np.zeros_like(yaw)], axis=-1)
    down0 = np.cross(forward, right0)
    right = cr[:, None] * right0 + sr[:, None] * down0
    down = np.cross(forward, right)
    R_nc = np.stack([right, down, forward], axis=-1)
    return R_nc @ np.asarray(R_bc, dtype=np.float64).T


def _generated(t, p_n, yaw, R_bc, wobble_rad, knot_spacing):
    """Fit a trajectory to a generated path with a camera heading ``yaw`` plus a gentle wobble
    (``wobble_rad``: a number, or one amplitude per sample)."""
    pitch = 0.1 + wobble_rad * np.sin(0.7 * t)
    roll = wobble_rad * np.sin(1.1 * t + 0.5)
    yaw = yaw + wobble_rad * np.sin(0.9 * t + 1.0)
    R_nb = _camera_heading_attitude(yaw, pitch, roll, np.eye(3) if R_bc is None else R_bc)
    return trajectory_from_samples(t, p_n, quaternions(R_nb), knot_spacing=knot_spacing)


def _sample_times(duration_s):
    return np.linspace(0.0, duration_s, int(math.ceil(duration_s * 100.0)) + 1)


def _figure_eight_path(tau, size_m, height_m, period_s):
    """Positions (N, 3) m and headings (N,) rad along the figure-eight at path times ``tau``."""
    w = 2.0 * np.pi / period_s
    ax, ay = size_m
    p_n = np.stack([ax * np.sin(w * tau), ay * np.sin(2 * w * tau),
                    height_m + 0.2 * np.sin(3 * w * tau)], axis=-1)
    yaw = np.unwrap(np.arctan2(2 * ay * np.cos(2 * w * tau), ax * np.cos(w * tau)))
    return p_n, yaw


def figure_eight(duration_s, R_bc=None, size_m=(3.0, 1.5), height_m=1.5, period_s=12.0,
                 wobble_rad=0.15, knot_spacing=0.1) -> Trajectory:
    """Horizontal figure-eight (Gerono lemniscate), camera looking along the direction of travel.

    ``R_bc``: camera -> body rotation (the config's ``camera.R_bc``; identity if None), so that
    the camera, not the body, looks ahead; ``size_m``: half-extents in x and y (m); the altitude
    varies by 0.2 m about ``height_m``.
    """
    t = _sample_times(duration_s)
    p_n, yaw = _figure_eight_path(t, size_m, height_m, period_s)
    return _generated(t, p_n, yaw, R_bc, wobble_rad, knot_spacing)


def still_start(duration_s, R_bc=None, still_s=3.0, ramp_s=2.0, size_m=(3.0, 1.5),
                height_m=1.5, period_s=12.0, wobble_rad=0.15, knot_spacing=0.1) -> Trajectory:
    """At rest for ``still_s`` (s), then off along the `figure_eight`, its speed and wobble
    rising over ``ramp_s`` (s) (a C2 smooth step): a recording that starts still."""
    t = _sample_times(duration_s)
    u = np.clip((t - still_s) / ramp_s, 0.0, 1.0)
    ramp = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)  # smootherstep: 0 before, 1 after
    tau = np.concatenate([[0.0], np.cumsum(0.5 * (ramp[1:] + ramp[:-1]) * np.diff(t))])
    p_n, yaw = _figure_eight_path(tau, size_m, height_m, period_s)
    return _generated(t, p_n, yaw, R_bc, ramp * wobble_rad, knot_spacing)


def circle(duration_s, R_bc=None, radius_m=2.0, height_m=1.5, period_s=15.0,
           wobble_rad=0.15, knot_spacing=0.1) -> Trajectory:
    """Horizontal circle, counter-clockwise, camera looking along the direction of travel."""
    t = _sample_times(duration_s)
    w = 2.0 * np.pi / period_s
    p_n = np.stack([radius_m * np.cos(w * t), radius_m * np.sin(w * t),
                    height_m + 0.1 * np.sin(2 * w * t)], axis=-1)
    return _generated(t, p_n, w * t + 0.5 * np.pi, R_bc, wobble_rad, knot_spacing)


def hover(duration_s, R_bc=None, amplitude_m=0.1, height_m=1.5, wobble_rad=0.1,
          knot_spacing=0.1) -> Trajectory:
    """Hover near ``(0, 0, height_m)`` with small motions on every axis, camera facing +x."""
    t = _sample_times(duration_s)
    p_n = amplitude_m * np.stack([np.sin(0.8 * t), np.sin(1.3 * t + 1.0),
                                  0.5 * np.sin(1.7 * t + 2.0)], axis=-1)
    p_n[:, 2] += height_m
    return _generated(t, p_n, np.zeros_like(t), R_bc, wobble_rad, knot_spacing)


def slow_flight(duration_s, R_bc=None, speed_m_s=0.3, height_m=1.5, sway_m=0.3,
                sway_period_s=8.0, wobble_rad=0.02, knot_spacing=0.1) -> Trajectory:
    """Slow straight flight along +x at ``speed_m_s``, camera looking ahead at a nearly constant
    heading, swaying ``sway_m`` sideways and half that vertically: little image motion and
    small accelerations, what a zero-velocity detector can mistake for rest."""
    t = _sample_times(duration_s)
    w = 2.0 * np.pi / sway_period_s
    p_n = np.stack([speed_m_s * t, sway_m * np.sin(w * t),
                    height_m + 0.5 * sway_m * np.sin(1.3 * w * t)], axis=-1)
    return _generated(t, p_n, np.zeros_like(t), R_bc, wobble_rad, knot_spacing)


GENERATED = {"figure8": figure_eight, "circle": circle, "hover": hover, "slow": slow_flight,
             "still_start": still_start}


def named_trajectory(name: str, duration_s: float, R_bc=None) -> Trajectory:
    """One of `GENERATED` by name (``duration_s`` s, camera aligned by ``R_bc``), else a
    trajectory fitted to the ground-truth file ``name`` (its first ``duration_s`` s)."""
    if name in GENERATED:
        return GENERATED[name](duration_s, R_bc=R_bc)
    return trajectory_from_file(name, duration_s=duration_s)
