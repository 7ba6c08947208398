"""The zero-velocity detector on simulated recordings built to break it: a slow flight past
distant texture with rotor-like IMU vibration (little image motion, gravity-sized specific
force), and a recording that starts still with the rotors running.

The simulator draws pixel noise independently per frame, unlike KLT on a still image (whose
error is nearly constant), so these runs use 0.25 px to keep a still camera's median image
motion under the 0.5 px threshold, as on real images."""

import numpy as np
import pytest

from msckf_jax.datasets.groundtruth import poses
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.pipeline.evaluation import ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.online import run_tracks
from msckf_jax.pipeline.planning import imu_window, planner_for
from msckf_jax.pipeline.replay import prepare
from msckf_jax.sim import features, sequence, trajectory

PIXEL_NOISE_PX = 0.25


def _run(config, traj, duration_s, vibration, landmarks_p_n=None, seed=3):
    sim = sequence.simulate(traj, config, seed=seed, duration_s=duration_s, prior_biases=True,
                            vibration=vibration, landmarks_p_n=landmarks_p_n,
                            pixel_noise_px=PIXEL_NOISE_PX)
    tracks = sequence.track_sequence(sim)
    nav0 = nav_state_at(sim.truth, float(tracks.frame_t[0]))
    plans = prepare(tracks, config, nav0).plan
    result = run_tracks(tracks, config, nav0)
    speed = np.linalg.norm(sim.truth.v_n, axis=1)
    ate = ate_rmse(poses(result.t, result.p_n, result.q_nb), sim.truth)
    return result, plans, speed, ate


@pytest.fixture(scope="module")
def slow_flight(config):
    """0.3-0.4 m/s past walls 10-25 m away, heading nearly constant; IMU vibration 0.03 rad/s
    and 0.8 m/s^2 per sample (a slow machine-hall flight measures 0.75-0.95 m/s^2)."""
    landmarks = features.room_landmarks(np.random.default_rng(3), 6000, size_m=(30.0, 20.0, 12.0),
                                        center_n=(10.0, 0.0, 1.5))
    traj = trajectory.slow_flight(32.0, R_bc=config.camera.R_bc)
    return _run(config, traj, 30.0, (0.03, 0.8), landmarks)


@pytest.fixture(scope="module", params=[3, 9], ids=["small bias", "bias along gravity"])
def still_start(config, request):
    """3 s at rest (vibration 0.02 rad/s, 0.3 m/s^2 per sample), then a figure-eight. Seed 9
    draws an accelerometer bias of 1.9 sigma along gravity: the mean specific force's magnitude
    is 0.19 m/s^2 off g, past a host test that ignored the bias prior (0.175 m/s^2)."""
    traj = trajectory.still_start(20.0, R_bc=config.camera.R_bc, still_s=3.0)
    return _run(config, traj, 20.0, (0.02, 0.3), seed=request.param)


def test_never_fires_in_slow_flight(slow_flight):
    result, plans, speed, ate = slow_flight
    candidates = int(np.sum(plans.still))
    print(f"\n[slow flight 30 s] image+accelerometer candidates {candidates} frames, "
          f"zero-velocity updates {int(result.reports.still.sum())}, ATE {ate:.3f} m")
    assert speed.min() > 0.25
    assert candidates > 20  # the image motion alone would call these frames still
    assert not result.reports.still.any()
    assert ate < 0.15 and result.resets == 0


def test_fires_from_the_first_second_of_a_still_start(still_start):
    result, plans, speed, ate = still_start
    t = result.t - result.t[0]
    still = speed < 1e-3  # m/s; the fitted spline eases into the motion
    fired = result.reports.still
    print(f"\n[still start] zero-velocity updates on {fired[still].mean():.0%} of the still "
          f"frames, first at {t[np.argmax(fired)]:.2f} s; ATE {ate:.4f} m")
    assert t[still].max() > 2.9
    assert t[np.argmax(fired)] < 1.0
    assert fired[still & (t > 0.5)].mean() > 0.85
    assert not fired[speed > 0.05].any()
    assert ate < 0.05


def test_a_still_camera_does_not_fill_the_window(still_start, config):
    """While still, each frame replaces the newest clone: one or two slots, not a full window."""
    _, plans, speed, _ = still_start
    slots = np.asarray(plans.slot)[speed < 1e-3]
    assert len(np.unique(slots)) <= 3 < config.filter.max_clones
    moving = np.asarray(plans.slot)[speed > 0.3]
    assert len(np.unique(moving)) == config.filter.max_clones


def test_the_host_test_allows_for_the_accelerometer_bias_prior(config):
    """On the biased still start (seed 9) the 0.2 s means' magnitude is off g by more than the
    noise-only bound, which would refuse every still frame; the bound with the bias prior
    (``noise.init_sigma_accel_bias``) accepts them."""
    traj = trajectory.still_start(20.0, R_bc=config.camera.R_bc, still_s=3.0)
    sim = sequence.simulate(traj, config, seed=9, duration_s=3.0, prior_biases=True,
                            vibration=(0.02, 0.3), pixel_noise_px=PIXEL_NOISE_PX)
    imu = ImuSamples(sim.imu.t, sim.imu.gyro_b, sim.imu.accel_b)
    windows = [imu_window(imu, t, config.filter.zupt_window_s) for t in np.arange(0.5, 2.9, 0.1)]
    test = planner_for(config).still
    noise_only = test._replace(accel_bias_sigma=0.0)
    offset = np.mean([np.linalg.norm(w.accel_mean_b) - config.imu.gravity for w in windows])
    bound = 1.96 * noise_only.accel_sigma / np.sqrt(config.filter.zupt_window_s)
    assert offset > bound
    assert np.mean([noise_only.accel_still(w) for w in windows]) < 0.3
    assert all(test.accel_still(w) for w in windows)
