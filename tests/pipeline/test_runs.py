"""Run bookkeeping: progress reporting that does not flood a log, the peak memory, the
frontend observed ahead on its own thread, a frame's outputs read back in one vector; IMU
dropouts in flight."""

import dataclasses
import io
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core.filter import make_filter
from msckf_jax.core.geometry import quat_to_rot, rot_to_quat, so3_log
from msckf_jax.core.state import ATT, POS, VEL, initial_state, nav_state
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.errors import InputError
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.online import ObserveAhead, OnlineFrontend, packed, unpacked
from msckf_jax.pipeline.planning import frame_chunks, frames_by_index
from msckf_jax.pipeline.progress import LogProgress, progress_bar
from msckf_jax.pipeline.runs import execute, peak_memory_mb
from msckf_jax.sim import sequence, trajectory
from msckf_jax.sim.features import camera_poses
from msckf_jax.sim.imu import ideal_imu


def test_a_frames_outputs_come_back_exactly_from_one_vector():
    """`packed` in the program, `unpacked` on the host: every leaf back with its shape, dtype
    and value (integers up to 2^53 and booleans exactly, an empty landmark array too); a
    vector of the wrong length is refused."""
    tree = {"count": jnp.asarray(2**53 - 1), "still": jnp.asarray(True),
            "P": jnp.arange(12.0).reshape(3, 4) / 7.0, "points": jnp.zeros((0, 3)),
            "flags": jnp.asarray([True, False, True]), "t": jnp.asarray(1403715273.262143)}
    vector = np.asarray(jax.jit(packed)(tree))
    assert vector.shape == (1 + 1 + 12 + 0 + 3 + 1,) and vector.dtype == np.float64
    back = unpacked(vector, jax.eval_shape(lambda: tree))
    for name, value in tree.items():
        assert back[name].dtype == value.dtype and back[name].shape == value.shape, name
        np.testing.assert_array_equal(back[name], np.asarray(value), err_msg=name)
    with pytest.raises(ValueError, match="17 values, expected 18"):
        unpacked(vector[:-1], jax.eval_shape(lambda: tree))


def test_progress_on_a_log_is_one_line_every_few_seconds():
    """Not a terminal: 600 quick frames give one line (at the end), not one per frame; with no
    minimum interval every update prints."""
    log = io.StringIO()
    with progress_bar(600, True, log) as bar:
        assert isinstance(bar, LogProgress)
        for _ in range(600):
            bar.update()
        bar.set_postfix(realtime="9.0x")
    lines = log.getvalue().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("msckf-jax: frame 600/600, ") and "realtime 9.0x" in lines[0]
    log = io.StringIO()
    with LogProgress(3, log, every_s=0.0, unit="step") as bar:
        for _ in range(3):
            bar.update()
    assert log.getvalue().splitlines()[-2:] == ["msckf-jax: step 3/3, 0 s"] * 2
    assert len(log.getvalue().splitlines()) == 4
    quiet = io.StringIO()
    with progress_bar(10, False, quiet) as bar:
        bar.update()
    assert quiet.getvalue() == ""


def _resident_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.mark.skipif(not Path("/proc/self/status").is_file(), reason="Linux /proc")
def test_peak_memory_covers_what_this_process_held():
    before = _resident_mb()
    block = np.ones(300 * 2**20 // 8)  # 300 MiB, every page written
    held = _resident_mb()
    assert held > before + 290
    del block
    assert peak_memory_mb() >= held - 1


def test_frames_observed_ahead_come_back_in_order_one_call_at_a_time():
    """`ObserveAhead` serves a submitted frame once, finishes a submitted frame the filter
    skipped before observing the next (the frontend is sequential), never runs two calls at
    once, and raises a frontend's error where its frame is asked for."""
    calls, running = [], []

    def observe(k, nav):
        running.append(k)
        assert len(running) == 1, "two observe calls at once"
        time.sleep(0.01)
        calls.append((k, nav))
        running.pop()
        if k == 9:
            raise InputError("frame 9 is black")
        return k

    with ObserveAhead(observe) as frontend:
        assert frontend(0, "nav0") == 0
        frontend.submit(1, "nav0")
        assert frontend(1, "nav1") == 1  # the submitted call, with the estimate it was given
        frontend.submit(2, "nav1")
        assert frontend(3, "nav2") == 3  # frame 2 skipped: finished first, then frame 3
        frontend.submit(9, "nav3")
        with pytest.raises(InputError, match="black"):
            frontend(9, "nav4")
    assert calls == [(0, "nav0"), (1, "nav0"), (2, "nav1"), (3, "nav2"), (9, "nav3")]
    assert frontend.waiting_s > 0


def test_imu_dropouts_in_flight_are_bridged_with_the_motion_unknown(config, tmp_path, capsys):
    """Built to break the bridge: a figure-eight in flight (2 m/s, turning) loses its IMU for
    0.2 s at 4 s and 0.5 s at 8 s; the images go on. Inside a bridged gap the interpolated
    rate and specific force get `imu.gap_gyro_density` / `gap_accel_density`, so the frames
    there update a state whose uncertainty covers the unknown motion. Measured (seed 0, 100
    tracks per frame): ATE 0.0155 m without the dropouts, 0.0304 m with them (the position
    the vision alone keeps across 0.5 s); with the gap densities at 0 (the IMU's own noise
    across the gap, as before) 0.0480 m."""
    traj = trajectory.figure_eight(12.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=0, prior_biases=True, max_features=100)
    tracks = sequence.track_sequence(sim)
    frames = frames_by_index(tracks)
    t = tracks.imu_t - tracks.imu_t[0]
    lost = ((t >= 4.0) & (t < 4.2)) | ((t >= 8.0) & (t < 8.5))
    dropped = tracks._replace(imu_t=tracks.imu_t[~lost], gyro_b=tracks.gyro_b[~lost],
                              accel_b=tracks.accel_b[~lost])
    no_gap_noise = dataclasses.replace(config, imu=dataclasses.replace(
        config.imu, gap_gyro_density=0.0, gap_accel_density=0.0))
    ate = {}
    for name, cfg, seq in (("whole", config, tracks), ("dropouts", config, dropped),
                           ("no gap noise", no_gap_noise, dropped)):
        run = execute(cfg, "flight", seq.imu(), seq.frame_t, lambda k, nav: frames[k],
                      sim.truth, "truth", "gt", tmp_path / name.replace(" ", "_"),
                      show_progress=False)
        ate[name] = run.metrics["ate_rmse_m"]
    assert "IMU gap of 0.505 s" in capsys.readouterr().err
    print(f"\n[IMU dropouts of 0.2 and 0.5 s] ATE {ate['dropouts']:.4f} m, without them "
          f"{ate['whole']:.4f} m, without the gap noise {ate['no gap noise']:.4f} m")
    assert ate["dropouts"] < 2.5 * ate["whole"]
    assert ate["no gap noise"] > 1.3 * ate["dropouts"]


def test_a_run_that_fuses_nothing_for_seconds_says_so(config, tmp_path, capsys):
    """Built to break the filter silently: a flight whose camera sees nothing for 2 s (frames
    without a feature from 3 to 5 s) is propagated on the IMU alone there; the run warns,
    naming the interval, and records its length. The same flight with every frame: single
    frames without an update at most, no warning."""
    traj = trajectory.figure_eight(8.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=0, prior_biases=True, max_features=100)
    tracks = sequence.track_sequence(sim)
    frames = frames_by_index(tracks)
    t = tracks.frame_t - tracks.frame_t[0]
    blind = (t >= 3.0) & (t < 5.0)
    nothing = (np.zeros(0, np.int64), np.zeros((0, 2)))
    longest = {}
    for name, observe in (("seeing", lambda k, nav: frames[k]),
                          ("blind", lambda k, nav: nothing if blind[k] else frames[k])):
        run = execute(config, "flight", tracks.imu(), tracks.frame_t, observe, sim.truth,
                      "truth", "gt", tmp_path / name, show_progress=False)
        longest[name] = run.metrics["longest_without_update_s"]
        err = capsys.readouterr().err
        assert ("fused nothing" in err) == (name == "blind")
    assert longest["seeing"] < 0.25  # s: a few frames at most (measured 0.1)
    assert 1.9 <= longest["blind"] <= 2.5  # the 2 s, and the frames new tracks need after it
    assert "fused nothing for" in err and "its estimate there is the IMU's alone" in err


def _gap_nees(config, sim, traj, t_gap: float, length_s: float) -> float:
    """NEES (attitude, velocity, position: 9 dof) of the filter propagated from the true state
    0.1 s before an IMU gap of ``length_s`` at ``t_gap`` to 0.1 s after it, no update."""
    imu = sim.imu
    keep = (imu.t < t_gap) | (imu.t >= t_gap + length_s)
    samples = ImuSamples(imu.t[keep], imu.gyro_b[keep], imu.accel_b[keep])
    t0, t1 = t_gap - 0.1, t_gap + length_s + 0.1
    truth = sequence.truth_at(traj, imu, np.array([t0, t1]))
    nav0 = nav_state_at(truth, t0)
    state = initial_state(nav0, config.noise._replace(
        init_sigma_attitude=1e-4, init_sigma_velocity=1e-3, init_sigma_position=1e-3),
        config.filter.max_clones, config.filter.max_features)
    propagate = make_filter(config).propagate
    for chunk in frame_chunks(samples, t0, t1, 64, max_gap_s=config.imu.max_gap_s):
        state = propagate(state, chunk, config.noise)
    end = nav_state_at(truth, t1)
    R_err = np.asarray(quat_to_rot(end.q_nb)) @ np.asarray(quat_to_rot(state.nav.q_nb)).T
    err = np.concatenate([np.asarray(so3_log(R_err)), np.asarray(end.v_n - state.nav.v_n),
                          np.asarray(end.p_n - state.nav.p_n)])
    rows = np.r_[np.arange(15)[ATT], np.arange(15)[VEL], np.arange(15)[POS]]
    P = np.asarray(state.P)[np.ix_(rows, rows)]
    return float(err @ np.linalg.solve(P, err))


def test_propagation_across_an_imu_gap_covers_the_unknown_motion(config):
    """Across a gap the filter integrates measurements interpolated from its two ends; in
    flight their error is the motion's, not the IMU's noise. Propagated from the truth across
    0.2 s and 0.5 s gaps at six places of a turning figure-eight (no update), the error's NEES
    (9 dof) stays under the 99.9 % chi-square bound (27.9) with the gap densities
    (`imu.gap_gyro_density`, `gap_accel_density`; measured at most 0.02: conservative on this
    smooth motion), while with the IMU's own noise the 0.5 s gaps are far outside (measured
    163-233; 1-2 for 0.2 s): the overconfidence that made a rendered 40 s flight (V1_02's
    ground truth) with a 0.5 s dropout end 17.1 m off (0.0135 m now, 0.014 m without the
    dropout)."""
    traj = trajectory.figure_eight(12.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=0, prior_biases=True)
    no_gap_noise = dataclasses.replace(config, imu=dataclasses.replace(
        config.imu, gap_gyro_density=0.0, gap_accel_density=0.0))
    for t_gap in (2.0, 3.5, 5.0, 6.5, 8.0, 9.5):
        for length_s in (0.2, 0.5):
            nees = _gap_nees(config, sim, traj, t_gap, length_s)
            nees_imu = _gap_nees(no_gap_noise, sim, traj, t_gap, length_s)
            print(f"gap {length_s} s at {t_gap} s: NEES {nees:.2f}, with the IMU's noise "
                  f"{nees_imu:.0f}")
            assert nees < 27.9 and (length_s < 0.5 or nees_imu > 100.0)


class _FrameTimes:
    """A `Sequence`'s frame times at 20 Hz, without images (what `OnlineFrontend._motion`
    reads)."""

    def frame_times(self):
        return np.arange(1.0, 19.0, 0.05)

    def frames(self):
        return iter(())


def test_the_online_prediction_is_the_camera_motion_between_two_images(config):
    """On a figure-eight flight with an ideal IMU, from the estimate of an earlier frame (the
    host reads frames back two behind): ``R_cp`` exactly (the gyro carries the estimate's
    attitude to the previous image), ``p_cp`` (the velocity held constant, the lever arm
    rotated) to what the change of velocity since that estimate moves it (4e-5 and 4e-4 m of
    0.11 m)."""
    traj = trajectory.figure_eight(20.0, R_bc=config.camera.R_bc)
    t_imu = np.arange(0.0, 20.0, 0.005)
    imu = ImuSamples(t_imu, *ideal_imu(traj, t_imu, config.imu.gravity))
    frontend = OnlineFrontend(_FrameTimes(), config, imu)
    frontend.close()
    frontend.previous, k = 100, 101
    t = frontend.t_imu
    s = trajectory.evaluate(traj, np.array([t[98], t[100], t[101]]))
    R_nc, p_nc = camera_poses(s.R_nb, s.p_n, config.camera)
    expected_R, expected_p = R_nc[2].T @ R_nc[1], R_nc[2].T @ (p_nc[1] - p_nc[2])
    for j, bound in ((1, 0.002), (0, 0.02)):  # the estimate at the previous image, two before
        nav = nav_state(s.t[j], np.asarray(rot_to_quat(s.R_nb[j])), s.v_n[j], s.p_n[j])
        R_cp, p_cp = frontend._motion(k, nav)
        np.testing.assert_allclose(R_cp, expected_R, atol=1e-6)  # the gyro's integration
        error = np.linalg.norm(p_cp - expected_p)
        print(f"estimate from {s.t[1] - s.t[j]:.2f} s before: |p_cp| {np.linalg.norm(p_cp):.4f} m, "
              f"error {error:.2e} m")
        assert error < bound * np.linalg.norm(expected_p)  # measured: 0.04 %, 0.4 %
