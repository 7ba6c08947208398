"""First-estimate Jacobians keep the unobservable yaw consistent: a Monte-Carlo of 8 simulated
60 s flights with FEJ (the default) and without.

The case is built to show the spurious information a filter without FEJ gains along yaw:
- each flight starts at rest on the vertical through the origin (`trajectory.still_start`), so
  the initial covariance holds no yaw information through the velocity and position priors (a
  figure-eight starting at 2 m/s with a 0.05 m/s velocity prior pins the yaw to about 1.3 deg,
  and the test would measure the prior, not the filter);
- a yaw prior of 0.03 rad (1.7 deg): the unobservable yaw error stays what the start drew;
- 0.25 px pixel noise, 30 features per frame: many, precise updates (the simulator draws the
  pixel noise independently per frame; at 1 px a still camera's median image motion is above
  the zero-velocity detector's 0.5 px, and the still start would go without zero-velocity
  updates).
"""

import dataclasses

import numpy as np
import pytest

from msckf_jax.config import with_filter
from msckf_jax.pipeline.consistency import batch_yaw_nees, chi2_bounds, simulated_batch
from msckf_jax.pipeline.replay import replay_batch

RUNS, DURATION_S, LAST_S, RATE_HZ = 8, 60.0, 10.0, 20


@pytest.fixture(scope="module")
def yaw_case(config):
    noise = config.noise._replace(init_sigma_attitude=0.03, pixel_noise=0.25)
    config = dataclasses.replace(config, noise=noise)
    return config, simulated_batch(config, RUNS, DURATION_S, seed=0, still_s=3.0,
                                   max_features=30)


@pytest.mark.parametrize("fej", [True, False], ids=["FEJ", "FEJ off"])
def test_yaw_nees_over_the_last_10_s(yaw_case, fej):
    """The yaw NEES averaged over the runs and the last 10 s inside its 95 % chi-square band
    for 8 runs (1 dof) with FEJ, above it without; with FEJ the yaw sigma keeps its prior,
    without it the filter claims to have learned the yaw (sigma shrinks by a third or more)."""
    config, batch = yaw_case
    out = replay_batch(config.noise, batch.padded, batch.nav0, with_filter(config, fej=fej))
    nees = batch_yaw_nees(batch, out)
    last = nees[:, -int(LAST_S * RATE_HZ):].mean()
    lo, hi = chi2_bounds(1, RUNS)
    sigma = np.sqrt(np.asarray(out.P_imu)[:, :, 2, 2])
    shrink = sigma[:, -1].mean() / sigma[:, 0].mean()
    print(f"\n[yaw, FEJ {'on' if fej else 'off'}, {RUNS} x {DURATION_S:.0f} s] NEES over the "
          f"last {LAST_S:.0f} s {last:.2f} (band [{lo:.2f}, {hi:.2f}]), per run "
          f"{np.round(nees[:, -int(LAST_S * RATE_HZ):].mean(1), 2)}; yaw sigma end / start "
          f"{shrink:.2f}")
    assert nees.shape[0] == RUNS and nees.shape[1] >= DURATION_S * RATE_HZ
    if fej:
        assert lo < last < hi
        assert shrink > 0.9
    else:
        assert last > hi
        assert shrink < 0.67
