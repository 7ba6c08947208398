"""Gradients of the tuning losses against finite differences, and a short tuning run."""

import dataclasses
import json
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax import cli
from msckf_jax.config import NoiseParams, load_config, with_calibration, with_filter
from msckf_jax.datasets import DEMO_GT
from msckf_jax.datasets.tracks import write_tracks
from msckf_jax.errors import InputError
from msckf_jax.pipeline import tuning
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.replay import prepare, replay, slice_tracks
from msckf_jax.pipeline.tuning import NOISE_AND_SIGMA, SENSOR_NOISE
from msckf_jax.sim import sequence, trajectory
from tests.helpers import compiled_variants

STEP = 1e-3  # central-difference step in log units (truncation ~1e-7, noise ~1e-11 relative)
FREE = (True,) * len(NoiseParams._fields)  # every leaf tuned
# The tests share the programs `tune` compiles (one per loss: the gradient's is the costliest
# compilation of the suite); the simulated 4 s flight has the real 4 s part's shapes.


@pytest.fixture(scope="module")
def real_part_tracks(v101_tracks):
    """4 s of real tracks from 2.5 s in (still frames, then take-off)."""
    t0 = float(v101_tracks.frame_t[0]) + 2.5
    return slice_tracks(v101_tracks, t0, t0 + 4.0)


@pytest.fixture(scope="module")
def real_part(real_part_tracks, v101_groundtruth, config):
    """`real_part_tracks` prepared from the ground truth, with it."""
    nav0 = nav_state_at(v101_groundtruth, float(real_part_tracks.frame_t[0]))
    return tuning.loss_data(prepare(real_part_tracks, config, nav0), nav0, v101_groundtruth)


@pytest.fixture(scope="module")
def losses(config):
    """The trajectory loss (orientation weighted too) and the NLL."""
    return (tuning.loss_function("ate", config, orientation_weight=1.0),
            tuning.loss_function("nll", config))


@pytest.fixture(scope="module")
def loss_values(losses):
    """Both losses of ``(log-parameters, data)``, jitted once."""
    return jax.jit(lambda theta, data: jnp.stack([loss(tuning.from_log(theta), data)
                                                  for loss in losses]))


def central_differences(values, theta, data):
    """``d values(theta, data) / d theta`` (..., 14) by central differences of `STEP` in each
    log-parameter."""
    columns = []
    for i in range(len(NoiseParams._fields)):
        e = NoiseParams(*(STEP if j == i else 0.0 for j in range(len(NoiseParams._fields))))
        columns.append((np.asarray(values(jax.tree_util.tree_map(jnp.add, theta, e), data))
                        - np.asarray(values(jax.tree_util.tree_map(jnp.subtract, theta, e),
                                            data))) / (2 * STEP))
    return np.stack(columns, axis=-1)


def log_noise(noise):
    """Log-parameters typed as `tune` types them (float64, not weak: the same program)."""
    return tuning.to_log(jax.tree_util.tree_map(lambda x: jnp.asarray(np.float64(x)), noise))


@pytest.mark.parametrize("factor", [1.0, 0.3])
def test_gradients_match_finite_differences(real_part, losses, loss_values, config, factor):
    """The gradients `tune` follows (its compiled value and gradient, batch of one), at the
    datasheet noise and at every noise and sigma 0.3x (features beyond the 95 % quantile:
    Huber weights and Huber's tail in play)."""
    theta = log_noise(tuning.scaled(config.noise, NOISE_AND_SIGMA, factor))
    batch = tuning.batch_data([real_part])
    jac = np.stack([np.asarray(tuning._value_and_grad(loss, FREE)(theta, batch)[1])
                    for loss in losses])  # (2 losses, 14)
    fd = central_differences(loss_values, theta, real_part)
    scale = np.max(np.abs(jac), axis=1, keepdims=True)
    err = np.abs(jac - fd)
    for k, name in enumerate(NoiseParams._fields):
        print(f"{name:24s} ate {jac[0, k]: .6e} ({fd[0, k]: .6e})  "
              f"nll {jac[1, k]: .6e} ({fd[1, k]: .6e})")
    assert np.all(np.isfinite(jac))
    # relative 1e-4, with a floor of 1e-6 of the loss's largest gradient for the parameters
    # that barely matter (init_sigma_position: translation is unobservable)
    assert np.all(err <= 1e-4 * np.abs(jac) + 1e-6 * scale), err / (np.abs(jac) + 1e-300)
    # all but init_sigma_position, and tau_pixel: white tracks (filter.correlated_tracks off)
    assert np.sum(np.abs(jac) > 1e-6 * scale) == 2 * (len(NoiseParams._fields) - 2)
    assert np.all(jac[:, NoiseParams._fields.index("tau_pixel")] == 0.0)


@pytest.mark.parametrize("factor", [0.1, 10.0])
def test_nll_tuning_recovers_from_either_side(config, losses, factor):
    """A 4 s simulated figure-eight with the configured (true) noise, started from the truth;
    every noise and sigma value 10x too small (the hard gate rejects every feature; the old
    NLL, over the fused features, had no gradient at all) or 10x too large: `tune` with its
    default learning rate brings the sensor noise within a factor of 2 of the truth (RMS over
    the five)."""
    traj = trajectory.figure_eight(20.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=3, duration_s=4.0, prior_biases=True)
    train = tuning.prepared(sequence.track_sequence(sim), sim.truth, config)
    truth = config.noise
    start = tuning.scaled(truth, NOISE_AND_SIGMA, factor)
    loss = losses[1]
    result = tuning.tune(loss, train.data, start, steps=25)
    off = {name: tuning.log_distance(noise, truth, SENSOR_NOISE)
           for name, noise in (("start", start), ("tuned", result.noise))}
    print(f"\nnll x{factor:g}: loss {result.losses[0]:.5g} -> {result.best_loss:.5g}; log10 off "
          f"{off['start']:.2f} -> {off['tuned']:.2f}")
    assert result.best_loss < result.losses[0] and np.isfinite(result.losses).all()
    assert off["start"] == pytest.approx(1.0) and off["tuned"] < np.log10(2.0)
    assert compiled_variants(tuning._value_and_grad(loss, FREE)) == 1  # no recompilation per step


def test_common_factor_is_searched_on_the_filter_as_configured(real_part, config):
    """Every noise and sigma value times one factor leaves the Kalman gain as it is (with no
    calibration state estimated: their prior sigmas are not among them). On the real 4 s part
    no feature comes near the gate at 7x, so the filter's loss at 7x equals the datasheet's
    (the gradient has nothing to follow along that direction); at 1/7x the gate rejects
    features and the loss is about 12x. From 1/7x the search finds a factor that brings it
    back within 1.1x the datasheet's."""
    plain = with_calibration(config, time_offset=False)
    search = tuning.loss_function("ate", plain, orientation_weight=1.0, as_configured=True)
    batch = tuning.batch_data([real_part])

    def value(noise, factors=(1.0,)):
        return tuning.common_factor(search, batch, noise, NOISE_AND_SIGMA, factors)

    datasheet = value(config.noise)[0]
    assert value(config.noise, (7.0,))[0] == pytest.approx(datasheet, rel=1e-6)
    start = tuning.scaled(config.noise, NOISE_AND_SIGMA, 1 / 7)
    best, factor, _ = value(start, tuning.SEARCH_FACTORS)
    print(f"\nloss at 1/7x {value(start)[0]:.4g}, searched x{factor:.3g} {best:.4g} "
          f"(datasheet {datasheet:.4g})")
    assert value(start)[0] > 5 * datasheet
    assert factor > 1 and best <= 1.1 * datasheet


def test_tune_plans_the_still_frames_again_for_the_noise_it_searched(real_part_tracks,
                                                                      v101_groundtruth, config):
    """The host plans the still-frame candidates (the zero-velocity terms of the NLL) from the
    noise: on the real 4 s part, fewer from every value 0.1x than from the datasheet's. With
    ``prepare``, `tune` replans them for the noise its factor search found, so its first
    loss is that noise's on its own support, not on the start's."""
    def prepare_at(noise):
        return tuning.prepared(real_part_tracks, v101_groundtruth,
                               dataclasses.replace(config, noise=noise)).data

    small = tuning.scaled(config.noise, NOISE_AND_SIGMA, 0.1)
    still = {name: int(np.sum(prepare_at(noise).padded.plan.still))
             for name, noise in (("0.1x", small), ("datasheet", config.noise))}
    assert still["0.1x"] < still["datasheet"], still
    loss = tuning.loss_function("nll", config)
    search = tuning.loss_function("nll", config, as_configured=True)
    result = tuning.tune(loss, prepare_at(small), small, steps=1, search=search,
                         prepare=prepare_at)
    searched = tuning.scaled(small, NOISE_AND_SIGMA, result.factors[0])
    value = tuning._value_and_grad(loss, FREE)  # the program `tune` runs
    on_own, on_start = (float(value(log_noise(searched), tuning.batch_data([d]))[0])
                        for d in (prepare_at(searched), prepare_at(small)))
    print(f"\nstill candidates {still}; searched x{result.factors[0]:.3g}: first loss "
          f"{result.losses[0]:.6g}, on its own support {on_own:.6g}, on the start's "
          f"{on_start:.6g}")
    assert result.losses[0] == pytest.approx(on_own, rel=1e-9)
    assert abs(on_own - on_start) > 1e-3 * abs(on_own)


def test_nll_counts_gated_features(real_part, losses, config):
    """The NLL's support is every triangulated feature, gated or not: with every noise and
    sigma 10x too small (most features gated) the NLL is higher than with the datasheet's,
    not zero, and its gradient asks for more pixel noise."""
    small = tuning.scaled(config.noise, NOISE_AND_SIGMA, 0.1)
    value_and_grad = tuning._value_and_grad(losses[1], FREE)  # the program `tune` runs
    batch = tuning.batch_data([real_part])
    value, grad = value_and_grad(log_noise(small), batch)
    datasheet, _ = value_and_grad(log_noise(config.noise), batch)
    hard = replay(small, real_part.padded, real_part.nav0, config).reports
    print(f"\nNLL {float(value):.4g} (datasheet {float(datasheet):.4g}); gated "
          f"{int(hard.gated.sum())} of {int(hard.gated.sum() + hard.used.sum())} triangulated; "
          f"d/dlog pixel_noise {float(grad.pixel_noise):.4g}")
    assert hard.gated.sum() > hard.used.sum()  # the hard gate rejects most features
    assert float(value) > float(datasheet) + 1.0  # nats per frame
    assert float(grad.pixel_noise) < 0  # larger pixel noise lowers it


def test_nll_leaves_out_the_landmarks_re_observations(real_part, config):
    """The NLL counts each track once: a frame whose only measurements are landmark
    re-observations (no triangulated feature, not a frame the host found still) adds nothing
    to it, however many landmark observations it fused."""
    reports = replay(config.noise, real_part.padded, real_part.nav0, config).reports
    only_landmarks = ((np.asarray(reports.dof_all) == 0) & ~np.asarray(real_part.padded.plan.still)
                      & (np.asarray(reports.slam_used) > 0))
    print(f"\n{int(only_landmarks.sum())} of {len(only_landmarks)} frames fused landmarks alone")
    assert only_landmarks.sum() >= 10
    assert np.all(np.asarray(reports.nll)[only_landmarks] == 0.0)
    assert np.all(np.asarray(reports.nll)[np.asarray(reports.dof_all) > 0] != 0.0)


def test_the_last_seconds_of_each_file_are_held_out(v101_tracks):
    """`split_held_out`: the frames before the last ``held_out_s`` seconds and those from
    them, every frame in one part; a file too short for both parts is an error naming it."""
    t = v101_tracks.frame_t
    train, test = tuning.split_held_out(v101_tracks, 10.0, "v101.csv")
    assert len(train.frame_t) + len(test.frame_t) == len(t)
    assert train.frame_t[-1] < t[-1] - 10.0 <= test.frame_t[0]
    assert test.frame_t[-1] == t[-1] and abs(test.frame_t[0] - (t[-1] - 10.0)) < 0.06
    whole, none = tuning.split_held_out(v101_tracks, 0.0)
    assert whole is v101_tracks and none is None
    with pytest.raises(InputError, match=r"^v101.csv: 30.0 s of frames, too short to hold "
                                         r"out the last 40 s"):
        tuning.split_held_out(v101_tracks, 40.0, "v101.csv")


def test_tune_command_writes_a_config_that_replay_accepts(v101_tracks, config, tmp_path,
                                                          capsys):
    """``msckf-jax tune`` on two files of real tracks, 3 s (take-off) and 3.5 s after it, the
    last 1 s of each held out and the rest tuned on in segments of the shorter rest's 2 s (in
    its own process, as a user runs it), then ``replay --config``."""
    t0 = float(v101_tracks.frame_t[0]) + 2.5
    part = slice_tracks(v101_tracks, t0, t0 + 3.0)
    tracks, later = tmp_path / "part.csv", tmp_path / "later.csv"
    write_tracks(tracks, part, part.meta)
    write_tracks(later, slice_tracks(v101_tracks, t0 + 3.05, t0 + 6.55), part.meta)
    gt = str(DEMO_GT)
    tuned = tmp_path / "tuned.yaml"
    printed = subprocess.run(
        [sys.executable, "-m", "msckf_jax", "tune", str(tracks), str(later), "--gt", gt, gt,
         "--loss", "ate", "--steps", "3", "--lr", "0.2", "--held-out-s", "1",
         "--out", str(tuned)],
        check=True, capture_output=True, text=True).stdout
    ate = {m[0]: (int(m[1]), float(m[2]), float(m[3])) for m in re.findall(
        r"ATE (train|held out) \((\d+) segments\) ([\d.]+) -> ([\d.]+) m", printed)}
    assert set(ate) == {"train", "held out"}, printed
    # one 2 s segment of each file (the later one's last 0.5 s of its rest dropped), one held out
    assert ate["train"][0] == 2 and ate["held out"][0] == 2
    assert all(0 < a < 0.5 and 0 < b < 0.5 for _, a, b in ate.values())
    # one --gt per track file
    assert cli.main(["tune", str(tracks), str(tracks), "--gt", gt, "--loss", "nll",
                     "--out", str(tuned)]) == 2
    assert "2 track files but 1 ground-truth files" in capsys.readouterr().err
    noise = load_config(tuned).noise
    changed = [n for n in NoiseParams._fields if getattr(noise, n) != getattr(config.noise, n)]
    searched = re.search(r"common factor on the noise: x(\S+) before Adam, x(\S+) after; kept "
                         r"(Adam's result|the start)", printed)
    assert searched, printed
    # unchanged only where the search kept the factor 1 and Adam's result was worse
    assert changed or (searched[1] == "1" and searched[3] == "the start")
    assert all(np.isfinite(getattr(noise, n)) and getattr(noise, n) > 0
                           for n in NoiseParams._fields)
    assert (tmp_path / "tuned_loss.png").stat().st_size > 1000
    out = tmp_path / "out"
    assert cli.main(["replay", str(tracks), "--gt", gt, "--config", str(tuned),
                     "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert np.isfinite(metrics["ate_rmse_m"]) and metrics["frames"] == len(part.frame_t)


@pytest.fixture(scope="module")
def correlated_nll(config):
    """The NLL of the filter with correlated tracks (``filter.correlated_tracks``), and its
    compiled value and gradient (every leaf tuned)."""
    loss = tuning.loss_function("nll", with_filter(config, correlated_tracks=True))
    return loss, tuning._value_and_grad(loss, FREE)


def test_correlated_nll_gradient_matches_finite_differences(real_part, correlated_nll, config):
    """The NLL's gradient with the tracks' error correlated over 5 frames, every noise and
    sigma 0.3x: every leaf's against central differences, ``tau_pixel``'s among them."""
    loss, value_and_grad = correlated_nll
    theta = log_noise(tuning.scaled(config.noise._replace(tau_pixel=5.0), NOISE_AND_SIGMA, 0.3))
    grad = np.asarray(value_and_grad(theta, tuning.batch_data([real_part]))[1])
    value = jax.jit(lambda t, d: loss(tuning.from_log(t), d))
    fd = central_differences(value, theta, real_part)
    for k, name in enumerate(NoiseParams._fields):
        print(f"{name:24s} nll {grad[k]: .6e} ({fd[k]: .6e})")
    scale = np.max(np.abs(grad))
    assert np.all(np.abs(grad - fd) <= 1e-4 * np.abs(grad) + 1e-6 * scale)
    assert abs(grad[NoiseParams._fields.index("tau_pixel")]) > 1e-3 * scale


def test_nll_tells_correlated_track_noise_from_white(config, correlated_nll):
    """Two 4 s simulated figure-eights, one with white pixel noise and one with the noise of
    each track correlated over 8 frames: the correlated filter's NLL (the program `tune` runs)
    is lower at the correlation length the tracks were drawn with than at the other, and its
    gradient at ``tau_pixel`` 1 frame points toward it (up for the correlated tracks, down for
    the white)."""
    traj = trajectory.figure_eight(20.0, R_bc=config.camera.R_bc)
    value_and_grad = correlated_nll[1]
    nll = {}
    for truth in (0.0, 8.0):
        sim = sequence.simulate(traj, config, seed=3, duration_s=4.0, prior_biases=True,
                                tau_pixel=truth)
        batch = tuning.batch_data([tuning.prepared(sequence.track_sequence(sim), sim.truth,
                                                   config).data])
        for tau in (0.01, 1.0, 8.0):
            value, grad = value_and_grad(log_noise(config.noise._replace(tau_pixel=tau)), batch)
            nll[truth, tau] = (float(value), float(grad.tau_pixel))
    print("\n" + "\n".join(f"drawn tau {k[0]:g}, model tau {k[1]:g}: NLL {v[0]:.4f}, "
                           f"d/dlog tau {v[1]:.4g}" for k, v in nll.items()))
    assert nll[0.0, 0.01][0] < nll[0.0, 8.0][0] and nll[8.0, 8.0][0] < nll[8.0, 0.01][0]
    assert nll[0.0, 1.0][1] > 0 > nll[8.0, 1.0][1]
