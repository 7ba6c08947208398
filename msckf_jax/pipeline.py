"""Host loop of the filter over a sequence of frames: propagate, observe, update; divergence
detection and reset."""

import sys
import time
from typing import NamedTuple

import jax
import numpy as np

from msckf_jax import ins
from msckf_jax.config import Config
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.datasets.tracks import TrackSequence
from msckf_jax.filter import FrameReport, make_filter
from msckf_jax.state import POS, NavState
from msckf_jax.track_table import TrackPlanner


class RunResult(NamedTuple):
    """Per-frame output of a run."""

    t: np.ndarray  # (Nf,) s
    p_n: np.ndarray  # (Nf, 3) m
    q_nb: np.ndarray  # (Nf, 4)
    v_n: np.ndarray  # (Nf, 3)
    P_imu: np.ndarray  # (Nf, 15, 15) covariance of the IMU error state
    reports: FrameReport  # stacked per frame
    dropped: int  # due features not used (too short or over capacity)
    resets: int  # times the filter diverged and was reset
    wall_s: float  # s, wall time of the loop


def frames_by_index(tracks: TrackSequence):
    """(ids, xy) of each frame."""
    order = np.argsort(tracks.obs_frame, kind="stable")
    bounds = np.searchsorted(tracks.obs_frame[order], np.arange(len(tracks.frame_t) + 1))
    return [(tracks.obs_id[order[a:b]], tracks.obs_xy[order[a:b]])
            for a, b in zip(bounds[:-1], bounds[1:])]


def run_tracks(tracks: TrackSequence, config: Config, nav0: NavState, noise=None,
               progress=None) -> RunResult:
    """Run the filter from ``nav0`` over the pre-tracked frames at or after ``nav0.t``."""
    frames = frames_by_index(tracks)
    imu = ImuSamples(tracks.imu_t, tracks.gyro_b, tracks.accel_b)
    return run_frames(tracks.frame_t, imu, lambda k, state: frames[k], config, nav0, noise,
                      progress)


def divergence(nav: NavState, P_imu, gated_streak: int, fcfg) -> str | None:
    """Why the filter has diverged, or None: a non-finite state, a position std over
    ``divergence_max_sigma``, or ``divergence_gated_frames`` frames in a row that gated every
    triangulated feature."""
    if not all(np.all(np.isfinite(x)) for x in (*nav, P_imu)):
        return "non-finite state"
    sigma = float(np.sqrt(np.max(np.diag(P_imu)[POS])))
    if sigma > fcfg.divergence_max_sigma:
        return f"position std {sigma:.1f} m over filter.divergence_max_sigma"
    if gated_streak >= fcfg.divergence_gated_frames:
        return f"{gated_streak} frames in a row rejected every feature"
    return None


def run_frames(frame_t, imu: ImuSamples, observe, config: Config, nav0: NavState, noise=None,
               progress=None, warn=None) -> RunResult:
    """The filter from ``nav0`` over the frames at ``frame_t`` (s) at or after ``nav0.t``.

    ``observe(k, state) -> (ids, xy)``: the features of frame ``k``, given the filter state
    propagated to its time. ``progress(t, nav)`` is called once per frame with its estimate;
    ``warn(message)`` when the
    filter diverges and is reset (re-initialized at its last finite estimate with the initial
    covariance and an empty window).
    """
    noise = config.noise if noise is None else noise
    fcfg = config.filter
    filt = make_filter(config)
    fu, fv = config.camera.intrinsics[:2]

    def planner():
        return TrackPlanner(fcfg.max_features, fcfg.max_clones, fcfg.max_update_features,
                            0.5 * (fu + fv), fcfg.zupt_max_disparity_px)

    state, plans = filt.init(nav0, noise), planner()
    first = int(np.searchsorted(frame_t, float(nav0.t) - 1e-9))
    out_t, out_p, out_q, out_v, out_s, reports = [], [], [], [], [], []
    dropped, resets, gated_streak, good_nav = 0, 0, 0, jax.device_get(nav0)
    t_now = float(nav0.t)
    start = time.perf_counter()
    for k in range(first, len(frame_t)):
        t_frame = float(frame_t[k])
        lo = max(int(np.searchsorted(imu.t, t_now)) - 1, 0)
        hi = int(np.searchsorted(imu.t, t_frame)) + 1
        for chunk in ins.imu_chunks(imu.t[lo:hi], imu.gyro_b[lo:hi], imu.accel_b[lo:hi],
                                    t_now, t_frame, fcfg.max_imu_per_frame):
            state = filt.propagate(state, chunk, noise)
        t_now = t_frame
        plan, stats = plans.plan(*observe(k, state))
        dropped += stats.dropped
        state, report = filt.on_frame(state, plan, noise)
        nav, P_imu, report = jax.device_get((state.nav, state.P[:15, :15], report))
        gated_streak = 0 if report.used > 0 else gated_streak + int(report.gated > 0)
        reason = divergence(nav, P_imu, gated_streak, fcfg)
        if reason is not None:
            resets += 1
            good_nav = good_nav if reason == "non-finite state" else nav
            (warn or _stderr)(f"filter diverged at frame {k} (t = {t_frame:.3f} s): {reason}; "
                              "reset")
            state, plans, gated_streak = filt.init(good_nav, noise), planner(), 0
            nav, P_imu = jax.device_get((state.nav, state.P[:15, :15]))
        good_nav = nav
        out_t.append(t_frame)
        out_p.append(nav.p_n)
        out_q.append(nav.q_nb)
        out_v.append(nav.v_n)
        out_s.append(P_imu)
        reports.append(report)
        if progress is not None:
            progress(t_frame, nav)
    wall = time.perf_counter() - start
    stacked = FrameReport(*(np.asarray(x) for x in zip(*reports)))
    return RunResult(np.asarray(out_t), np.asarray(out_p), np.asarray(out_q), np.asarray(out_v),
                     np.asarray(out_s), stacked, dropped, resets, wall)


def _stderr(message: str) -> None:
    print(f"msckf-jax: warning: {message}", file=sys.stderr)
