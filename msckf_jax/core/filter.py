"""The filter as pure functions: ``init``, ``propagate``, ``on_frame`` (optax-style factory)."""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from msckf_jax.config import Config
from msckf_jax.core import ins, slam
from msckf_jax.core.augment import augment
from msckf_jax.core.state import FilterState, FramePlan, FrameReport, NavState, initial_state
from msckf_jax.core.triangulate import OK
from msckf_jax.core.update import msckf_update, try_zero_velocity
from msckf_jax.core.window import clear_rows, marginalize, record_observations


class Filter(NamedTuple):
    """``init(nav, noise) -> state``; ``propagate(state, chunk, noise)``;
    ``on_frame(state, plan, noise) -> (state, report)``."""

    init: callable
    propagate: callable
    on_frame: callable


def make_filter(config: Config) -> Filter:
    """The jit-compiled filter for the static settings of ``config`` (noise stays an argument).

    Cached: configurations that differ only in their noise share one set of compiled functions.
    """
    return _make_filter(config.camera, config.imu.gravity, config.filter)


@functools.lru_cache(maxsize=8)
def _make_filter(camera, gravity: float, fcfg) -> Filter:
    R_bc, p_bc = camera.R_bc, camera.p_bc  # numpy: constants even when first built in a trace
    fu, fv = camera.intrinsics[:2]
    focal = 0.5 * (fu + fv)

    L = fcfg.max_slam_features

    def init(nav: NavState, noise) -> FilterState:
        return initial_state(nav, noise, fcfg.max_clones, fcfg.max_features, L)

    def propagate(state, chunk, noise):
        return ins.propagate(state, chunk, noise, gravity, fcfg.fej)

    def on_frame(state: FilterState, plan: FramePlan, noise):
        sigma2 = (noise.pixel_noise / focal) ** 2
        if L > 0:
            state = slam.drop(state, plan.landmark_drop)
        state, still = jax.lax.cond(  # the filter's tests only where the host saw a still frame
            plan.still,
            lambda s: try_zero_velocity(s, plan.gyro_mean_b, plan.accel_mean_b, plan.window_s,
                                        noise, gravity, fcfg.zupt_noise_multiplier),
            lambda s: (s, jnp.bool_(False)), state)
        if plan.update_rows.shape[0] > 0:
            state, rep, points = msckf_update(state, plan.update_rows, plan.update_valid, noise,
                                              fcfg, focal)
            if L > 0:
                state = slam.initialize(state, points, plan.promote, plan.promote_slot,
                                        fcfg.fej)
            tried = plan.update_valid
            triangulated = tried & (rep.status == OK)
            report = FrameReport(
                used=jnp.sum(rep.accepted),
                gated=jnp.sum(triangulated & ~rep.accepted),
                failed=jnp.sum(tried & (rep.status != OK)),
                nis=jnp.sum(jnp.where(rep.accepted, rep.nis, 0.0)),
                dof=jnp.sum(jnp.where(rep.accepted, rep.dof, 0)),
                nis_all=jnp.sum(jnp.where(triangulated, rep.nis, 0.0)),
                dof_all=jnp.sum(jnp.where(triangulated, rep.dof, 0)),
                still=still,
                logdet=jnp.sum(jnp.where(rep.accepted, rep.logdet, 0.0)),
                slam_used=jnp.zeros((), int), slam_nis=jnp.zeros(()),
                landmarks=jnp.zeros((), int),
            )
        else:
            zero = jnp.zeros((), int)  # the dtype of the sums above
            report = FrameReport(zero, zero, zero, jnp.zeros(()), zero, jnp.zeros(()), zero,
                                 still, jnp.zeros(()), zero, jnp.zeros(()), zero)
        state = clear_rows(state, plan.clear)
        state = jax.lax.cond(state.clones.valid[plan.slot], lambda s: marginalize(
            slam.reanchor(s, plan.slot, fcfg.fej) if L > 0 else s, plan.slot), lambda s: s,
            state)
        state = augment(state, plan.slot, plan.frame, R_bc, p_bc, fcfg.fej)
        state = record_observations(state, plan.slot, plan.xy, plan.seen)
        if L > 0:
            state, used, nis = slam.update(state, plan.slot, plan.landmark_xy,
                                           plan.landmark_seen, sigma2, fcfg.fej)
            report = report._replace(slam_used=jnp.sum(used), slam_nis=jnp.sum(nis),
                                     landmarks=jnp.sum(state.landmarks.valid))
        return state, report

    return Filter(init, jax.jit(propagate), jax.jit(on_frame))

