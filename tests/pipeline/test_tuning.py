"""Gradients of the tuning losses against finite differences, and a short tuning run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax import cli
from msckf_jax.config import NoiseParams, load_config
from msckf_jax.datasets import DEMO_GT
from msckf_jax.datasets.tracks import write_tracks
from msckf_jax.pipeline import tuning
from msckf_jax.pipeline.consistency import perturbed_start
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.replay import prepare, slice_tracks
from msckf_jax.sim import sequence, trajectory
from tests.helpers import compiled_variants

STEP = 1e-3  # central-difference step in log units (truncation ~1e-7, noise ~1e-11 relative)


@pytest.fixture(scope="module")
def real_losses(v101_tracks, v101_groundtruth, config):
    """Both losses over 4 s of real tracks from 2.5 s in (still frames, then take-off)."""
    t0 = float(v101_tracks.frame_t[0]) + 2.5
    part = slice_tracks(v101_tracks, t0, t0 + 4.0)
    nav0 = nav_state_at(v101_groundtruth, float(part.frame_t[0]))
    data = tuning.loss_data(prepare(part, config, nav0), nav0, v101_groundtruth)
    ate = tuning.loss_function("ate", config, orientation_weight=1.0)
    nll = tuning.loss_function("nll", config)
    return lambda theta: jnp.stack([ate(tuning.from_log(theta), data),
                                    nll(tuning.from_log(theta), data)])


def test_gradients_match_finite_differences(real_losses, config):
    theta = tuning.to_log(jax.tree_util.tree_map(jnp.asarray, config.noise))
    jac = np.stack(jax.jit(jax.jacrev(real_losses))(theta), axis=1)  # (2 losses, 13)
    losses = jax.jit(real_losses)
    fd = np.zeros_like(jac)
    for i in range(len(NoiseParams._fields)):
        e = NoiseParams(*(STEP if j == i else 0.0 for j in range(len(NoiseParams._fields))))
        plus = jax.tree_util.tree_map(jnp.add, theta, e)
        minus = jax.tree_util.tree_map(jnp.subtract, theta, e)
        fd[:, i] = (np.asarray(losses(plus)) - np.asarray(losses(minus))) / (2 * STEP)
    scale = np.max(np.abs(jac), axis=1, keepdims=True)
    err = np.abs(jac - fd)
    for k, name in enumerate(NoiseParams._fields):
        print(f"{name:24s} ate {jac[0, k]: .6e} ({fd[0, k]: .6e})  "
              f"nll {jac[1, k]: .6e} ({fd[1, k]: .6e})")
    assert np.all(np.isfinite(jac))
    # relative 1e-4, with a floor of 1e-6 of the loss's largest gradient for the parameters
    # that barely matter (init_sigma_position: translation is unobservable)
    assert np.all(err <= 1e-4 * np.abs(jac) + 1e-6 * scale), err / (np.abs(jac) + 1e-300)
    assert np.sum(np.abs(jac) > 1e-6 * scale) == 2 * 12  # all but init_sigma_position


def test_nll_tuning_moves_toward_truth(config):
    """Simulated 4 s figure-eight with the configured (true) noise; the pixel noise starts 10x
    too large, the other parameters true."""
    traj = trajectory.figure_eight(20.0, R_bc=config.camera.R_bc)
    sim = sequence.simulate(traj, config, seed=3, duration_s=4.0, prior_biases=True)
    nav0 = perturbed_start(sim, config.noise, np.random.default_rng(0))
    data = tuning.loss_data(prepare(sequence.track_sequence(sim), config, nav0), nav0)
    truth = config.noise
    start = truth._replace(pixel_noise=10 * truth.pixel_noise)
    names = ("pixel_noise",)
    loss = tuning.loss_function("nll", config)
    result = tuning.tune(loss, data, start, steps=8, learning_rate=0.3, names=names)
    print(f"\nNLL {result.losses[0]:.4f} -> {result.best_loss:.4f}; "
          + ", ".join(f"{n} {getattr(start, n):.3g} -> {getattr(result.noise, n):.3g} "
                      f"(truth {getattr(truth, n):.3g})" for n in names))
    assert result.best_loss < result.losses[0]
    free = tuple(n in names for n in NoiseParams._fields)
    assert compiled_variants(tuning._value_and_grad(loss, free)) == 1  # no recompilation per step
    for n in names:
        before = abs(np.log(getattr(start, n) / getattr(truth, n)))
        assert abs(np.log(getattr(result.noise, n) / getattr(truth, n))) < before, n
    untouched = [n for n in NoiseParams._fields if n not in names]
    assert all(np.isclose(getattr(result.noise, n), getattr(start, n), rtol=1e-12, atol=0)
               for n in untouched)


def test_tune_command_writes_a_config_that_replay_accepts(v101_tracks, config, tmp_path):
    """``msckf-jax tune`` on 3 s of real tracks (take-off), then ``replay --config``."""
    t0 = float(v101_tracks.frame_t[0]) + 2.5
    part = slice_tracks(v101_tracks, t0, t0 + 3.0)
    tracks = tmp_path / "part.csv"
    write_tracks(tracks, part, part.meta)
    gt = str(DEMO_GT)
    tuned = tmp_path / "tuned.yaml"
    assert cli.main(["tune", str(tracks), "--gt", gt, "--loss", "ate", "--steps", "3",
                     "--lr", "0.2", "--out", str(tuned)]) == 0
    noise = load_config(tuned).noise
    changed = [n for n in NoiseParams._fields if getattr(noise, n) != getattr(config.noise, n)]
    assert changed and all(np.isfinite(getattr(noise, n)) and getattr(noise, n) > 0
                           for n in NoiseParams._fields)
    assert (tmp_path / "tuned_loss.png").stat().st_size > 1000
    out = tmp_path / "out"
    assert cli.main(["replay", str(tracks), "--gt", gt, "--config", str(tuned),
                     "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert np.isfinite(metrics["ate_rmse_m"]) and metrics["frames"] == len(part.frame_t)
