"""Monte-Carlo consistency of the filter on simulated 60 s flights (20 runs)."""

import numpy as np

from msckf_jax.pipeline.consistency import run_nees
from msckf_jax.sim import sequence, trajectory

RUNS, DURATION_S = 20, 60.0


def test_nees_within_bounds_in_every_10_s(config):
    """Random room landmarks, a figure-eight, IMU with the configured noise and Markov biases,
    1 px feature noise; start perturbed by a draw of the initial covariance. The run-averaged
    NEES of every 10 s bin within half and twice its expectation (3)."""
    traj = trajectory.figure_eight(DURATION_S, R_bc=config.camera.R_bc)
    runs = [run_nees(sequence.simulate(traj, config, seed=s, prior_biases=True), config,
                     np.random.default_rng(1000 + s)) for s in range(RUNS)]
    n = min(len(r.t) for r in runs)
    pos = np.mean([r.position[:n] for r in runs], axis=0)
    att = np.mean([r.orientation[:n] for r in runs], axis=0)
    n_bins = n // 200  # whole 10 s bins at 20 Hz
    pos_bins, att_bins = (x[:200 * n_bins].reshape(n_bins, 200).mean(axis=1) for x in (pos, att))
    print(f"\n[consistency, {RUNS} runs x {DURATION_S:.0f} s] position NEES per 10 s "
          f"{np.round(pos_bins, 2)}, orientation {np.round(att_bins, 2)} (3 expected)")
    assert n_bins == 6
    assert np.all((0.5 * 3 <= pos_bins) & (pos_bins <= 2 * 3))
    assert np.all((0.5 * 3 <= att_bins) & (att_bins <= 2 * 3))
