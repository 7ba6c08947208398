"""The filter as pure functions: ``init``, ``propagate``, ``on_frame`` (optax-style factory)."""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.config import Config
from msckf_jax.core import ins, slam
from msckf_jax.core.augment import augment, held_first_estimates
from msckf_jax.core.state import (
    Calibration,
    FilterState,
    FramePlan,
    FrameReport,
    NavState,
    calibration,
    empty_report,
    initial_state,
)
from msckf_jax.core.triangulate import OK
from msckf_jax.core.update import msckf_update, try_zero_velocity
from msckf_jax.core.window import clear_rows, marginalize, record_observations


class Filter(NamedTuple):
    """``init(nav, noise, calib=None, omega_b=None) -> state`` (``calib``: a `Calibration` to
    start from, default the configured one; ``omega_b``: the gyro's rate at ``nav.t``, rad/s,
    which moves the first clone over the clock offset, default 0);
    ``propagate(state, chunk, noise)``;
    ``on_frame(state, plan, noise) -> (state, report)``;
    ``frame(state, chunk, plan, noise) -> (state, report)``: ``propagate`` then ``on_frame``,
    a frame in one program (the compiled replay's step, and the online filter's with what
    the host reads back); all four jitted.

    ``on_frame`` drops lost landmarks and tries the zero-velocity update (``before``), runs
    the MSCKF update of the plan's rows and initializes the landmarks they promote
    (``update``), then clears the used rows, re-anchors and marginalizes the leaving clone,
    clones this frame and updates the landmarks it sees (``after``)."""

    init: callable
    propagate: callable
    on_frame: callable
    frame: callable


def make_filter(config: Config) -> Filter:
    """The jit-compiled filter for the static settings of ``config`` (noise stays an argument).

    Cached: configurations that differ only in their noise share one set of compiled functions.
    """
    return _make_filter(config.camera, config.imu, config.calibration, config.filter)


@functools.lru_cache(maxsize=8)
def _make_filter(camera, imu, ccfg, fcfg) -> Filter:
    gravity = imu.gravity
    gap_psd = ins.gap_noise_psd(imu.gap_gyro_density, imu.gap_accel_density)
    fu, fv = camera.intrinsics[:2]
    focal = 0.5 * (fu + fv)
    L = fcfg.max_slam_features
    calib_sigma = ccfg.prior_sigma()
    offset0 = ccfg.time_offset_s
    hold_sigma = ccfg.fej_hold_sigma()

    def init(nav: NavState, noise, calib: Calibration | None = None,
             omega_b=None) -> FilterState:
        calib = calibration(camera.R_bc, camera.p_bc, offset0) if calib is None else calib
        return initial_state(nav, noise, fcfg.max_clones, fcfg.max_features, L, calib,
                             calib_sigma, omega_b)

    def propagate(state, chunk, noise):
        return ins.propagate(state, chunk, noise, gravity, fcfg.fej, gap_psd)

    def before(state: FilterState, plan: FramePlan, noise):
        if fcfg.fej and np.isfinite(hold_sigma).any():
            state = held_first_estimates(state, hold_sigma)
        if L > 0:
            state = slam.drop(state, plan.landmark_drop)
        return jax.lax.cond(  # the filter's tests only where the host saw a still frame
            plan.still,
            lambda s: try_zero_velocity(s, plan.gyro_mean_b, plan.accel_mean_b, plan.window_s,
                                        noise, gravity, fcfg.zupt_noise_multiplier, fcfg.gate),
            lambda s: (s, jnp.bool_(False), jnp.zeros(())), state)

    def fuse(state: FilterState, plan: FramePlan, noise):
        state, rep, points = msckf_update(state, plan.update_rows, plan.update_valid, noise,
                                          fcfg, focal)
        if L > 0:
            state = slam.initialize(state, points, plan.promote, plan.promote_slot, fcfg.fej)
        tried = plan.update_valid
        triangulated = tried & (rep.status == OK)
        return state, empty_report()._replace(
            used=jnp.sum(rep.accepted),
            gated=jnp.sum(triangulated & ~rep.accepted),
            failed=jnp.sum(tried & (rep.status != OK)),
            nis=jnp.sum(jnp.where(rep.accepted, rep.nis, 0.0)),
            dof=jnp.sum(jnp.where(rep.accepted, rep.dof, 0)),
            nis_all=jnp.sum(jnp.where(triangulated, rep.nis, 0.0)),
            dof_all=jnp.sum(jnp.where(triangulated, rep.dof, 0)),
            nll=jnp.sum(rep.nll),
        )

    def update(state: FilterState, plan: FramePlan, noise):
        if plan.update_rows.shape[0] == 0:
            return state, empty_report()
        return jax.lax.cond(jnp.any(plan.update_valid), lambda s: fuse(s, plan, noise),
                            lambda s: (s, empty_report()), state)  # no valid row: no update

    def after(state: FilterState, plan: FramePlan, noise, report: FrameReport):
        state = clear_rows(state, plan.clear)
        state = jax.lax.cond(state.clones.valid[plan.slot], lambda s: marginalize(
            slam.reanchor(s, plan.slot, fcfg.fej) if L > 0 else s, plan.slot), lambda s: s,
            state)
        state = augment(state, plan.slot, plan.frame, offset0, fcfg.fej)
        state = record_observations(state, plan.slot, plan.xy, plan.seen)
        if L > 0:
            sigma2 = (noise.pixel_noise / focal) ** 2
            state, used, nis = slam.update(
                state, plan.slot, plan.landmark_xy, plan.landmark_seen, sigma2, fcfg.fej,
                noise.tau_pixel if fcfg.correlated_tracks else None)
            report = report._replace(slam_used=jnp.sum(used), slam_nis=nis,
                                     landmarks=jnp.sum(state.landmarks.valid))
        return state, report

    def on_frame(state: FilterState, plan: FramePlan, noise):
        state, still, zupt_nll = before(state, plan, noise)
        state, report = update(state, plan, noise)
        return after(state, plan, noise, report._replace(still=still,
                                                         nll=report.nll + zupt_nll))

    def frame(state: FilterState, chunk, plan: FramePlan, noise):
        return on_frame(propagate(state, chunk, noise), plan, noise)

    return Filter(jax.jit(init), jax.jit(propagate), jax.jit(on_frame), jax.jit(frame))
