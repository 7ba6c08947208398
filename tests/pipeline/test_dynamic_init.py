"""Dynamic initialization (`--init auto` in motion): the closed-form solution and its refinement
on simulated flights, the constrained gravity solve, and motions that cannot initialize."""

import json

import numpy as np
import pytest

from msckf_jax import cli
from msckf_jax.config import with_calibration
from msckf_jax.core.geometry import quat_to_rot
from msckf_jax.errors import NotInitializedError, NotStillError
from msckf_jax.pipeline import dynamic_init
from msckf_jax.pipeline.dynamic_init import dynamic_initialize, gravity_on_sphere
from msckf_jax.pipeline.initialization import nav_state_at, start_state
from msckf_jax.pipeline.planning import frames_by_index, gyro_at
from msckf_jax.pipeline.runs import execute
from msckf_jax.sim import sequence, trajectory
from msckf_jax.sim.writers import write_groundtruth_csv, write_tracks_csv


def _window(sim, config, seconds=None):
    """The frames, their times and the IMU of the first ``seconds`` (default: the window on
    which a solution is accepted, ``dynamic_init.window_s``)."""
    tracks = sequence.track_sequence(sim)
    seconds = config.dynamic_init.window_s if seconds is None else seconds
    n = int(np.sum(tracks.frame_t <= tracks.frame_t[0] + seconds + 1e-9))
    return frames_by_index(tracks)[:n], tracks.frame_t[:n], tracks.imu()


def _start_args(traj, config, seed):
    """A simulated flight along ``traj`` and `start_state`'s arguments after ``init`` for it
    (no ground truth, its tracks)."""
    sim = sequence.simulate(traj, config, seed=seed, prior_biases=True)
    tracks = sequence.track_sequence(sim)
    frames = frames_by_index(tracks)
    return sim, (tracks.imu(), float(tracks.frame_t[0]), None, None, config,
                 lambda k: frames[k], tracks.frame_t)


def _start_errors(nav, truth):
    """Tilt error (deg) and body-frame velocity error (m/s) of ``nav`` against ``truth``."""
    R_t, R_e = np.asarray(quat_to_rot(truth.q_nb)), np.asarray(quat_to_rot(nav.q_nb))
    tilt = np.degrees(np.arccos(np.clip((R_t.T @ [0, 0, 1]) @ (R_e.T @ [0, 0, 1]), -1, 1)))
    v_err = np.linalg.norm(R_t.T @ np.asarray(truth.v_n) - R_e.T @ np.asarray(nav.v_n))
    return tilt, v_err


def test_noiseless_flight_is_solved_exactly(config):
    """Without IMU or pixel noise and with zero biases the linear solution and its refinement
    recover the tilt and the velocity of a figure-eight already in flight (1.6 m/s) exactly."""
    traj = trajectory.figure_eight(5.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=0, noiseless=True)
    found = dynamic_initialize(*_window(sim, config), config)
    tilt, v_err = _start_errors(found.nav, nav_state_at(sim.truth, float(sim.truth.t[0])))
    assert found.features > 50 and found.reprojection_px < 1e-3
    assert tilt < 1e-3 and v_err < 1e-3
    assert np.abs(np.asarray(found.nav.bg_b)).max() < 1e-4


def test_gravity_on_sphere_solves_the_constrained_problem():
    """``min g^T A g - 2 a^T g`` on ``|g| = G``: the Lagrange condition holds with a multiplier
    below A's smallest eigenvalue, and no point of a dense sphere sampling does better (for an
    indefinite A too, where the unconstrained problem has no minimum)."""
    rng = np.random.default_rng(3)
    G = 9.81
    for shift in (0.0, -5.0):
        B = rng.normal(size=(3, 3))
        A = B @ B.T + shift * np.eye(3)
        a = rng.normal(size=3) * 20.0
        g = gravity_on_sphere(A, a, G)
        lam = float(np.mean((A @ g - a) / g))
        assert abs(np.linalg.norm(g) - G) < 1e-9
        np.testing.assert_allclose(A @ g - lam * g, a, atol=1e-6 * np.abs(a).max())
        assert lam <= np.linalg.eigvalsh(A)[0] + 1e-9
        u = rng.normal(size=(20000, 3))
        u *= G / np.linalg.norm(u, axis=1, keepdims=True)
        cost = np.einsum("ni,ij,nj->n", u, A, u) - 2 * u @ a
        assert g @ A @ g - 2 * a @ g <= cost.min() + 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_in_flight_start_through_the_command_line(config, tmp_path, seed):
    """A simulated recording that starts in flight (figure-eight at 2.2 m/s, prior-drawn
    biases), replayed as a user would: ``msckf-jax replay tracks.csv --init auto`` initializes
    from its first 3 s (accepted on the first 1.5 s, refined over 3 s; static initialization is
    refused: the IMU is not still) and ends within 2x the ATE of the ground-truth start.
    Measured, the ratio over seeds 0-9: 1.14, 1.01, 1.09, 0.80, 1.03, 1.02, 1.41, 1.36, 1.05,
    1.02; with the solution of the first 1.5 s alone it was 1.27, 1.88, 2.89, 2.13, 2.84, 1.86,
    1.66, 1.61, 2.27, 5.90 (the start's velocity error of up to 0.3 m/s held the difference)."""
    traj = trajectory.figure_eight(20.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=seed, prior_biases=True)
    write_tracks_csv(tmp_path / "tracks.csv", sim, config.camera)
    write_groundtruth_csv(tmp_path / "gt.csv", sim.truth, sim.epoch_ns)
    metrics = {}
    for init in ("auto", "gt"):
        out = tmp_path / init
        assert cli.main(["replay", str(tmp_path / "tracks.csv"), "--gt", str(tmp_path / "gt.csv"),
                         "--init", init, "--out", str(out)]) == 0
        metrics[init] = json.loads((out / "metrics.json").read_text())
    auto, gt = metrics["auto"], metrics["gt"]
    print(f"\n[in-flight start, seed {seed}] ATE {auto['ate_rmse_m']:.4f} m with --init auto "
          f"({auto['init_method']}, {auto['init_delay_s']} s after the first frame), "
          f"{gt['ate_rmse_m']:.4f} m from the ground truth")
    assert auto["init_method"] == "dynamic" and auto["init_delay_s"] == 0.0
    assert auto["divergence_resets"] == 0
    assert auto["ate_rmse_m"] <= 2.0 * gt["ate_rmse_m"]


def test_refinement_over_the_longer_window_is_checked(config):
    """The solution accepted on the first 1.5 s is refined over 3 s: more certain, and its
    velocity within 3 sigma of the truth (measured over seeds 0-5: 0.012-0.073 m/s off, std
    0.032-0.038, where the 1.5 s solution's std is 0.12). A refinement that moves velocity and
    tilt past the 99.9 % bound of the accepted solution's covariance is not trusted (the
    accepted solution is kept): the case built to break it shifts every feature of the later
    frames by 0.05 (normalized; ~23 px). Measured: the refinement keeps 202 of 207 points but
    moves 476 in that chi-square (bound 20.5), so it is the agreement that refuses it."""
    traj = trajectory.figure_eight(6.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=0, prior_biases=True)
    short = dynamic_initialize(*_window(sim, config), config)
    frames, t, imu = _window(sim, config, config.dynamic_init.refine_window_s)
    long = dynamic_initialize(frames, t, imu, config)
    truth0 = nav_state_at(sim.truth, float(t[0]))
    assert long.sigma["init_sigma_velocity"] < short.sigma["init_sigma_velocity"]
    assert _start_errors(long.nav, truth0)[1] < 3 * long.sigma["init_sigma_velocity"]
    n_short = len(_window(sim, config)[1])
    shifted = [(ids, np.asarray(xy) + (0.05 if k >= n_short else 0.0))
               for k, (ids, xy) in enumerate(frames)]
    kept = dynamic_initialize(shifted, t, imu, config)
    for a, b in zip(kept.nav, short.nav):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_motion_that_cannot_initialize_is_refused(config):
    """Built to break it: a slow circle (0.8 m/s, nearly constant acceleration, so gravity and
    the motion hardly separate over a window; unrefused solutions there were off by up to
    1.6 m/s) is refused with the reason over every window of the first 10 s, not started from
    a wrong state."""
    traj = trajectory.circle(14.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=4, prior_biases=True)
    tracks = sequence.track_sequence(sim)
    frames = frames_by_index(tracks)
    with pytest.raises(NotInitializedError, match="not still.*dynamic initialization"):
        start_state("auto", tracks.imu(), float(tracks.frame_t[0]), None, None, config,
                    lambda k: frames[k], tracks.frame_t)


def test_still_window_has_no_excitation(config):
    """A window without motion cannot separate gravity from acceleration: refused, naming the
    excitation threshold (``--init auto`` starts such a recording statically instead)."""
    traj = trajectory.hover(5.0, R_bc=config.camera.R_bc, amplitude_m=0.0, wobble_rad=0.0)
    sim = sequence.simulate(traj, config, seed=1, prior_biases=True)
    with pytest.raises(NotInitializedError, match="dynamic_init.min_accel_std"):
        dynamic_initialize(*_window(sim, config), config)


def test_still_start_through_auto_is_the_static_start(config):
    """A recording that starts still (3 s at rest): ``--init auto`` takes the static
    initialization, the very state ``--init static`` gives, so the two runs are the same.
    (With rotor-like vibration of 0.8 m/s^2 per sample the 0.1 s means spread 0.39 m/s^2, over
    ``static_init.max_accel_std``: then ``static`` refuses and ``auto`` initializes in
    motion once the flight starts.)"""
    _, args = _start_args(trajectory.still_start(8.0, R_bc=config.camera.R_bc), config, 2)
    auto, static = start_state("auto", *args), start_state("static", *args)
    assert auto.method == static.method == "static" and auto.sigma == {}
    for a, b in zip(auto.nav, static.nav):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_steady_motion_the_imu_cannot_tell_from_rest_starts_in_motion(config):
    """Built to break the static start: a slow steady flight (0.3 m/s, sways of 0.2 m/s^2),
    whose IMU passes as still (the 0.1 s means spread under ``static_init``'s limits), so the
    static start began at rest and the filter was lost (a rendered 40 s flight: 30 m ATE).
    The camera shows the motion: ``static`` refuses, naming the image motion, and ``auto``
    starts in motion once the sways excite the IMU enough, at the true velocity. (The still
    start, where the image moves 1.1-1.4 px with the simulated 1 px noise, stays static: the
    test above.)"""
    sim, args = _start_args(trajectory.slow_flight(14.0, R_bc=config.camera.R_bc), config, 3)
    with pytest.raises(NotStillError, match="camera moved.*static_init.max_disparity_px"):
        start_state("static", *args)
    start = start_state("auto", *args)
    assert start.method == "dynamic"
    tilt, v_err = _start_errors(start.nav, nav_state_at(sim.truth, float(start.nav.t)))
    assert tilt < 1.0 and v_err < 0.05  # deg, m/s (the speed is 0.3 m/s)


def _projection_case(config, bg_scale):
    """`dynamic_init._projection`'s inputs on a simulated window: 40 observations of 5 points
    about 3 m in front of the first camera, at ``y`` with a 12 ms clock offset error."""
    traj = trajectory.figure_eight(5.0, R_bc=config.camera.R_bc)
    tracks = sequence.track_sequence(sequence.simulate(traj, config, seed=0, prior_biases=True))
    t, imu = tracks.frame_t[:30], tracks.imu()
    pre = dynamic_init.Preintegrated(t - t[0], *dynamic_init.preintegrate(imu, t),
                                     gyro_at(imu, t), *dynamic_init.bias_jacobians(imu, t))
    rng = np.random.default_rng(1)
    R_bc, p_bc = config.camera.R_bc, config.camera.p_bc
    points = (np.array([0, 0, 3.0]) + 0.5 * rng.normal(size=(5, 3))) @ R_bc.T + p_bc
    y = np.concatenate([[1.0, -0.5, 0.3], [0.3, 0.2, -9.8], rng.normal(size=3) * bg_scale,
                        rng.normal(size=3) * 0.05, [0.012]])
    return pre, y, points, rng.integers(0, 5, 40), rng.integers(0, 30, 40), R_bc, p_bc


@pytest.mark.parametrize("bg_scale", [0.0, 1e-3])
def test_projection_jacobians_match_finite_differences(config, bg_scale):
    """The refinement's Jacobians of each observation's coordinates by the points and by
    ``[v0, g, bg, ba, dtd]`` against central differences of `dynamic_init._projection`
    (float64): within 1e-7 relative per column, with a 12 ms clock offset error (measured
    worst 4e-9), and also at zero offset error. Off zero gyro drift the drift's columns are
    first order (the preintegration's bias sensitivities are taken at zero drift): measured
    1.6e-3 at 1e-3 rad/s, allowed 1e-2."""
    pre, y, points, feature, k, R_bc, p_bc = _projection_case(config, bg_scale)
    for td in (0.012, 0.0):
        y[12] = td

        def xy(y_, points_):
            return dynamic_init._projection(pre, y_, points_, feature, k, R_bc, p_bc)[0]

        _, Z, J_f, J_y = dynamic_init._projection(pre, y, points, feature, k, R_bc, p_bc)
        assert Z.min() > 1.0
        eps = 1e-6
        num_y = np.stack([(xy(y + eps * e, points) - xy(y - eps * e, points)) / (2 * eps)
                          for e in np.eye(13)], axis=-1)
        num_f = np.stack([(xy(y, points + eps * e) - xy(y, points - eps * e)) / (2 * eps)
                          for e in np.eye(3)], axis=-1)
        err_y = np.abs(num_y - J_y).max(axis=(0, 1)) / np.abs(J_y).max(axis=(0, 1))
        tol = np.where((np.arange(13) >= 6) & (np.arange(13) < 9) & (bg_scale > 0), 1e-2, 1e-7)
        assert np.all(err_y < tol), err_y
        assert np.abs(num_f - J_f).max() < 1e-7 * np.abs(J_f).max()


def test_clock_offset_is_found_in_flight(config):
    """Built to break a start that trusts the configured clock: images stamped 10 ms early or
    15 ms late on a figure-eight already in flight. With ``calibration.time_offset`` (the
    default) the start finds the offset within 1 ms (measured on seeds 0-1: 0.21-0.61 ms off)
    and keeps its tilt and velocity; held at the configured 0, the tilt error is 1.15-1.70
    deg against 0.03-0.17 deg (measured), the velocity error 0.10-0.22 m/s against
    0.003-0.081 (1.6-34x). On time, the offset found stays within 1 ms of 0 (measured:
    0.32-0.46 ms)."""
    held = with_calibration(config, time_offset=False)
    traj = trajectory.figure_eight(6.0, R_bc=config.camera.R_bc)
    for seed in (0, 1):
        sim = sequence.simulate(traj, config, seed=seed, prior_biases=True)
        frames, t, imu = _window(sim, config, config.dynamic_init.refine_window_s + 0.1)
        for clock in (0.0, 0.010, -0.015):  # s, t_imu = t_cam + clock
            t_cam = t[2:] - clock  # from the third frame: the IMU covers the window
            found = dynamic_initialize(frames[2:], t_cam, imu, config)
            t0 = float(t_cam[0])  # the start's time, on the IMU clock of the offset 0
            truth = nav_state_at(sequence.truth_at(traj, sim.imu, np.array([t0])), t0)
            tilt, v_err = _start_errors(found.nav, truth)
            assert abs(found.time_offset_s - clock) < 1e-3
            if clock:
                fixed = dynamic_initialize(frames[2:], t_cam, imu, held)
                assert fixed.time_offset_s == 0.0
                tilt_held, v_err_held = _start_errors(fixed.nav, truth)
                assert tilt < 0.3 and tilt_held > 3 * tilt and v_err_held > 1.4 * v_err


def test_in_flight_start_with_a_clock_offset_hands_it_to_the_filter(config, tmp_path):
    """The offset the dynamic start finds is the filter's first estimate: a flight whose
    images are stamped 15 ms late, run as the command line runs it (`execute`, ``--init
    auto``), has its first frame's offset within 2 ms of the truth (the configured prior is 0,
    std 10 ms; measured 1.47 ms off, and 1.46 ms on time, where the start's own std is about
    0.65 ms) and ends within 1 ms (measured 0.23 ms), its ATE within 1.25x that of the same
    recording on time (measured: 0.0215 against 0.0219 m; 0.1081 m when the start held the
    offset at 0 and the first clone ignored it)."""
    traj = trajectory.figure_eight(12.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=0, prior_biases=True)
    tracks = sequence.track_sequence(sim)
    frames = frames_by_index(tracks)
    ate = {}
    for clock in (0.0, -0.015):
        run = execute(config, "flight", tracks.imu(), tracks.frame_t[2:] - clock,
                      lambda k, nav: frames[k + 2], sim.truth, "truth", "auto",
                      tmp_path / str(clock), show_progress=False)
        offset = np.asarray(run.result.calib.time_offset_s)
        assert run.metrics["init_method"] == "dynamic"
        assert abs(offset[0] - clock) < 2e-3 and abs(offset[-1] - clock) < 1e-3
        ate[clock] = run.metrics["ate_rmse_m"]
    print(f"\n[in-flight start, images 15 ms late] ATE {ate[-0.015]:.4f} m, on time "
          f"{ate[0.0]:.4f} m")
    assert ate[-0.015] < 1.25 * ate[0.0]
