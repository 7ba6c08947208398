"""Window management on device: marginalizing a clone slot, editing the track table."""

import jax.numpy as jnp
from jax import lax

from msckf_jax.core.state import CLONE_DIM, FilterState, clone_index, with_rows


def marginalize(state: FilterState, slot) -> FilterState:
    """Drop clone ``slot``: zero its covariance rows and columns, mark it empty."""
    P = with_rows(state.P, clone_index(slot), jnp.zeros((CLONE_DIM, state.P.shape[0]),
                                                       state.P.dtype))
    c = state.clones
    clones = c._replace(valid=c.valid.at[slot].set(False), frame=c.frame.at[slot].set(-1))
    tracks = state.tracks._replace(obs=state.tracks.obs.at[:, slot].set(False))
    return state._replace(P=P, clones=clones, tracks=tracks)


def clear_rows(state: FilterState, rows_mask) -> FilterState:
    """Forget every observation of the table rows where ``rows_mask`` (F,) is True."""
    tab = state.tracks
    return state._replace(tracks=tab._replace(obs=tab.obs & ~rows_mask[:, None]))


def record_observations(state: FilterState, slot, xy, seen) -> FilterState:
    """Write this frame's observations ``xy`` (F, 2), ``seen`` (F,) into column ``slot``."""
    tab = state.tracks
    return state._replace(tracks=tab._replace(
        xy=lax.dynamic_update_index_in_dim(tab.xy, jnp.where(seen[:, None], xy, 0.0), slot, 1),
        obs=tab.obs.at[:, slot].set(seen),
    ))
