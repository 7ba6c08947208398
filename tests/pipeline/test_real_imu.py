"""Dead reckoning and static initialization on the real EuRoC V1_01 IMU (ADIS16448, 200 Hz).

The IMU rows of the shipped track file are bit-identical to EuRoC ``mav0/imu0/data.csv``; the
ground truth carries position, attitude, velocity and biases at the camera stamps (20 Hz).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core.filter import make_filter
from msckf_jax.core.geometry import quat_to_rot, so3_log
from msckf_jax.core.state import ATT, POS, nav_state
from msckf_jax.errors import NotStillError
from msckf_jax.pipeline.initialization import static_initialize
from msckf_jax.pipeline.planning import imu_chunks

# Uncertainty of a ground-truth start (Vicon pose, its velocity and the dataset's bias estimate).
GT_START_SIGMAS = dict(init_sigma_attitude=0.005, init_sigma_velocity=0.02,
                       init_sigma_position=0.005, init_sigma_gyro_drift=0.002,
                       init_sigma_accel_bias=0.05)


def dead_reckon(tracks, gt, i0, i1, config):
    noise = config.noise._replace(**GT_START_SIGMAS)
    nav = nav_state(gt.t[i0], gt.q_nb[i0], gt.v_n[i0], gt.p_n[i0], gt.bg_b[i0], gt.ba_b[i0])
    filt = make_filter(config)
    state = filt.init(nav, noise)
    for chunk in imu_chunks(tracks.imu_t, tracks.gyro_b, tracks.accel_b, gt.t[i0], gt.t[i1],
                                config.filter.max_imu_per_frame):
        state = filt.propagate(state, chunk, noise)
    return state


@pytest.mark.parametrize("start_s,duration_s", [(0.0, 1.0), (0.0, 5.0), (10.0, 1.0), (10.0, 5.0)])
def test_dead_reckoning_within_3_sigma(v101_tracks, v101_groundtruth, config, start_s,
                                       duration_s):
    gt = v101_groundtruth
    i0 = int(np.argmin(np.abs(gt.t - (gt.t[0] + start_s))))
    i1 = int(np.argmin(np.abs(gt.t - (gt.t[i0] + duration_s))))
    state = dead_reckon(v101_tracks, gt, i0, i1, config)
    assert np.isclose(float(state.nav.t), gt.t[i1])
    dp_n = np.asarray(state.nav.p_n) - gt.p_n[i1]
    phi = np.asarray(so3_log(quat_to_rot(jnp.asarray(gt.q_nb[i1])) @ quat_to_rot(state.nav.q_nb).T))
    sigma = np.sqrt(np.diag(np.asarray(state.P)))
    print(f"\n[dead reckoning {start_s:.0f}s+{duration_s:.0f}s] "
          f"|dp| = {np.linalg.norm(dp_n):.4f} m "
          f"(per axis {np.abs(dp_n).round(4)}, 3-sigma {3 * sigma[POS].round(4)}); "
          f"|dphi| = {np.degrees(np.linalg.norm(phi)):.3f} deg "
          f"(3-sigma {np.degrees(3 * sigma[ATT]).round(3)} deg)")
    assert np.all(np.abs(dp_n) < 3 * sigma[POS])
    assert np.all(np.abs(phi) < 3 * sigma[ATT])
    # the bounds are informative, not vacuous
    assert np.all(3 * sigma[POS] < (0.2 if duration_s == 1.0 else 4.0))


def _levelling_error_deg(f_b, R_nb_true):
    """Roll/pitch misalignment (deg) about the nav x and y axes of the up direction ``f_b``."""
    up_n = R_nb_true @ (f_b / np.linalg.norm(f_b))
    return np.degrees(np.arcsin(np.cross(up_n, [0.0, 0.0, 1.0])[:2]))


def test_static_initialization_roll_pitch(v101_tracks, v101_groundtruth, config):
    """Levelling error of the static initializer on the real still start of V1_01.

    The EuRoC IMU is mounted x-up (pitch about -68 deg), where ZYX roll is ill-conditioned, so
    roll and pitch are compared as the misalignment about the navigation x and y axes. The
    accelerometer bias (0.07 m/s^2 in the ground truth, 0.4 deg of tilt) cannot be told apart
    from tilt at rest; with it removed, what is left is the initializer's own error.
    """
    gt = v101_groundtruth
    t_end = gt.t[0] + config.static_init.duration_s
    nav = static_initialize(v101_tracks.imu_t, v101_tracks.gyro_b, v101_tracks.accel_b, t_end,
                            config.static_init)
    i = int(np.argmin(np.abs(gt.t - t_end)))
    R_nb_gt = np.asarray(quat_to_rot(jnp.asarray(gt.q_nb[i])))
    up_b = np.asarray(quat_to_rot(nav.q_nb))[2]  # nav z axis seen in the body
    still = (v101_tracks.imu_t >= t_end - config.static_init.duration_s) & (
        v101_tracks.imu_t <= t_end)
    f_b = v101_tracks.accel_b[still].mean(axis=0)
    assert np.allclose(up_b, f_b / np.linalg.norm(f_b), atol=1e-12)
    err = _levelling_error_deg(up_b, R_nb_gt)
    err_bias_free = _levelling_error_deg(f_b - gt.ba_b[i], R_nb_gt)
    print(f"\n[static init {config.static_init.duration_s} s] roll/pitch error {err.round(3)} deg; "
          f"with the true accel bias removed {err_bias_free.round(3)} deg; gyro drift "
          f"{np.asarray(nav.bg_b).round(4)} rad/s (ground truth {gt.bg_b[i].round(4)})")
    assert np.all(np.abs(err) < 0.5)
    assert np.all(np.abs(err_bias_free) < 0.3)
    assert np.allclose(nav.bg_b, gt.bg_b[i], atol=2e-3)
    assert np.allclose(nav.v_n, 0.0) and np.allclose(nav.p_n, 0.0)


def test_static_initialization_rejects_motion(v101_tracks, v101_groundtruth, config):
    t_flight = v101_groundtruth.t[0] + 12.0
    with pytest.raises(NotStillError, match="not still"):
        static_initialize(v101_tracks.imu_t, v101_tracks.gyro_b, v101_tracks.accel_b, t_flight,
                          config.static_init)
