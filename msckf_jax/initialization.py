"""Static initialization: attitude and gyro drift from a still IMU interval.

At rest the accelerometer measures ``f_b = R_nb^T [0, 0, g]``, so its mean gives roll and pitch
(yaw is unobservable and set to 0); the mean rate is the gyro drift. Stillness is judged on the
spread of 0.1 s means, so that rotor or engine vibration (high frequency, zero mean) on a
vehicle standing still does not count as motion.
"""

import numpy as np

from msckf_jax.geometry import rot_to_quat
from msckf_jax.state import NavState, nav_state

STILLNESS_BLOCK_S = 0.1


class NotStillError(ValueError):
    """The interval offered for static initialization is not still."""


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
