"""The filter's starting state: from ground truth (`nav_state_at`), or static initialization
(attitude and gyro drift from a still IMU interval, `static_initialize`); `start_state` picks.

At rest the accelerometer measures ``f_b = R_nb^T [0, 0, g]``, so its mean gives roll and pitch
(yaw is unobservable and set to 0); the mean rate is the gyro drift. Stillness is judged on the
spread of 0.1 s means, so that rotor or engine vibration (high frequency, zero mean) on a
vehicle standing still does not count as motion.
"""

import numpy as np

from msckf_jax.config import Config
from msckf_jax.core.geometry import rot_to_quat
from msckf_jax.core.state import NavState, nav_state
from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.errors import InputError, NotStillError

STILLNESS_BLOCK_S = 0.1


def roll_pitch_from_specific_force(f_b) -> tuple[float, float]:
    """Roll and pitch (rad, ZYX convention) of a body whose accelerometer reads ``f_b`` at rest."""
    fx, fy, fz = np.asarray(f_b, dtype=float)
    return float(np.arctan2(fy, fz)), float(np.arctan2(-fx, np.hypot(fy, fz)))


def rotation_from_euler(roll, pitch, yaw) -> np.ndarray:
    """``R_nb = Rz(yaw) Ry(pitch) Rx(roll)`` (rad)."""
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def static_initialize(imu_t, gyro_b, accel_b, t_end: float, init_config) -> NavState:
    """Nav state at ``t_end`` (s) from the still interval ``[t_end - duration_s, t_end]``.

    Raises `NotStillError` when the per-axis std of the 0.1 s means of gyro or accel exceeds
    the configured limits, or when the interval holds too few samples.
    """
    imu_t = np.asarray(imu_t, dtype=float)
    sel = (imu_t >= t_end - init_config.duration_s) & (imu_t <= t_end)
    if np.count_nonzero(sel) < 10:
        raise NotStillError(
            f"static initialization: only {np.count_nonzero(sel)} IMU samples in the "
            f"{init_config.duration_s} s before t = {t_end:.3f} s")
    gyro, accel = np.asarray(gyro_b)[sel], np.asarray(accel_b)[sel]
    block = np.floor((imu_t[sel] - imu_t[sel][0]) / STILLNESS_BLOCK_S).astype(int)
    counts = np.bincount(block)[:, None]
    means = [np.stack([np.bincount(block, x[:, j]) for j in range(3)], 1) / np.maximum(counts, 1)
             for x in (gyro, accel)]
    gyro_std, accel_std = (m[counts[:, 0] > 0].std(axis=0).max() for m in means)
    if gyro_std > init_config.max_gyro_std or accel_std > init_config.max_accel_std:
        raise NotStillError(
            f"static initialization: the IMU is not still in "
            f"[{t_end - init_config.duration_s:.3f}, {t_end:.3f}] s "
            f"(gyro std {gyro_std:.4f} rad/s, limit {init_config.max_gyro_std}; "
            f"accel std {accel_std:.4f} m/s^2, limit {init_config.max_accel_std})")
    roll, pitch = roll_pitch_from_specific_force(accel.mean(axis=0))
    q_nb = np.asarray(rot_to_quat(rotation_from_euler(roll, pitch, 0.0)))
    return nav_state(t_end, q_nb, np.zeros(3), np.zeros(3), gyro.mean(axis=0), np.zeros(3))


def nav_state_at(gt: GroundTruth, t: float, source="ground truth") -> NavState:
    """The ground-truth navigation state (with biases) within 50 ms of ``t`` (s)."""
    i = int(np.argmin(np.abs(gt.t - t)))
    if abs(gt.t[i] - t) > 0.05:
        raise InputError(f"{source}: no ground truth within 50 ms of t = {t:.3f} s")
    if not np.all(np.isfinite(gt.v_n[i])):
        raise InputError(f"{source}: a ground-truth start needs velocity and biases "
                         "(EuRoC csv), not TUM")
    return nav_state(gt.t[i], gt.q_nb[i], gt.v_n[i], gt.p_n[i], gt.bg_b[i], gt.ba_b[i])


def start_state(init: str, imu: ImuSamples, t_first: float, gt: GroundTruth | None,
                gt_source, config: Config) -> NavState:
    """The initial navigation state for ``init``: ``"gt"``, the ground truth at the first frame
    time ``t_first`` (s); ``"static"``, static initialization over the configured interval
    after it."""
    if init == "gt":
        if gt is None:
            raise InputError("--init gt needs ground truth (--gt, or one inside the dataset)")
        return nav_state_at(gt, t_first, gt_source)
    return static_initialize(imu.t, imu.gyro_b, imu.accel_b,
                             t_first + config.static_init.duration_s, config.static_init)
