"""Filter consistency on simulated runs: NEES of position and orientation."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from msckf_jax.config import Config
from msckf_jax.geometry import quat_from_rotvec, quat_mul, quat_to_rot, so3_log
from msckf_jax.pipeline import run_tracks
from msckf_jax.sim.sequence import Simulation, track_sequence
from msckf_jax.state import ATT, POS, initial_covariance, nav_state


class Nees(NamedTuple):
    """Per-frame NEES of one run (3 degrees of freedom each)."""

    t: np.ndarray  # (Nf,) s
    position: np.ndarray  # (Nf,)
    orientation: np.ndarray  # (Nf,)


def perturbed_start(sim: Simulation, noise, rng):
    """Initial estimate: the true first state with an error drawn from the initial covariance
    (biases start at zero: the simulator draws the true ones from the same prior)."""
    truth = sim.truth
    sig = np.sqrt(np.diag(np.asarray(initial_covariance(noise, 0))))
    dx = rng.normal(size=15) * sig
    q = quat_mul(quat_from_rotvec(jnp.asarray(-dx[0:3])), jnp.asarray(truth.q_nb[0]))
    return nav_state(truth.t[0], np.asarray(q), truth.v_n[0] + dx[3:6], truth.p_n[0] + dx[6:9])


def run_nees(sim: Simulation, config: Config, rng) -> Nees:
    """Run the filter on ``sim`` from a perturbed start; NEES against the simulator's truth."""
    result = run_tracks(track_sequence(sim), config, perturbed_start(sim, config.noise, rng))
    truth = sim.truth
    k = np.searchsorted(truth.t, result.t)
    dp = result.p_n - truth.p_n[k]
    R_true = np.asarray(quat_to_rot(jnp.asarray(truth.q_nb[k])))
    R_est = np.asarray(quat_to_rot(jnp.asarray(result.q_nb)))
    phi = np.asarray(so3_log(jnp.asarray(R_true @ np.swapaxes(R_est, 1, 2))))
    P = result.P_imu

    def nees(e, block):
        return np.einsum("ki,kij,kj->k", e, np.linalg.inv(P[:, block, block]), e)

    return Nees(result.t - result.t[0], nees(dp, POS), nees(phi, ATT))
