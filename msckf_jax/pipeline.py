"""Host loop of the backend over a pre-tracked sequence, frame by frame."""

import time
from typing import NamedTuple

import jax
import numpy as np

from msckf_jax import ins
from msckf_jax.config import Config
from msckf_jax.datasets.tracks import TrackSequence
from msckf_jax.filter import FrameReport, make_filter
from msckf_jax.state import NavState
from msckf_jax.track_table import TrackPlanner


class FilterDivergence(RuntimeError):
    """The filter produced a non-finite or runaway state."""


class RunResult(NamedTuple):
    """Per-frame output of a run."""

    t: np.ndarray  # (Nf,) s
    p_n: np.ndarray  # (Nf, 3) m
    q_nb: np.ndarray  # (Nf, 4)
    v_n: np.ndarray  # (Nf, 3)
    P_imu: np.ndarray  # (Nf, 15, 15) covariance of the IMU error state
    reports: FrameReport  # stacked per frame
    dropped: int  # due features not used (too short or over capacity)
    wall_s: float  # s, wall time of the loop


def frames_by_index(tracks: TrackSequence):
    """(ids, xy) of each frame."""
    order = np.argsort(tracks.obs_frame, kind="stable")
    bounds = np.searchsorted(tracks.obs_frame[order], np.arange(len(tracks.frame_t) + 1))
    return [(tracks.obs_id[order[a:b]], tracks.obs_xy[order[a:b]])
            for a, b in zip(bounds[:-1], bounds[1:])]


def run_tracks(tracks: TrackSequence, config: Config, nav0: NavState, noise=None,
               progress=None) -> RunResult:
    """Run the filter from ``nav0`` over the frames at or after ``nav0.t``.

    ``progress``: an optional callable invoked once per frame (e.g. a tqdm ``update``).
    """
    noise = config.noise if noise is None else noise
    fcfg = config.filter
    filt = make_filter(config)
    state = filt.init(nav0, noise)
    fu, fv = config.camera.intrinsics[:2]
    planner = TrackPlanner(fcfg.max_features, fcfg.max_clones, fcfg.max_update_features,
                           0.5 * (fu + fv), fcfg.zupt_max_disparity_px)
    frames = frames_by_index(tracks)
    first = int(np.searchsorted(tracks.frame_t, float(nav0.t) - 1e-9))
    out_t, out_p, out_q, out_v, out_s, reports = [], [], [], [], [], []
    dropped = 0
    t_now = float(nav0.t)
    start = time.perf_counter()
    for k in range(first, len(frames)):
        t_frame = float(tracks.frame_t[k])
        lo = max(int(np.searchsorted(tracks.imu_t, t_now)) - 1, 0)
        hi = int(np.searchsorted(tracks.imu_t, t_frame)) + 1
        for chunk in ins.imu_chunks(tracks.imu_t[lo:hi], tracks.gyro_b[lo:hi],
                                    tracks.accel_b[lo:hi], t_now, t_frame,
                                    fcfg.max_imu_per_frame):
            state = filt.propagate(state, chunk, noise)
        t_now = t_frame
        plan, stats = planner.plan(*frames[k])
        dropped += stats.dropped
        state, report = filt.on_frame(state, plan, noise)
        nav, P_imu, report = jax.device_get((state.nav, state.P[:15, :15], report))
        if not (np.all(np.isfinite(nav.p_n)) and np.all(np.isfinite(nav.q_nb))):
            raise FilterDivergence(f"non-finite state at frame {k} (t = {t_frame:.3f} s)")
        out_t.append(t_frame)
        out_p.append(nav.p_n)
        out_q.append(nav.q_nb)
        out_v.append(nav.v_n)
        out_s.append(P_imu)
        reports.append(report)
        if progress is not None:
            progress()
    wall = time.perf_counter() - start
    stacked = FrameReport(*(np.asarray(x) for x in zip(*reports)))
    return RunResult(np.asarray(out_t), np.asarray(out_p), np.asarray(out_q), np.asarray(out_v),
                     np.asarray(out_s), stacked, dropped, wall)
