"""Dynamic initialization: the starting state of a recording that begins in motion, from the
first seconds of IMU and feature tracks (closed-form linear visual-inertial solution).

With the body frame at the window's first frame (b0) as reference and the biases taken as
zero, the gyro gives each frame's rotation ``R_k`` (b_k -> b0) and the accelerometer the
preintegrated ``dv_k``, ``dp_k``; the body position is then linear in the unknown initial
velocity ``v0`` and gravity ``g`` (both in b0): ``p_k = v0 t_k + g t_k^2 / 2 + dp_k``. Each
observation ``(x, y)`` of a feature at ``p_f`` (in b0) in camera ``k`` gives two equations
linear in ``(p_f, v0, g)``: ``X - x Z = 0`` and ``Y - y Z = 0`` with
``[X, Y, Z] = R_ck^T (p_f - p_k - R_k p_bc)``, ``R_ck = R_k R_bc``. The points are eliminated
per feature (Schur complement), leaving 6 unknowns; ``|g|`` is constrained to the configured
gravity by a Lagrange multiplier (a trust-region subproblem, solved by bisection). This is the
linear system of OpenVINS's dynamic initializer (after Dong-Si and Mourikis, and Martinelli's
closed form). Alone it is biased by pixel noise (the noise multiplies the unknowns: 1 px gave
1 m/s of velocity error on a simulated flight), so it only starts a Gauss-Newton refinement of
the reprojection errors over the points, ``v0``, ``g``, both biases (priors from the
config's initial sigmas) and, where ``calibration.time_offset`` is set, the camera-IMU clock
offset (prior ``calibration.sigma_time_offset_s``; the start then hands the filter the offset
found), whose information also gives the start's uncertainty. A solution is
accepted or refused on the first ``dynamic_init.window_s``, then refined over
``dynamic_init.refine_window_s`` (`_extended`).

Roll and pitch come from ``g``; yaw and position are set to 0; the velocity is ``R_nb0 v0``.
The window is refused, with the reason, when the motion cannot initialize: too few tracked
features, too little acceleration (the scale and gravity separate only through it), a linear
solution whose unconstrained gravity is far from the configured one, a refined one that puts
over 20 % of the points behind the cameras, or one less certain than
``dynamic_init.max_velocity_sigma`` / ``max_tilt_sigma_deg`` (a slow circle, nearly constant
acceleration, is the case built to break it).
"""

from typing import NamedTuple

import numpy as np

from msckf_jax.config import Config
from msckf_jax.core.geometry import level_rotation, rot_to_quat
from msckf_jax.core.state import NavState, nav_state
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.errors import NotInitializedError
from msckf_jax.pipeline.planning import gyro_at, imu_around, imu_chunks


class DynamicInit(NamedTuple):
    """The outcome of a dynamic initialization."""

    nav: NavState  # at the window's first frame
    features: int  # features used (seen in at least 3 frames), in the refined window
    accel_std: float  # m/s^2, spread of the specific force (`excitation`), accepted window
    gravity_error: float  # relative: | |g unconstrained| / gravity - 1 |, linear solution
    reprojection_px: float  # RMS reprojection error after the refinement
    sigma: dict  # ``noise.init_sigma_*`` name -> the solution's std (from its information)
    time_offset_s: float  # s, the camera-IMU clock offset found (``calibration.time_offset_s``
    #   where it is not estimated: ``calibration.time_offset`` false)


def excitation(imu: ImuSamples, t0: float, t1: float, block_s: float = 0.1) -> float:
    """Spread (m/s^2, norm of the per-axis std) of the 0.1 s means of the specific force in
    ``[t0, t1]`` (s): motion, with rotor or engine vibration (zero mean, fast) averaged out."""
    sel = (imu.t >= t0) & (imu.t <= t1)
    block = np.floor((imu.t[sel] - t0) / block_s).astype(int)
    counts = np.bincount(block)
    means = np.stack([np.bincount(block, imu.accel_b[sel][:, j]) for j in range(3)], 1)
    means = means[counts > 0] / counts[counts > 0, None]
    return float(np.linalg.norm(means.std(axis=0))) if len(means) > 1 else 0.0


def preintegrate(imu: ImuSamples, t_frames, bg_b=(0.0, 0.0, 0.0), ba_b=(0.0, 0.0, 0.0)):
    """``R_k`` (b_k -> b0), ``dv_k`` (m/s) and ``dp_k`` (m, both in b0) at each of
    ``t_frames`` (s) from the first, with the gyro drift ``bg_b`` and accel bias ``ba_b`` taken
    out, gravity excluded (midpoint intervals of `imu_chunks`)."""
    R, dv, dp = np.eye(3), np.zeros(3), np.zeros(3)
    out_R, out_v, out_p = [R], [dv], [dp]
    for t0, t1 in zip(t_frames[:-1], t_frames[1:]):
        around = imu_around(imu, t0, t1)
        (chunk,) = imu_chunks(*around, t0, t1, capacity=len(around.t) + 2)
        dts, w, f = (np.asarray(x) for x in chunk[:3])
        moved = dts > 0
        dts, w, f = dts[moved], w[moved] - np.asarray(bg_b), f[moved] - np.asarray(ba_b)
        halves, steps = exp_batch(0.5 * w * dts[:, None]), exp_batch(w * dts[:, None])
        for dt, f_j, half, full in zip(dts, f, halves, steps):
            a = R @ half @ f_j
            dp = dp + dv * dt + 0.5 * a * dt**2
            dv = dv + a * dt
            R = R @ full
        out_R.append(R)
        out_v.append(dv)
        out_p.append(dp)
    return np.asarray(out_R), np.asarray(out_v), np.asarray(out_p)


def bias_jacobians(imu: ImuSamples, t_frames, eps: float = 1e-6):
    """Sensitivities of the preintegration at each frame to the biases (finite differences,
    at zero bias): ``Theta`` (K, 3, 3) with ``R_k(bg) ~= R_k exp([Theta_k bg x])``, ``Pg``,
    ``Pa`` (K, 3, 3) with ``dp_k(bg, ba) ~= dp_k + Pg_k bg + Pa_k ba``, ``Vg``, ``Va`` the
    same for ``dv_k``."""
    R0, v0, p0 = preintegrate(imu, t_frames)
    Theta, Pg, Pa, Vg, Va = (np.zeros((len(t_frames), 3, 3)) for _ in range(5))
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        R1, v1, p1 = preintegrate(imu, t_frames, bg_b=e)
        Theta[:, :, j] = [_small_log(R) / eps for R in np.einsum("kji,kjl->kil", R0, R1)]
        Pg[:, :, j], Vg[:, :, j] = (p1 - p0) / eps, (v1 - v0) / eps
        _, v1, p1 = preintegrate(imu, t_frames, ba_b=e)
        Pa[:, :, j], Va[:, :, j] = (p1 - p0) / eps, (v1 - v0) / eps
    return Theta, Pg, Pa, Vg, Va


class _Observations(NamedTuple):
    """The observations of ``tracks`` (feature id -> list of (frame index, xy)) as arrays, in
    the order of ``ids``."""

    ids: list  # feature ids
    feature: np.ndarray  # (n,) int, index in ``ids`` of each observation's feature
    slot: np.ndarray  # (n,) int, the observation's place in its track
    k: np.ndarray  # (n,) int, frame index
    xy: np.ndarray  # (n, 2) undistorted normalized coordinates


def _observations(tracks: dict, ids) -> _Observations:
    """`_Observations` of the features ``ids`` of ``tracks``."""
    ids = list(ids)
    rows = [(j, s, kk, xy) for j, i in enumerate(ids) for s, (kk, xy) in enumerate(tracks[i])]
    j, slot, k = (np.array([r[n] for r in rows], dtype=int) for n in range(3))
    return _Observations(ids, j, slot, k, np.array([r[3] for r in rows], float).reshape(-1, 2))


def _reduced_system(tracks: dict, t_rel, R_k, dp_k, R_bc, p_bc):
    """The linear normal equations ``M y = m`` in ``y = [v0, g]`` with every feature
    eliminated, and each feature's point as a function of ``y``: ``p_f = A_f^+ (c_f - B_f y)``
    (`_points_at`); ``tracks``: feature id -> list of (frame index, xy) with 3 observations or
    more. Each observation ``(x, y)`` in frame ``k`` gives the two equations ``A p_f + B y =
    c``: ``A = [[1, 0, -x], [0, 1, -y]] (R_k R_bc)^T``, ``B = -A [t_k I, t_k^2 / 2 I]``, ``c =
    A (dp_k + R_k p_bc)``; each feature's rows are stacked, padded with zero rows to the
    longest track, and eliminated with the pseudo-inverse of its ``A``."""
    obs = _observations(tracks, tracks)
    t = t_rel[obs.k]
    zero, one = np.zeros(len(t)), np.ones(len(t))
    N = np.stack([np.stack([one, zero, -obs.xy[:, 0]], -1),
                  np.stack([zero, one, -obs.xy[:, 1]], -1)], -2) @ np.swapaxes(
        R_k[obs.k] @ R_bc, 1, 2)
    lever = np.concatenate([t[:, None, None] * np.eye(3), 0.5 * t[:, None, None] ** 2 * np.eye(3)],
                           axis=2)
    A = np.zeros((len(obs.ids), max((len(o) for o in tracks.values()), default=0), 2, 3))
    B = np.zeros(A.shape[:3] + (6,))
    c = np.zeros(A.shape[:3])
    A[obs.feature, obs.slot] = N
    B[obs.feature, obs.slot] = -N @ lever
    c[obs.feature, obs.slot] = np.einsum("nij,nj->ni", N, dp_k[obs.k] + R_k[obs.k] @ p_bc)
    F, rows = A.shape[0], 2 * A.shape[1]
    A, B, c = A.reshape(F, rows, 3), B.reshape(F, rows, 6), c.reshape(F, rows)
    A_pinv = np.linalg.pinv(A)
    # B and c in the residual space of each point: (I - A A^+) B, (I - A A^+) c
    B_res = B - A @ (A_pinv @ B)
    c_res = c - np.einsum("fij,fj->fi", A, np.einsum("fij,fj->fi", A_pinv, c))
    M = np.einsum("fri,frj->ij", B, B_res)
    m = np.einsum("fri,fr->i", B, c_res)
    return M, m, (obs.ids, A_pinv, B, c)


def _points_at(points, y) -> dict:
    """Each feature's point at ``y = [v0, g]`` (6,), from `_reduced_system`'s ``points``."""
    ids, A_pinv, B, c = points
    p_f = np.einsum("fij,fj->fi", A_pinv, c - B @ y)
    return dict(zip(ids, p_f))


class Preintegrated(NamedTuple):
    """The window's IMU, preintegrated at zero bias, with its bias sensitivities."""

    t_rel: np.ndarray  # (K,) s since the first frame
    R_k: np.ndarray  # (K, 3, 3) b_k -> b0
    dv_k: np.ndarray  # (K, 3) m/s
    dp_k: np.ndarray  # (K, 3) m
    w_k: np.ndarray  # (K, 3) rad/s, the gyro at each frame (b_k)
    Theta: np.ndarray  # (K, 3, 3) rotation per gyro drift (`bias_jacobians`)
    Pg: np.ndarray  # (K, 3, 3) position per gyro drift
    Pa: np.ndarray  # (K, 3, 3) position per accel bias
    Vg: np.ndarray  # (K, 3, 3) velocity per gyro drift
    Va: np.ndarray  # (K, 3, 3) velocity per accel bias


def _projection(pre: Preintegrated, y, points, feature, k, R_bc, p_bc):
    """Each observation's predicted undistorted normalized coordinates (n, 2) at ``y`` (13,)
    (`_refine`) and the points ``points`` (F, 3) (m, in b0; ``feature`` (n,) and ``k`` (n,):
    each observation's point and frame), their depths ``Z`` (n,) (m, in the camera) and the
    Jacobians of the coordinates by the points (n, 2, 3) and by ``y`` (n, 2, 13) (taken at
    ``Z = 1`` where ``Z`` is under 5 cm). Frame ``k``'s camera is the body's at ``t_k + dtd``:
    its pose at ``t_k`` moved to first order over ``dtd`` by its velocity and the gyro's rate
    there, ``u + dtd (u x w - R_k^T v_k)`` for the point ``u = R_k^T (p_f - p_k)`` in b_k."""
    t = pre.t_rel[k][:, None, None]
    bg, ba, td = y[6:9], y[9:12], y[12]
    R_k = np.einsum("kij,kjl->kil", pre.R_k, exp_batch(pre.Theta @ bg))[k]
    p_k = (np.outer(pre.t_rel, y[:3]) + 0.5 * np.outer(pre.t_rel**2, y[3:6]) + pre.dp_k
           + pre.Pg @ bg + pre.Pa @ ba)[k]
    v_k = (y[:3] + np.outer(pre.t_rel, y[3:6]) + pre.dv_k + pre.Vg @ bg + pre.Va @ ba)[k]
    R_kT = np.swapaxes(R_k, 1, 2)
    u = np.einsum("nij,nj->ni", R_kT, points[feature] - p_k)
    v_b = np.einsum("nij,nj->ni", R_kT, v_k)
    w_k = pre.w_k[k] - bg
    du_td = np.cross(u, w_k) - v_b  # d/dt of u
    shift = np.eye(3) - td * skew_batch(w_k)  # d (u + dtd du_td) / d u
    X, Y, Z = ((u + td * du_td - p_bc) @ R_bc).T
    Z_safe = np.where(Z >= 0.05, Z, 1.0)
    zero, one = np.zeros_like(Z), np.ones_like(Z)
    D = np.stack([np.stack([one, zero, -X / Z_safe], -1),
                  np.stack([zero, one, -Y / Z_safe], -1)], -2) / Z_safe[:, None, None] @ R_bc.T
    Theta, skew_u = pre.Theta[k], skew_batch(u)
    J_y = D @ np.concatenate([
        shift @ (-R_kT * t) - td * R_kT,
        shift @ (-R_kT * (0.5 * t**2)) - td * R_kT * t,
        shift @ (skew_u @ Theta - R_kT @ pre.Pg[k])
        - td * (skew_u + skew_batch(v_b) @ Theta + R_kT @ pre.Vg[k]),
        shift @ (-R_kT @ pre.Pa[k]) - td * R_kT @ pre.Va[k], du_td[:, :, None]], axis=2)
    return np.column_stack([X, Y]) / Z_safe[:, None], Z, D @ shift @ R_kT, J_y


def _refine(tracks: dict, p_f: dict, y, pre: Preintegrated, R_bc, p_bc, gravity: float,
            sigma: float, prior_sigma, iterations: int):
    """Gauss-Newton on the reprojection errors (normalized image units, std ``sigma``) of every
    observation over ``y = [v0, g, bg, ba, dtd]`` (``|g|`` kept at ``gravity`` on its tangent
    plane; the biases and ``dtd`` with zero-mean priors of std ``prior_sigma`` (3,), ``dtd``
    held at its value where its std is 0) and the points, each point eliminated per feature
    (Schur complement); Huber weights past 2 sigma. ``dtd`` (s) is the clock offset's error:
    frame ``k``'s image was taken at ``t_k + dtd`` (`_projection`). Returns (y,
    points, RMS reprojection error, the information of ``y`` on the tangent plane and that
    plane's basis (13, 11, or 12 with ``dtd``)); a feature with a point behind a camera (depth
    under 5 cm) is dropped. Every observation at once (arrays over observations, sums per
    feature), not one at a time: the same equations."""
    ids, feature, _, k, xy = _observations(tracks, p_f)
    points = np.array([p_f[i] for i in ids]).reshape(-1, 3)
    alive = np.ones(len(ids), dtype=bool)
    y, rms = y.copy(), np.inf
    prior_sigma = np.asarray(prior_sigma, dtype=float)
    held = prior_sigma <= 0
    inv_var = np.divide(1.0, prior_sigma**2, out=np.zeros(3), where=~held)
    prior = np.diag(np.repeat(inv_var, [3, 3, 1]))
    basis = np.zeros((13, 12))
    basis[:3, :3], basis[6:, 5:] = np.eye(3), np.eye(7)
    basis = basis[:, :11] if held[2] else basis
    for _ in range(iterations):
        basis[3:6, 3:5] = np.linalg.svd(y[None, 3:6])[2][1:].T  # tangent of |g| = gravity
        S = basis[6:].T @ prior @ basis[6:]
        b = -basis[6:].T @ prior @ y[6:]
        xy_hat, Z, J_f, J_y = _projection(pre, y, points, feature, k, R_bc, p_bc)
        behind = np.zeros(len(ids), dtype=bool)
        behind[feature[Z < 0.05]] = True
        alive &= ~behind
        used = alive[feature]
        J_f, J_y = J_f / sigma, J_y @ basis / sigma
        r = (xy - xy_hat) / sigma
        e = np.linalg.norm(r, axis=1)
        w = np.where(e <= 2.0, 1.0, 2.0 / np.maximum(e, 1e-300)) * used
        H_ff, H_fy, g_f = (np.zeros((len(ids),) + shape)
                           for shape in ((3, 3), (3, basis.shape[1]), (3,)))
        np.add.at(H_ff, feature, np.einsum("n,nai,naj->nij", w, J_f, J_f))
        np.add.at(H_fy, feature, np.einsum("n,nai,naj->nij", w, J_f, J_y))
        np.add.at(g_f, feature, np.einsum("n,nai,na->ni", w, J_f, r))
        # pinv: a point seen without parallax leaves its depth free, not singular
        H_ff_inv = np.linalg.pinv(H_ff, hermitian=True) * alive[:, None, None]
        H_yf_inv = np.swapaxes(H_fy, 1, 2) @ H_ff_inv
        S += np.einsum("n,nai,naj->ij", w, J_y, J_y) - np.einsum("fia,faj->ij", H_yf_inv, H_fy)
        b += np.einsum("n,nai,na->i", w, J_y, r) - np.einsum("fia,fa->i", H_yf_inv, g_f)
        rms = sigma * np.sqrt(np.sum(r[used] ** 2) / max(2 * np.sum(used), 1))
        step = np.linalg.lstsq(S, b, rcond=None)[0]
        points = points + np.einsum("fij,fj->fi", H_ff_inv, g_f - H_fy @ step)
        y = y + basis @ step
        y[3:6] *= gravity / np.linalg.norm(y[3:6])
    return y, {i: points[j] for j, i in enumerate(ids) if alive[j]}, rms, S, basis


def skew_batch(v) -> np.ndarray:
    """``[v x]`` (..., 3, 3) of 3-vectors (..., 3) (numpy)."""
    zero = np.zeros_like(v[..., 0])
    return np.stack([np.stack([zero, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], zero, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], zero], -1)], -2)


def exp_batch(phi) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors (..., 3) (rad), numpy."""
    theta = np.linalg.norm(phi, axis=-1)[..., None, None]
    K = skew_batch(phi)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    c = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + c * K @ K


def _small_log(R) -> np.ndarray:
    """Rotation vector of a rotation matrix near the identity (rad; first order)."""
    return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def gravity_on_sphere(A, a, gravity: float) -> np.ndarray:
    """``g`` minimizing ``g^T A g - 2 a^T g`` subject to ``|g| = gravity`` (``A`` symmetric):
    ``(A - lam I) g = a`` with the multiplier ``lam`` below A's smallest eigenvalue that puts
    ``g`` on the sphere."""
    d, Q = np.linalg.eigh(A)
    a_q = Q.T @ a

    def norm(lam):
        return np.linalg.norm(a_q / (d - lam))

    if np.abs(a_q[0]) < 1e-12 * max(np.abs(a_q).max(), 1e-300):  # the "hard case"
        g_q = np.zeros(3)
        g_q[1:] = a_q[1:] / (d[1:] - d[0])
        g_q[0] = np.sqrt(max(gravity**2 - g_q[1:] @ g_q[1:], 0.0))
        return Q @ g_q
    hi = d[0] - 1e-12 * max(abs(d[0]), 1.0)
    step = max(abs(d[0]), 1.0)
    lo = hi - step
    while norm(lo) > gravity:
        step *= 2.0
        lo = hi - step
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if norm(mid) < gravity else (lo, mid)
    return Q @ (a_q / (d - 0.5 * (lo + hi)))


def dynamic_initialize(frames, t_frames, imu: ImuSamples, config: Config) -> DynamicInit:
    """Initial state at ``t_frames[0]`` (s, IMU clock) from the frames of the window:
    ``frames[k] = (ids, xy)`` (undistorted normalized coordinates) at ``t_frames[k]``.

    Solved, and accepted or refused, on the first ``dynamic_init.window_s``; frames past that
    (`dynamic_start` passes ``dynamic_init.refine_window_s``) then refine the accepted
    solution (`_extended`). Raises `NotInitializedError`, saying why, when the window cannot
    initialize."""
    t_frames = np.asarray(t_frames, dtype=np.float64)
    n = int(np.searchsorted(t_frames, t_frames[0] + config.dynamic_init.window_s + 1e-9))
    found = _accepted(frames[:n], t_frames[:n], imu, config)
    return found.init if n >= len(frames) else _extended(found, frames, t_frames, imu, config)


class _Solution(NamedTuple):
    """A refined solution and what `_extended` compares another one with."""

    init: DynamicInit
    y: np.ndarray  # (13,) [v0, g, bg, ba] in b0 and the clock offset's error dtd (s)
    cov: np.ndarray  # (11, 11) or (12, 12) of y on the tangent plane of |g| (`_refine`)
    tangent: np.ndarray  # (2, 3) that plane's basis of g, the one ``cov`` is in


def _tracks(frames) -> dict:
    """Feature id -> list of (frame index, xy), for the features seen in 3 frames or more."""
    tracks: dict = {}
    for k, (ids, xy) in enumerate(frames):
        for i, p in zip(np.asarray(ids), np.asarray(xy).reshape(-1, 2)):
            tracks.setdefault(int(i), []).append((k, p))
    return {i: obs for i, obs in tracks.items() if len(obs) >= 3}


def _solution(refined, t0: float, accel_std: float, gravity_error: float,
              config: Config) -> _Solution:
    """The start that `_refine`'s result ``refined`` stands for.
    Roll and pitch from ``g``, yaw and position 0."""
    y, p_f, rms, info, basis = refined
    cov = np.linalg.pinv(info, hermitian=True)
    time_offset_s = config.calibration.time_offset_s + float(y[12])
    gravity = config.imu.gravity
    sigma = {"init_sigma_velocity": np.sqrt(np.max(np.diag(cov)[0:3])),
             "init_sigma_attitude": np.sqrt(np.max(np.diag(cov)[3:5])) / gravity,
             "init_sigma_gyro_drift": np.sqrt(np.max(np.diag(cov)[5:8])),
             "init_sigma_accel_bias": np.sqrt(np.max(np.diag(cov)[8:11]))}
    v0_b0, g_b0, bg_b, ba_b = y[:3], y[3:6], y[6:9], y[9:12]
    R_nb0 = np.asarray(level_rotation(-g_b0))
    nav = nav_state(t0, np.asarray(rot_to_quat(R_nb0)), R_nb0 @ v0_b0, np.zeros(3), bg_b, ba_b)
    focal = 0.5 * sum(config.camera.intrinsics[:2])
    init = DynamicInit(nav, len(p_f), accel_std, gravity_error, rms * focal,
                       {k: float(v) for k, v in sigma.items()}, time_offset_s)
    return _Solution(init, y, cov, basis[3:6, 3:5].T)


def _refined(tracks, p_f, y, t_frames, imu, config: Config):
    """`_refine` over the window ``t_frames`` with the config's noise and iterations, the
    clock offset's error estimated where ``calibration.time_offset`` is set."""
    pre = Preintegrated(t_frames - t_frames[0], *preintegrate(imu, t_frames),
                        gyro_at(imu, t_frames),
                        *bias_jacobians(imu, t_frames))
    noise = config.noise
    focal = 0.5 * sum(config.camera.intrinsics[:2])
    return _refine(tracks, p_f, y, pre, config.camera.R_bc, config.camera.p_bc,
                   config.imu.gravity, noise.pixel_noise / focal,
                   (noise.init_sigma_gyro_drift, noise.init_sigma_accel_bias,
                    config.calibration.prior_sigma()[6]),
                   config.dynamic_init.refine_iterations)


def _behind(tracks: dict, p_f: dict, config: Config) -> bool:
    """Whether a solution lost too many of its points behind the cameras (over 20 %)."""
    return len(p_f) < max(config.dynamic_init.min_features, 0.8 * len(tracks))


def _accepted(frames, t_frames, imu: ImuSamples, config: Config) -> _Solution:
    """The linear solution of the window and its refinement, or `NotInitializedError`."""
    dcfg = config.dynamic_init
    span = f"[{t_frames[0]:.3f}, {t_frames[-1]:.3f}] s"
    if t_frames[0] < imu.t[0] or t_frames[-1] > imu.t[-1]:
        raise NotInitializedError(f"dynamic initialization: the IMU does not cover {span}")
    accel_std = excitation(imu, t_frames[0], t_frames[-1])
    tracks = _tracks(frames)
    R_k, _, dp_k = preintegrate(imu, t_frames)
    t_rel = t_frames - t_frames[0]
    gravity = config.imu.gravity
    if len(tracks) < dcfg.min_features:
        raise NotInitializedError(
            f"dynamic initialization: {len(tracks)} features tracked over 3 frames or more in "
            f"{span}, dynamic_init.min_features = {dcfg.min_features} needed")
    if accel_std < dcfg.min_accel_std:
        raise NotInitializedError(
            f"dynamic initialization: too little excitation in {span}: specific-force spread "
            f"{accel_std:.3f} m/s^2 below dynamic_init.min_accel_std = {dcfg.min_accel_std}")
    R_bc, p_bc = config.camera.R_bc, config.camera.p_bc
    M, m, points = _reduced_system(tracks, t_rel, R_k, dp_k, R_bc, p_bc)
    g_free = np.linalg.lstsq(M, m, rcond=None)[0][3:]
    gravity_error = abs(float(np.linalg.norm(g_free)) / gravity - 1.0)
    if gravity_error > dcfg.max_gravity_error:
        raise NotInitializedError(
            f"dynamic initialization: the tracks and the IMU disagree in {span}: gravity "
            f"solved as {np.linalg.norm(g_free):.2f} m/s^2 against {gravity} (more than "
            f"dynamic_init.max_gravity_error = {dcfg.max_gravity_error} off)")
    M_vv_inv = np.linalg.pinv(M[:3, :3], hermitian=True)
    A = M[3:, 3:] - M[3:, :3] @ M_vv_inv @ M[:3, 3:]
    a = m[3:] - M[3:, :3] @ M_vv_inv @ m[:3]
    g_b0 = gravity_on_sphere(0.5 * (A + A.T), a, gravity)
    y = np.concatenate([M_vv_inv @ (m[:3] - M[:3, 3:] @ g_b0), g_b0])
    refined = _refined(tracks, _points_at(points, y), np.concatenate([y, np.zeros(7)]),
                       t_frames, imu, config)
    p_f = refined[1]
    if _behind(tracks, p_f, config):
        raise NotInitializedError(
            f"dynamic initialization: the solution in {span} puts {len(tracks) - len(p_f)} of "
            f"{len(tracks)} features behind the cameras (at most 20 % may be)")
    found = _solution(refined, t_frames[0], accel_std, gravity_error, config)
    sigma = found.init.sigma
    if (sigma["init_sigma_velocity"] > dcfg.max_velocity_sigma
            or np.degrees(sigma["init_sigma_attitude"]) > dcfg.max_tilt_sigma_deg):
        raise NotInitializedError(
            f"dynamic initialization: the motion in {span} does not determine the start: "
            f"velocity std {sigma['init_sigma_velocity']:.3f} m/s (dynamic_init."
            f"max_velocity_sigma = {dcfg.max_velocity_sigma}), tilt std "
            f"{np.degrees(sigma['init_sigma_attitude']):.2f} deg (dynamic_init."
            f"max_tilt_sigma_deg = {dcfg.max_tilt_sigma_deg})")
    return found


AGREE_CHI2_5 = 20.52  # chi-square 99.9 % quantile, 5 dof: velocity and tilt of two solutions


def _extended(found: _Solution, frames, t_frames, imu: ImuSamples, config: Config):
    """``found`` (accepted on the window's start) refined over all of ``frames``: more
    parallax and a longer lever on gravity and the velocity (on simulated in-flight starts,
    refined over 3 s, the ATE ratio to a ground-truth start fell from 1.3-5.9 to 0.8-1.4).
    The longer window's points are triangulated at ``found``'s ``v0``, ``g`` and biases.
    ``found`` itself is kept when the refinement loses over 20 % of the longer window's points
    or moves velocity and tilt (5 dof, in ``found``'s covariance: a loose bound, the longer
    window holds ``found``'s data too) past the 99.9 % chi-square bound: a refinement led
    astray is not trusted over the solution whose acceptance was tested. Frames past the
    IMU's end are left out."""
    n = int(np.searchsorted(t_frames, imu.t[-1], side="right"))  # the frames the IMU covers
    frames, t_frames = frames[:n], t_frames[:n]
    tracks = _tracks(frames)
    R_k, _, dp_k = preintegrate(imu, t_frames, found.y[6:9], found.y[9:12])
    t_rel = t_frames - t_frames[0]
    R_bc, p_bc = config.camera.R_bc, config.camera.p_bc
    points = _reduced_system(tracks, t_rel, R_k, dp_k, R_bc, p_bc)[2]
    refined = _refined(tracks, _points_at(points, found.y[:6]), found.y, t_frames, imu, config)
    y = refined[0]
    d = np.concatenate([y[:3] - found.y[:3], found.tangent @ (y[3:6] - found.y[3:6])])
    m2 = d @ np.linalg.pinv(found.cov[:5, :5], hermitian=True) @ d
    if _behind(tracks, refined[1], config) or m2 > AGREE_CHI2_5:
        return found.init
    short = found.init
    return _solution(refined, t_frames[0], short.accel_std, short.gravity_error, config).init
