import jax.numpy as jnp
import numpy as np

from msckf_jax.core.state import CLONE_DIM, clone_index
from msckf_jax.core.window import marginalize
from tests.helpers import window_state


def test_marginalize_zeroes_the_slot_and_keeps_the_rest(config):
    state = window_state(config, np.random.default_rng(3), 5, L=2, F=4)
    state = state._replace(tracks=state.tracks._replace(obs=jnp.ones_like(state.tracks.obs)))
    out = marginalize(state, jnp.int32(2))
    rows = np.arange(clone_index(2), clone_index(2) + CLONE_DIM)
    P0, P1 = np.asarray(state.P), np.asarray(out.P)
    assert np.abs(P0[rows, :clone_index(5)]).min() > 0  # the slot held a covariance
    assert not np.any(P1[rows]) and not np.any(P1[:, rows])
    rest = np.setdiff1d(np.arange(P0.shape[0]), rows)
    assert np.array_equal(P1[np.ix_(rest, rest)], P0[np.ix_(rest, rest)])
    assert np.array_equal(np.asarray(out.clones.valid), [True, True, False, True, True])
    assert int(out.clones.frame[2]) == -1
    obs = np.asarray(out.tracks.obs)
    assert not obs[:, 2].any() and obs[:, [0, 1, 3, 4]].all()
