"""Online camera-IMU calibration on a simulated flight whose configuration is wrong: the
extrinsic off by 2 deg and 3 cm, the IMU clock 10 ms late (issue 16)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.config import with_calibration
from msckf_jax.core.augment import first_estimates, held_first_estimates
from msckf_jax.core.geometry import quat_from_rotvec, quat_to_rot, so3_exp, so3_log
from msckf_jax.core.state import CALIB
from msckf_jax.datasets.groundtruth import poses
from msckf_jax.pipeline.evaluation import ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.replay import prepare, replay
from msckf_jax.sim import sequence, trajectory
from tests.helpers import window_state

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


def test_first_estimates_wait_for_the_calibration(config):
    """While every axis of the extrinsic rotation, or the clock offset, has a sigma over
    ``fej_hold`` (0.2) times its prior, each frame moves the first estimates to the estimates
    (the clones' camera poses, the IMU state, the landmarks); once one rotation axis and the
    offset are under it they stay put, whatever the translation's sigma (not waited for)."""
    rng = np.random.default_rng(3)
    state = window_state(config, rng, 5, L=3)
    c, lm = state.clones, state.landmarks
    state = state._replace(
        calib=state.calib._replace(q_bc=quat_from_rotvec(jnp.array([0.1, -0.2, 0.3])),
                                   p_bc=jnp.array([0.05, -0.02, 0.01])),
        nav_fej=state.nav._replace(p_n=state.nav.p_n + 1.0),
        clones=c._replace(p_nb_fej=c.p_nb_fej + 0.1),
        landmarks=lm._replace(lam=jnp.asarray(rng.normal(size=(3, 3))),
                              lam_fej=jnp.asarray(rng.normal(size=(3, 3)))))
    online = with_calibration(config, extrinsics=True, time_offset=True).calibration
    prior, hold = online.prior_sigma(), online.fej_hold_sigma()
    np.testing.assert_allclose(hold, [0.2 * prior[0]] * 3 + [np.inf] * 3 + [0.2 * prior[6]])

    def with_sigma(ratio):  # the calibration's sigmas at ratio (7,) times the prior
        d = np.arange(CALIB.start, CALIB.stop)
        return state._replace(P=state.P.at[d, d].set(jnp.asarray((ratio * prior) ** 2)))

    settled = np.array([0.1] * 3 + [0.9] * 3 + [0.1])
    one_axis = np.array([0.5, 0.1, 0.5] + [0.9] * 3 + [0.1])
    for ratio, reset in ((np.full(7, 0.5), True), (settled, False), (one_axis, False),
                         (np.where(np.arange(7) == 6, 0.3, 0.1), True),
                         (np.where(np.arange(7) < 3, 0.3, 0.1), True)):
        before = with_sigma(ratio)
        after = held_first_estimates(before, jnp.asarray(hold))
        q_fej, p_fej = first_estimates(after.clones, after.calib)
        if reset:
            np.testing.assert_allclose(p_fej, after.clones.p_nc, atol=1e-12)
            np.testing.assert_allclose(np.abs(np.sum(q_fej * after.clones.q_nc, axis=1)), 1.0,
                                       atol=1e-12)
            np.testing.assert_array_equal(after.landmarks.lam_fej, after.landmarks.lam)
            np.testing.assert_array_equal(after.nav_fej.p_n, after.nav.p_n)
        else:
            for a, b in zip(jax.tree.leaves(after), jax.tree.leaves(before)):
                np.testing.assert_array_equal(a, b)
            assert np.abs(np.asarray(p_fej) - np.asarray(after.clones.p_nc)).min() > 0.05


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
    the ATE of the same filter on the right configuration, the ATE of the filter estimating
    nothing on the right configuration)."""
    traj = trajectory.figure_eight(DURATION_S, R_bc=config.camera.R_bc)
    online = with_calibration(config, extrinsics=True, time_offset=True)
    wrong = _misconfigured(online, 2.0, 0.03)
    runs = {}
    for seed in SEEDS:
        sim = sequence.simulate(traj, config, seed=seed, duration_s=DURATION_S,
                                prior_biases=True)
        tracks = sequence.track_sequence(sim)
        out, ate = _replay(wrong, tracks._replace(frame_t=tracks.frame_t - CLOCK_S), traj, sim)
        runs[seed] = (out, ate, _replay(online, tracks, traj, sim)[1],
                      _replay(config, tracks, traj, sim)[1])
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
    out, ate, ate_right, _ = flights[0]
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
    the same filter on the right configuration, and within 1.25x that of the filter estimating
    nothing (measured on seeds 0-5: 0.0321 m against 0.0303 m, 1.06x, and 0.0277 m, 1.16x;
    over seeds 0-7 0.0336 m against 0.0311 m, 1.08x, and 0.0278 m, 1.21x; before the first
    estimates waited for the calibration, 1.19x and 1.28x on seeds 0-7). One flight's ratio
    moves with its noise draw (the first seconds, before the calibration has converged, hold
    the difference; between the two right runs alone it is 0.89-1.35x), so the goal is
    asserted on the mean. Every flight ends within 0.5 deg and 2 ms, and each axis of its
    translation within 3.5 sigma: 18 axes, of which a consistent filter puts one beyond 3 sigma
    one time in 20 (seed 2's z is at 3.03 sigma, 2.95 with FEJ from the start; its x, the
    least observable axis, is 1.61 cm off with a final sigma of 0.7 cm, so the translation is
    within 1.5 cm on 7 of seeds 0-7, 1.67 cm on seed 2)."""
    ates = np.array([[ate, right, plain] for _, ate, right, plain in flights.values()])
    for seed, (out, ate, right, _) in flights.items():
        rot_err, p_err, td_err = _errors(config, out)
        print(f"\n[calibration, seed {seed}] ATE {ate:.4f} m against {right:.4f} m; rotation "
              f"{rot_err:.3f} deg, translation {100 * np.linalg.norm(p_err):.2f} cm, offset "
              f"{1000 * td_err:+.2f} ms off")
        assert rot_err < 0.5 and abs(td_err) < 0.002
        assert np.all(np.abs(p_err) < 3.5 * np.asarray(out.calib_sigma[-1])[3:6])
    print(f"\n[calibration] mean ATE {ates[:, 0].mean():.4f} m; right configuration "
          f"{ates[:, 1].mean():.4f} m, estimating nothing {ates[:, 2].mean():.4f} m")
    assert ates[:, 0].mean() <= 1.25 * ates[:, 1].mean()
    assert ates[:, 0].mean() <= 1.25 * ates[:, 2].mean()


def _late_stamps(tracks, late_s: float):
    """``tracks`` with every image stamped ``late_s`` late, less its last two frames (which
    the IMU would no longer cover)."""
    n = len(tracks.frame_t) - 2
    keep = tracks.obs_frame < n
    return tracks._replace(frame_t=tracks.frame_t[:n] + late_s, obs_frame=tracks.obs_frame[keep],
                           obs_id=tracks.obs_id[keep], obs_xy=tracks.obs_xy[keep])


def test_a_start_in_fast_rotation_moves_its_first_clone_over_the_offset(config):
    """Built to break the first clone: a figure-eight started 0.85 s in (the body turning
    fast) whose images are stamped 15 ms late, the offset estimated from its prior 0. The
    start's clone is moved over the offset with the gyro's rate at the start (before, with
    the rate 0 the filter started from, its attitude ignored the offset and pulled the
    estimate toward 0: -0.9 to -2.6 ms after 10 frames, ATE 0.074-0.111 m, 2.8-4.8x the
    run configured with the right offset). Over seeds 0-2 the ATE is within 1.25x that of the
    right configuration (measured 0.93-1.07x) and the offset ends within 1 ms."""
    traj = trajectory.figure_eight(12.0, R_bc=config.camera.R_bc)
    right = with_calibration(config, time_offset_s=-0.015)
    for seed in range(3):
        sim = sequence.simulate(traj, config, seed=seed, prior_biases=True)
        tracks = _late_stamps(sequence.track_sequence(sim), 0.015)
        ate = {}
        for name, cfg in (("prior 0", config), ("right", right)):
            t0 = float(tracks.frame_t[17]) + cfg.calibration.time_offset_s  # IMU clock
            nav0 = nav_state_at(sequence.truth_at(traj, sim.imu, np.array([t0])), t0)
            padded = prepare(tracks, cfg, nav0)
            out = replay(cfg.noise, padded, nav0, cfg)
            t = np.asarray(padded.t)
            ate[name] = ate_rmse(poses(t, np.asarray(out.p_n), np.asarray(out.q_nb)),
                                 sequence.truth_at(traj, sim.imu, t))
            assert abs(float(out.calib.time_offset_s[-1]) + 0.015) < 1e-3
        print(f"\n[seed {seed}, images 15 ms late, start at 0.85 s] ATE {ate['prior 0']:.4f} m "
              f"from the prior 0, {ate['right']:.4f} m configured right")
        assert ate["prior 0"] < 1.25 * ate["right"]
