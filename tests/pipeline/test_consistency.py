"""Monte-Carlo consistency of the filter on simulated 60 s flights (20 runs)."""

import numpy as np

from msckf_jax.pipeline.consistency import run_nees
from msckf_jax.sim import sequence, trajectory

RUNS, DURATION_S = 20, 60.0


def test_average_nees_within_bounds(config):
    """Random room landmarks, a figure-eight, IMU with the configured noise and Markov biases,
    1 px feature noise; start perturbed by a draw of the initial covariance."""
    traj = trajectory.figure_eight(DURATION_S, R_bc=config.camera.R_bc)
    runs = [run_nees(sequence.simulate(traj, config, seed=s, prior_biases=True), config,
                     np.random.default_rng(1000 + s)) for s in range(RUNS)]
    n = min(len(r.t) for r in runs)
    pos = np.mean([r.position[:n] for r in runs], axis=0)
    att = np.mean([r.orientation[:n] for r in runs], axis=0)
    print(f"\n[consistency, {RUNS} runs x {DURATION_S:.0f} s] mean position NEES "
          f"{pos.mean():.3f}, orientation NEES {att.mean():.3f} (3 expected); "
          f"last 10 s: {pos[-200:].mean():.3f}, {att[-200:].mean():.3f}")
    assert 0.5 * 3 <= pos.mean() <= 2 * 3
    assert 0.5 * 3 <= att.mean() <= 2 * 3
