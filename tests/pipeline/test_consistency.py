"""Monte-Carlo consistency of the filter on simulated 60 s flights (20 runs)."""

import numpy as np

from msckf_jax.pipeline.consistency import batch_monte_carlo

RUNS, DURATION_S = 20, 60.0


def test_nees_within_bounds_in_every_10_s(config):
    """Random room landmarks, a figure-eight, IMU with the configured noise and Markov biases,
    1 px feature noise; start perturbed by a draw of the initial covariance. The runs go
    through `replay_batch`: on a CPU the compiled replay of the step-by-step filter (equal to
    it to 1e-9, `test_replay_scan`) one run after another. The run-averaged NEES of every 10 s
    bin within half and twice its expectation (3)."""
    mc = batch_monte_carlo(config, RUNS, DURATION_S, seed=0)
    n_bins = len(mc.position) // 200  # whole 10 s bins at 20 Hz
    pos_bins, att_bins = (x[:200 * n_bins].reshape(n_bins, 200).mean(axis=1)
                          for x in (mc.position, mc.orientation))
    print(f"\n[consistency, {RUNS} runs x {DURATION_S:.0f} s] position NEES per 10 s "
          f"{np.round(pos_bins, 2)}, orientation {np.round(att_bins, 2)} (3 expected); NIS per "
          f"dof {mc.nis_per_dof:.3f} (every triangulated feature)")
    assert n_bins == 6
    assert np.all((0.5 * 3 <= pos_bins) & (pos_bins <= 2 * 3))
    assert np.all((0.5 * 3 <= att_bins) & (att_bins <= 2 * 3))
    assert 0.8 <= mc.nis_per_dof <= 1.25
