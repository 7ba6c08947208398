"""Filter consistency on simulated runs: NEES of position and orientation, NIS, and the
two-sided 95 % chi-square bounds of their Monte-Carlo averages; `batch_monte_carlo` runs the
Monte-Carlo runs as one `replay_batch` (vmapped on a GPU, one after another on a CPU)."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from msckf_jax.config import Config
from msckf_jax.core.geometry import quat_from_rotvec, quat_mul, quat_to_rot, so3_log
from msckf_jax.core.state import ATT, POS, initial_covariance, nav_state
from msckf_jax.core.update import Z975, chi2_quantile
from msckf_jax.pipeline.replay import (
    PaddedSequence,
    ReplayResult,
    prepare,
    replay_batch,
    stack,
    stack_sequences,
)
from msckf_jax.sim import trajectory
from msckf_jax.sim.sequence import Simulation, simulate, track_sequence


def perturbed_start(sim: Simulation, noise, rng):
    """Initial estimate: the true first state with an error drawn from the initial covariance
    (biases start at zero: the simulator draws the true ones from the same prior)."""
    truth = sim.truth
    sig = np.sqrt(np.diag(np.asarray(initial_covariance(noise, 0))))[:15]
    dx = rng.normal(size=15) * sig
    q = quat_mul(quat_from_rotvec(jnp.asarray(-dx[0:3])), jnp.asarray(truth.q_nb[0]))
    return nav_state(truth.t[0], np.asarray(q), truth.v_n[0] + dx[3:6], truth.p_n[0] + dx[6:9])


def attitude_error(q_nb, q_true) -> np.ndarray:
    """Rotation vector ``phi`` (..., 3) rad, in n, of ``R_true = exp([phi x]) R_est``: the
    filter's attitude error (its third component: yaw, about the vertical)."""
    R_true = np.asarray(quat_to_rot(jnp.asarray(q_true)))
    R_est = np.asarray(quat_to_rot(jnp.asarray(q_nb)))
    return np.asarray(so3_log(jnp.asarray(R_true @ np.swapaxes(R_est, -1, -2))))


def yaw_nees(q_nb, P_imu, q_true) -> np.ndarray:
    """NEES (1 dof) of the yaw error, any leading shape: ``q_nb`` (..., 4), ``P_imu``
    (..., 15, 15)."""
    return attitude_error(q_nb, q_true)[..., 2] ** 2 / np.asarray(P_imu)[..., 2, 2]


def nees(p_n, q_nb, P_imu, p_true, q_true):
    """Position and orientation NEES (3 dof each) of estimates against the truth; any leading
    shape: ``p_n`` (..., 3) m, ``q_nb`` (..., 4), ``P_imu`` (..., 15, 15)."""
    dp = np.asarray(p_n) - p_true
    phi = attitude_error(q_nb, q_true)
    P = np.asarray(P_imu)

    def quadratic(e, block):
        return np.einsum("...i,...ij,...j->...", e, np.linalg.inv(P[..., block, block]), e)

    return quadratic(dp, POS), quadratic(phi, ATT)


def chi2_bounds(dof, runs: int = 1) -> tuple[float, float]:
    """Two-sided 95 % interval of the average of ``runs`` independent chi-square(``dof``)
    values (Wilson-Hilferty)."""
    total = dof * runs
    return (float(chi2_quantile(total, -Z975)) / runs, float(chi2_quantile(total, Z975)) / runs)


def nis_per_dof(nis, dof) -> tuple[float, float, float]:
    """Summed NIS over summed degrees of freedom (arrays of per-frame sums, any shape) and its
    two-sided 95 % chi-square interval (1 expected)."""
    total = int(np.sum(dof))
    lo, hi = chi2_bounds(total)
    return float(np.sum(nis)) / total, lo / total, hi / total


class MonteCarlo(NamedTuple):
    """Consistency of R Monte-Carlo runs of T frames each."""

    position: np.ndarray  # (T,) position NEES averaged over the runs (3 expected)
    orientation: np.ndarray  # (T,) orientation NEES averaged over the runs (3 expected)
    nees_bounds: tuple[float, float]  # 95 % interval of one frame's average NEES
    nis_per_dof: float  # over all runs and frames (1 expected)
    nis_bounds: tuple[float, float]  # its 95 % interval


def monte_carlo(p_n, q_nb, P_imu, p_true, q_true, nis, dof) -> MonteCarlo:
    """Statistics of stacked runs: estimates ``p_n`` (R, T, 3) m, ``q_nb`` (R, T, 4),
    ``P_imu`` (R, T, 15, 15), the truth at the same frames, per-frame NIS and dof sums (R, T)."""
    position, orientation = nees(p_n, q_nb, P_imu, p_true, q_true)
    value, lo, hi = nis_per_dof(nis, dof)
    return MonteCarlo(position.mean(0), orientation.mean(0), chi2_bounds(3, position.shape[0]),
                      value, (lo, hi))


class SimulatedBatch(NamedTuple):
    """R simulated runs of one trajectory, prepared and stacked for `replay_batch`."""

    sims: list  # R `Simulation`s
    padded: PaddedSequence  # (R, T, ...)
    nav0: object  # `NavState`, leaves (R, ...): perturbed starts


def simulated_runs(config: Config, runs: int, duration_s: float, seed: int = 0,
                   still_s: float = 0.0, max_features: int = 40):
    """``runs`` figure-eight flights of ``duration_s`` (s) with independent IMU, pixel noise,
    biases and maps (seeds ``seed`` on), and their starts perturbed from the initial covariance
    (one generator seeded ``seed``, drawn in run order): two lists. ``still_s`` > 0: each
    starts at rest for that long (`trajectory.still_start`, on the vertical through the
    origin, so the velocity and position priors hold no yaw information); ``max_features``
    tracked per frame."""
    span = max(duration_s, 20.0)
    traj = (trajectory.still_start(span, R_bc=config.camera.R_bc, still_s=still_s) if still_s > 0
            else trajectory.figure_eight(span, R_bc=config.camera.R_bc))
    rng = np.random.default_rng(seed)
    sims = [simulate(traj, config, seed=seed + r, duration_s=duration_s, prior_biases=True,
                     max_features=max_features) for r in range(runs)]
    return sims, [perturbed_start(sim, config.noise, rng) for sim in sims]


def batch_of(sims: list, starts: list, config: Config) -> SimulatedBatch:
    """Simulated runs and their starts prepared and stacked for `replay_batch`."""
    padded = stack_sequences([prepare(track_sequence(sim), config, nav)
                              for sim, nav in zip(sims, starts)])
    return SimulatedBatch(sims, padded, stack(starts))


def simulated_batch(config: Config, runs: int, duration_s: float, seed: int = 0,
                    still_s: float = 0.0, max_features: int = 40) -> SimulatedBatch:
    """The `simulated_runs` as one `SimulatedBatch`."""
    return batch_of(*simulated_runs(config, runs, duration_s, seed, still_s, max_features),
                    config)


def statistics_inputs(batch: SimulatedBatch, out: ReplayResult) -> tuple:
    """The arguments of `monte_carlo` (numpy, leading axis the runs) for a `replay_batch`
    result against the simulators' truth; the NIS over every triangulated feature, the gated
    ones too (the gate alone would bias it low)."""
    k = [np.searchsorted(sim.truth.t, np.asarray(t)) for sim, t in zip(batch.sims,
                                                                        batch.padded.t)]
    p_true = np.stack([sim.truth.p_n[i] for sim, i in zip(batch.sims, k)])
    q_true = np.stack([sim.truth.q_nb[i] for sim, i in zip(batch.sims, k)])
    return (np.asarray(out.p_n), np.asarray(out.q_nb), np.asarray(out.P_imu), p_true, q_true,
            np.asarray(out.reports.nis_all), np.asarray(out.reports.dof_all))


def batch_statistics(batch: SimulatedBatch, out: ReplayResult) -> MonteCarlo:
    """`monte_carlo` statistics of a `replay_batch` result (`statistics_inputs`)."""
    return monte_carlo(*statistics_inputs(batch, out))


def batch_yaw_nees(batch: SimulatedBatch, out: ReplayResult) -> np.ndarray:
    """Yaw NEES (R, T) (1 dof) of a `replay_batch` result against the simulators' truth."""
    _, q_nb, P_imu, _, q_true, _, _ = statistics_inputs(batch, out)
    return yaw_nees(q_nb, P_imu, q_true)


def replayed_runs(sims: list, starts: list, config: Config, noise=None) -> tuple:
    """`statistics_inputs` of runs replayed as one `replay_batch` with the filter noise
    ``noise`` (default: the true one, ``config.noise``): what one process of a Monte-Carlo
    split over processes computes (`msckf_jax.pipeline.sweep.monte_carlo_on_dask`)."""
    batch = batch_of(sims, starts, config)
    out = replay_batch(config.noise if noise is None else noise, batch.padded, batch.nav0,
                       config)
    return statistics_inputs(batch, out)


def batch_monte_carlo(config: Config, runs: int, duration_s: float, seed: int = 0,
                      noise=None) -> MonteCarlo:
    """Consistency of ``runs`` simulated flights replayed as one `replay_batch` with the
    filter noise ``noise`` (default: the true one, ``config.noise``)."""
    return monte_carlo(*replayed_runs(*simulated_runs(config, runs, duration_s, seed), config,
                                      noise))
