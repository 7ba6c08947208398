"""Batched replays over Monte-Carlo runs and parameter sets (one after another on a CPU, or
vmapped), and their consistency statistics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.pipeline.consistency import batch_monte_carlo, batch_statistics, simulated_batch
from msckf_jax.pipeline.replay import replay, replay_batch
from msckf_jax.pipeline.sweep import monte_carlo_on_dask


@pytest.fixture(scope="module")
def batch(config):
    return simulated_batch(config, runs=2, duration_s=3.0, seed=7)


def run(tree, r):
    return jax.tree_util.tree_map(lambda x: x[r], tree)


def assert_same(batched, single):
    for name in ("p_n", "q_nb", "v_n", "P_imu"):
        err = np.max(np.abs(np.asarray(getattr(batched, name)) - np.asarray(getattr(single, name))))
        assert err < 1e-9, (name, err)
    for name in ("used", "gated", "failed", "dof", "still"):
        assert np.array_equal(np.asarray(getattr(batched.reports, name)),
                              np.asarray(getattr(single.reports, name))), name
    np.testing.assert_allclose(np.asarray(batched.reports.nis), np.asarray(single.reports.nis),
                               rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("devices", [None, "cpu"], ids=["default", "vmapped"])
def test_batch_over_runs_equals_single_replays(batch, config, devices):
    """By default on this CPU the runs one after another; given the device, one vmapped
    program (every block of update rows, valid or not: the same numbers to 1e-9)."""
    devices = None if devices is None else jax.devices("cpu")[:1]
    out = replay_batch(config.noise, batch.padded, batch.nav0, config, devices=devices)
    assert out.p_n.shape[:2] == batch.padded.t.shape
    for r in range(2):
        assert_same(run(out, r), replay(config.noise, run(batch.padded, r), run(batch.nav0, r),
                                        config))
    assert np.asarray(out.reports.used).sum() > 0
    assert not np.allclose(np.asarray(out.p_n[0]), np.asarray(out.p_n[1]))


def test_monte_carlo_split_over_dask_workers_equals_one_batch(batch, config):
    """The two runs of ``batch`` (seed 7), one per worker process: the same statistics as the
    one batch of both."""
    whole = batch_statistics(batch, replay_batch(config.noise, batch.padded, batch.nav0,
                                                 config))
    split = monte_carlo_on_dask(config, runs=2, duration_s=3.0, seed=7, workers=2, cache=True)
    np.testing.assert_allclose(split.position, whole.position, rtol=1e-9)
    np.testing.assert_allclose(split.orientation, whole.orientation, rtol=1e-9)
    assert split.nis_per_dof == pytest.approx(whole.nis_per_dof, rel=1e-9)
    assert split.nees_bounds == whole.nees_bounds and np.all(whole.position > 0)


@pytest.mark.parametrize("devices", [None, "cpu"], ids=["default", "vmapped"])
def test_batch_over_parameter_sets(batch, config, devices):
    """Two noise settings (pixel noise 1 and 3 px) x two runs: axes (S, R)."""
    sets = config.noise._replace(pixel_noise=3.0 * config.noise.pixel_noise)
    noise = jax.tree_util.tree_map(lambda a, b: jnp.array([a, b]), config.noise, sets)
    devices = None if devices is None else jax.devices("cpu")[:1]
    out = replay_batch(noise, batch.padded, batch.nav0, config, runs=True, params=True,
                       devices=devices)
    assert out.p_n.shape[:3] == (2,) + batch.padded.t.shape
    for s, params in enumerate((config.noise, sets)):
        assert_same(run(run(out, s), 1), replay(params, run(batch.padded, 1),
                                                run(batch.nav0, 1), config))
    # a larger pixel noise weighs the same residuals less: smaller NIS
    assert np.asarray(out.reports.nis[1]).sum() < np.asarray(out.reports.nis[0]).sum()


def test_batched_monte_carlo_is_consistent(config):
    """8 runs x 10 s in one batch: average NEES near 3 (dof) and NIS per dof near 1."""
    mc = batch_monte_carlo(config, runs=8, duration_s=10.0, seed=100)
    lo, hi = mc.nees_bounds
    print(f"\n[batched MC 8 x 10 s] NEES position {mc.position.mean():.3f}, orientation "
          f"{mc.orientation.mean():.3f} (one frame's 95 % band [{lo:.2f}, {hi:.2f}]); "
          f"NIS/dof {mc.nis_per_dof:.3f} (95 % band {mc.nis_bounds[0]:.3f}-"
          f"{mc.nis_bounds[1]:.3f})")
    assert lo < 3.0 < hi
    assert 0.5 * 3 <= mc.position.mean() <= 2 * 3
    assert 0.5 * 3 <= mc.orientation.mean() <= 2 * 3
    assert 0.8 <= mc.nis_per_dof <= 1.25
