"""Online camera-IMU calibration on a simulated flight whose configuration is wrong: the
extrinsic off by 2 deg and 3 cm, the IMU clock 10 ms late (issue 16)."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.config import with_calibration
from msckf_jax.core.geometry import quat_to_rot, so3_exp, so3_log
from msckf_jax.datasets.groundtruth import poses
from msckf_jax.pipeline.evaluation import ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.replay import prepare, replay
from msckf_jax.sim import sequence, trajectory

DURATION_S = 40.0
CLOCK_S = 0.010  # the IMU clock is 10 ms late: t_imu = t_cam + 0.010


def _misconfigured(config, rot_deg: float, shift_m: float):
    """``config`` with its extrinsic rotated by ``rot_deg`` about an oblique axis and moved
    ``shift_m`` along another."""
    T = np.asarray(config.camera.T_body_cam, float).copy()
    axis = np.array([1.0, -1.0, 0.5]) / 1.5
    T[:3, :3] = np.asarray(so3_exp(jnp.asarray(axis * np.radians(rot_deg)))) @ T[:3, :3]
    T[:3, 3] += shift_m * np.array([1.0, -1.0, 1.0]) / np.sqrt(3.0)
    return dataclasses.replace(config, camera=dataclasses.replace(
        config.camera, T_body_cam=tuple(map(tuple, T))))


def _replay(config, tracks, traj, sim):
    nav0 = nav_state_at(sim.truth, float(tracks.frame_t[0] + config.calibration.time_offset_s))
    padded = prepare(tracks, config, nav0)
    out = replay(config.noise, padded, nav0, config)
    t = np.asarray(padded.t)
    ate = ate_rmse(poses(t, np.asarray(out.p_n), np.asarray(out.q_nb)),
                   sequence.truth_at(traj, sim.imu, t))
    return out, ate


SEEDS = range(6)


@pytest.fixture(scope="module")
def flights(config):
    """Seed -> (the replay of the misconfigured flight with both estimated online, its ATE,
    the ATE of the same filter on the right configuration)."""
    traj = trajectory.figure_eight(DURATION_S, R_bc=config.camera.R_bc)
    online = with_calibration(config, extrinsics=True, time_offset=True)
    wrong = _misconfigured(online, 2.0, 0.03)
    runs = {}
    for seed in SEEDS:
        sim = sequence.simulate(traj, config, seed=seed, duration_s=DURATION_S,
                                prior_biases=True)
        tracks = sequence.track_sequence(sim)
        out, ate = _replay(wrong, tracks._replace(frame_t=tracks.frame_t - CLOCK_S), traj, sim)
        runs[seed] = (out, ate, _replay(online, tracks, traj, sim)[1])
    return runs


def _errors(config, out):
    """The final estimate's rotation (deg), translation (m, (3,)) and offset (s) errors."""
    R_bc = np.asarray(quat_to_rot(out.calib.q_bc[-1]))
    rot_err = np.degrees(np.linalg.norm(so3_log(jnp.asarray(R_bc @ config.camera.R_bc.T))))
    p_err = np.asarray(out.calib.p_bc[-1]) - config.camera.p_bc
    return rot_err, p_err, float(out.calib.time_offset_s[-1]) - CLOCK_S


def test_misconfigured_extrinsic_and_clock_are_recovered(config, flights):
    """The camera stamps run 10 ms early against the IMU (equivalently, the IMU clock late) and
    the configured extrinsic is 2 deg and 3 cm off. With both estimated online the filter ends
    within 0.5 deg, 1.5 cm and 2 ms of the truth (measured on seed 0: 0.013 deg, 0.45 cm,
    0.11 ms), each inside 3 sigma. Without the calibration the same replay is lost (measured:
    ATE 68 m)."""
    out, ate, ate_right = flights[0]
    rot_err, p_err, td_err = _errors(config, out)
    sigma = np.asarray(out.calib_sigma[-1])
    print(f"\n[calibration] rotation {rot_err:.3f} deg, translation "
          f"{100 * np.linalg.norm(p_err):.2f} cm, offset {1000 * td_err:+.2f} ms off; ATE "
          f"{ate:.4f} m, right configuration {ate_right:.4f} m")
    assert rot_err < 0.5 and np.linalg.norm(p_err) < 0.015 and abs(td_err) < 0.002
    assert np.all(np.abs(p_err) < 3 * sigma[3:6]) and abs(td_err) < 3 * sigma[6]
    # the estimate moved from the wrong prior: the offset by its whole 10 ms
    assert abs(float(out.calib.time_offset_s[0]) - CLOCK_S) > abs(td_err)


def test_calibrated_ate_over_seeds(config, flights):
    """Over six flights the misconfigured, calibrated runs' mean ATE is within 1.25x that of
    the same filter on the right configuration (measured: 0.0359 m against 0.0306 m, 1.18x;
    over seeds 0-7 1.19x; against the filter estimating nothing, 0.0277 m, 1.30x). One
    flight's ratio moves with its noise draw (0.80-1.79x on seeds 0-7: the first seconds,
    before the calibration has converged, hold the difference; between the two right runs
    alone it is 0.89-1.35x), so the goal is asserted on the mean. Every flight ends within
    0.5 deg and 2 ms, and its translation within 3 sigma (within 1.5 cm on 7 of seeds 0-7;
    1.67 cm on seed 2, along body x, the least observable axis: final sigma 0.7 cm against
    0.26 and 0.15 cm)."""
    ates = np.array([[ate, right] for _, ate, right in flights.values()])
    for seed, (out, ate, right) in flights.items():
        rot_err, p_err, td_err = _errors(config, out)
        print(f"\n[calibration, seed {seed}] ATE {ate:.4f} m against {right:.4f} m; rotation "
              f"{rot_err:.3f} deg, translation {100 * np.linalg.norm(p_err):.2f} cm, offset "
              f"{1000 * td_err:+.2f} ms off")
        assert rot_err < 0.5 and abs(td_err) < 0.002
        assert np.all(np.abs(p_err) < 3 * np.asarray(out.calib_sigma[-1])[3:6])
    assert ates[:, 0].mean() <= 1.25 * ates[:, 1].mean()
