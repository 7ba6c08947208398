"""Host-side planning of each frame: its IMU chunks, and the track table (feature ids to fixed
rows) with the frame's update plan.

The plan depends only on the tracks and the IMU, never on the filter state, so a whole
sequence can be planned ahead (for `lax.scan` replay) or frame by frame (online). Window slots
are a ring: each cloned frame takes the next slot; when that slot still holds a clone (the
window is full), the oldest clone is marginalized first (oldest-first rule), and every feature
seen in it is used in this frame's update, together with the features whose track ended. A
used row is cleared; a track that goes on starts afresh in the same row, so each observation is
used once.

With landmarks (``filter.max_slam_features`` > 0), a track that outlives the window (seen in
the clone about to be marginalized, still tracked, with at least half a window of
observations) is promoted to a free landmark slot instead of starting afresh: its update row
initializes the landmark (delayed initialization), its table row is freed, and from then on its
observations go to its landmark slot until the track ends, which frees the slot. Slots are
planned here, so a landmark whose initialization the filter rejects leaves its slot empty on
the device until its track ends.

A frame that looks still (median image motion at most ``zupt_max_disparity_px`` and the mean
specific force over the last ``zupt_window_s`` within the zero-motion tolerance of gravity's
magnitude) replaces the newest clone instead of taking a new slot, so a still camera does not
fill the window with identical clones; the filter then tests the zero-motion hypothesis against
its own state before it applies a zero-velocity update (`msckf_jax.core.update`).
"""

import math
from typing import NamedTuple

import numpy as np

from msckf_jax.config import Config
from msckf_jax.core.state import FramePlan, ImuChunk
from msckf_jax.core.update import Z975
from msckf_jax.datasets.sequence import ImuSamples, interp_rows, spacing_around
from msckf_jax.datasets.tracks import TrackSequence


class PlanStats(NamedTuple):
    """Host-side bookkeeping of one frame."""

    candidates: int  # rows due for an update
    too_short: int  # due rows not used: fewer than ``min_observations`` observations
    over_capacity: int  # due rows dropped: more than ``max_update`` usable in this frame, and
    #                     the track lost (a tracked one keeps its row for a later update)
    overflow: int  # new tracks not admitted because the table was full
    disparity_px: float  # median image motion of the features seen in the last frame too
    promoted: int  # tracks promoted to landmarks


class ImuWindow(NamedTuple):
    """Mean IMU measurements over the zero-motion window before a frame."""

    gyro_mean_b: np.ndarray  # (3,) rad/s
    accel_mean_b: np.ndarray  # (3,) m/s^2
    window_s: float  # s, the span the means stand for (samples x their spacing; 0: none)


class StillTest(NamedTuple):
    """The host's part of the zero-velocity detector (the filter tests the rest)."""

    disparity_px: float  # px, largest median image motion of a still frame
    gravity: float  # m/s^2
    accel_sigma: float  # m/s^2/sqrt(Hz), accel noise density times the zero-motion multiplier
    accel_bias_sigma: float = 0.0  # m/s^2, prior std of the accelerometer bias (per axis)

    def accel_still(self, window: ImuWindow) -> bool:
        """The mean specific force's magnitude is gravity's, within the 95 % bound of the
        inflated white noise averaged over the window and the bias prior (the host does not
        know the filter's bias estimate; a bias along gravity shifts the magnitude)."""
        if window.window_s <= 0:
            return False
        tolerance = Z975 * math.sqrt(self.accel_sigma**2 / window.window_s
                                     + self.accel_bias_sigma**2)
        return abs(float(np.linalg.norm(window.accel_mean_b)) - self.gravity) < tolerance


class TrackPlanner:
    """Assigns feature ids to table rows and plans each frame's update."""

    def __init__(self, max_features: int, max_clones: int, max_update: int, focal_px: float,
                 still: StillTest, min_observations: int = 3, max_landmarks: int = 0):
        self.F, self.N, self.K, self.L = max_features, max_clones, max_update, max_landmarks
        self.focal_px, self.still = focal_px, still
        self.min_obs = min_observations
        self.row_of_id: dict[int, int] = {}
        self.free = list(range(max_features - 1, -1, -1))
        self.landmark_of_id: dict[int, int] = {}
        self.landmark_free = list(range(max_landmarks - 1, -1, -1))
        self.obs = np.zeros((max_features, max_clones), dtype=bool)
        self.last_ids, self.last_xy = np.zeros(0, dtype=int), np.zeros((0, 2))  # last frame
        self.slot_used = np.zeros(max_clones, dtype=bool)
        self.frame = 0  # frames planned
        self.cloned = 0  # frames that took a new slot
        self.newest: int | None = None  # slot of the newest clone

    def plan(self, ids, xy, window: ImuWindow) -> tuple[FramePlan, PlanStats]:
        """Plan the next frame, whose features are ``ids`` (n,) at ``xy`` (n, 2), with the IMU
        means before it."""
        id_array = np.asarray(ids, dtype=int).reshape(-1)
        ids = id_array.tolist()
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        _, now, before = np.intersect1d(id_array, self.last_ids, assume_unique=True,
                                        return_indices=True)
        moved = np.linalg.norm(xy[now] - self.last_xy[before], axis=1) * self.focal_px
        disparity = float(np.median(moved)) if len(moved) >= 5 else np.inf
        still = disparity < self.still.disparity_px and self.still.accel_still(window)
        replace = still and self.newest is not None
        slot = self.newest if replace else self.cloned % self.N
        current = set(ids)
        landmark_drop = np.zeros(self.L, dtype=bool)
        for i in [i for i in self.landmark_of_id if i not in current]:
            landmark_drop[self.landmark_of_id[i]] = True
            self.landmark_free.append(self.landmark_of_id.pop(i))
        held = self.obs.sum(axis=1)  # observations in the window, per row
        active = [r for r in self.row_of_id.values() if held[r]]
        lost = {r for i, r in self.row_of_id.items() if i not in current}
        due = set(lost)
        if self.slot_used[slot] and not replace:
            due |= {r for r in active if self.obs[r, slot]}
        # lost tracks first (they cannot wait), then the longest held
        due = sorted(due, key=lambda r: (r not in lost, -int(held[r]), r))
        usable = [r for r in due if held[r] >= self.min_obs]
        spill = usable[self.K:]  # over this frame's capacity
        usable = usable[: self.K]
        deferred = {r for r in spill if r not in lost}  # still tracked: kept for a later update
        # always K rows, one compiled shape (the update skips the blocks without a valid row)
        rows = np.zeros(self.K, dtype=np.int32)
        rows[: len(usable)] = usable
        valid = np.arange(self.K) < len(usable)
        promote, promote_slot = np.zeros(self.K, dtype=bool), np.zeros(self.K, dtype=np.int32)
        id_of_row = {r: i for i, r in self.row_of_id.items()}
        promoted = []
        for k, r in enumerate(usable):
            if (self.landmark_free and r not in lost
                    and held[r] >= max(self.min_obs, self.N // 2)):
                promote[k], promote_slot[k] = True, self.landmark_free.pop()
                self.landmark_of_id[id_of_row[r]] = int(promote_slot[k])
                promoted.append(id_of_row[r])
        clear = np.zeros(self.F, dtype=bool)
        clear[[r for r in due if r not in deferred]] = True
        # bookkeeping mirrors the device: clear, marginalize the slot, record this frame
        self.obs[clear] = False
        self.obs[:, slot] = False
        for i in [i for i in self.row_of_id if i not in current or i in promoted]:
            self.free.append(self.row_of_id.pop(i))
        seen = np.zeros(self.F, dtype=bool)
        frame_xy = np.zeros((self.F, 2))
        landmark_seen = np.zeros(self.L, dtype=bool)
        landmark_xy = np.zeros((self.L, 2))
        overflow = 0
        self.last_ids, self.last_xy = id_array, xy
        for i, p in zip(ids, xy):
            if i in self.landmark_of_id:
                landmark_seen[self.landmark_of_id[i]] = True
                landmark_xy[self.landmark_of_id[i]] = p
                continue
            r = self.row_of_id.get(i)
            if r is None:
                if not self.free:
                    overflow += 1
                    continue
                r = self.row_of_id[i] = self.free.pop()
            seen[r], frame_xy[r] = True, p
        self.obs[:, slot] = seen
        self.slot_used[slot] = True
        plan = FramePlan(
            slot=np.int32(slot), frame=np.int32(self.frame), xy=frame_xy, seen=seen,
            update_rows=rows, update_valid=valid, clear=clear, still=np.bool_(still),
            gyro_mean_b=np.asarray(window.gyro_mean_b, float),
            accel_mean_b=np.asarray(window.accel_mean_b, float),
            window_s=np.float64(window.window_s), promote=promote, promote_slot=promote_slot,
            landmark_xy=landmark_xy, landmark_seen=landmark_seen, landmark_drop=landmark_drop,
        )
        self.frame += 1
        self.cloned += 0 if replace else 1
        self.newest = slot
        return plan, PlanStats(len(due), len(due) - len(usable) - len(spill),
                               len(spill) - len(deferred), overflow, disparity, len(promoted))


def planner_for(config: Config) -> TrackPlanner:
    """A fresh `TrackPlanner` with the capacities and zero-velocity thresholds of ``config``."""
    fcfg = config.filter
    fu, fv = config.camera.intrinsics[:2]
    still = StillTest(fcfg.zupt_max_disparity_px, config.imu.gravity,
                      fcfg.zupt_noise_multiplier * config.noise.accel_noise_density,
                      config.noise.init_sigma_accel_bias)
    return TrackPlanner(fcfg.max_features, fcfg.max_clones, fcfg.max_update_features,
                        0.5 * (fu + fv), still, max_landmarks=fcfg.max_slam_features)


def imu_window(imu: ImuSamples, t: float, window_s: float) -> ImuWindow:
    """Mean gyro and accelerometer over the samples in ``(t - window_s, t]`` (s)."""
    lo = int(np.searchsorted(imu.t, t - window_s, side="right"))
    hi = int(np.searchsorted(imu.t, t, side="right"))
    n = hi - lo
    if n < 2:
        return ImuWindow(np.zeros(3), np.zeros(3), 0.0)
    span = float(imu.t[hi - 1] - imu.t[lo]) * n / (n - 1)
    return ImuWindow(imu.gyro_b[lo:hi].mean(axis=0), imu.accel_b[lo:hi].mean(axis=0), span)


def imu_frame_times(frame_t, config: Config) -> np.ndarray:
    """Frame times ``t_cam`` (s) on the IMU clock: ``t_cam + calibration.time_offset_s``."""
    return np.asarray(frame_t, dtype=np.float64) + config.calibration.time_offset_s


def frames_by_index(tracks: TrackSequence):
    """(ids, xy) of each frame."""
    order = np.argsort(tracks.obs_frame, kind="stable")
    bounds = np.searchsorted(tracks.obs_frame[order], np.arange(len(tracks.frame_t) + 1))
    return [(tracks.obs_id[order[a:b]], tracks.obs_xy[order[a:b]])
            for a, b in zip(bounds[:-1], bounds[1:])]


def imu_chunks(t_imu, gyro_b, accel_b, t0: float, t1: float, capacity: int,
               trim: bool = False, max_gap_s: float = np.inf,
               last_width: int | None = None) -> list[ImuChunk]:
    """Host side: the intervals from ``t0`` to ``t1`` (s) cut at the IMU sample times.

    Each interval carries the mean of the linearly interpolated measurements at its ends
    (trapezoid), and is marked ``unmeasured`` where its two samples are over ``max_gap_s``
    apart. Samples may have any spacing; ``t_imu`` must be increasing and cover
    ``[t0, t1]``. Returns chunks of at most ``capacity`` intervals, padded with ``dt = 0`` to
    ``capacity``; ``trim``: to the next power of two (at least 8, at most ``capacity``), so a
    frame propagates about the steps it has, with a few chunk widths. ``last_width``: the
    last chunk holds the last (at most) ``last_width`` intervals padded to exactly that width
    (the online filter's frame program, one width for every frame), the intervals before it
    are chunked as above (none: the last chunk is the only one).
    """
    t_imu = np.asarray(t_imu, dtype=np.float64)
    if t1 < t0:
        raise ValueError(f"imu_chunks: t1 = {t1} precedes t0 = {t0}")
    if t_imu.size == 0 or t0 < t_imu[0] - 1e-9 or t1 > t_imu[-1] + 1e-9:
        raise ValueError(f"imu_chunks: IMU samples do not cover [{t0:.6f}, {t1:.6f}] s")
    inner = t_imu[(t_imu > t0) & (t_imu < t1)]
    knots = np.concatenate([[t0], inner, [t1]])
    meas = np.concatenate([np.asarray(gyro_b, float), np.asarray(accel_b, float)], axis=1)
    at_knots = interp_rows(knots, t_imu, meas)
    dt = np.diff(knots)
    mean = 0.5 * (at_knots[1:] + at_knots[:-1])
    keep = dt > 0
    dt, mean = dt[keep], mean[keep]
    mids = 0.5 * (knots[1:] + knots[:-1])[keep]  # each interval between two samples
    gap = (spacing_around(t_imu, mids) > max_gap_s).astype(float)
    if last_width is None:
        parts = [slice(start, start + capacity) for start in range(0, max(len(dt), 1), capacity)]
    else:
        lead = max(len(dt) - last_width, 0)
        parts = [slice(start, min(start + capacity, lead)) for start in range(0, lead, capacity)]
        parts.append(slice(lead, len(dt)))
    chunks = []
    for k, part in enumerate(parts):
        n = len(dt[part])
        width = trimmed_width(n, capacity) if trim else capacity
        if last_width is not None and k == len(parts) - 1:
            width = last_width
        d, g = np.zeros(width), np.zeros(width)
        m = np.zeros((width, 6))
        d[:n], m[:n], g[:n] = dt[part], mean[part], gap[part]
        chunks.append(ImuChunk(d, m[:, :3], m[:, 3:], g))  # host arrays: moved at the call
    return chunks


def imu_gaps(imu: ImuSamples, max_gap_s: float) -> list[tuple[float, float]]:
    """``(t_start, t_end)`` (s) of each interval between two IMU samples over ``max_gap_s``."""
    k = np.flatnonzero(np.diff(imu.t) > max_gap_s)
    return [(float(imu.t[i]), float(imu.t[i + 1])) for i in k]


def gyro_at(imu: ImuSamples, t) -> np.ndarray:
    """The measured body rate (rad/s, linearly interpolated) at times ``t`` (s): (..., 3)."""
    return interp_rows(t, imu.t, imu.gyro_b)


def imu_around(imu: ImuSamples, t0: float, t1: float) -> ImuSamples:
    """The samples covering ``[t0, t1]`` (s): those inside and one either side."""
    span = slice(max(int(np.searchsorted(imu.t, t0)) - 1, 0), int(np.searchsorted(imu.t, t1)) + 1)
    return ImuSamples(imu.t[span], imu.gyro_b[span], imu.accel_b[span])


def frame_chunks(imu: ImuSamples, t0: float, t1: float, capacity: int, trim: bool = False,
                 max_gap_s: float = np.inf, last_width: int | None = None) -> list[ImuChunk]:
    """`imu_chunks` of the samples around ``[t0, t1]`` (s): the IMU from one frame to the next."""
    return imu_chunks(*imu_around(imu, t0, t1), t0, t1, capacity, trim, max_gap_s, last_width)


def frame_chunk_width(frame_t, imu: ImuSamples, capacity: int) -> int:
    """The width of the online filter's frame chunk (`imu_chunks`' ``last_width``): the
    trimmed width of a median frame interval's IMU intervals (its samples, and one more where
    it starts between two), so that nearly every frame propagates in its frame program."""
    frame_dt = float(np.median(np.diff(frame_t))) if len(frame_t) > 1 else 0.0
    imu_dt = float(np.median(np.diff(imu.t))) if len(imu.t) > 1 else np.inf
    n = int(np.ceil(frame_dt / imu_dt - 1e-6)) + 1 if imu_dt > 0 else capacity
    return trimmed_width(n, capacity)


def trimmed_width(n: int, capacity: int) -> int:
    """The chunk width for ``n`` intervals: the next power of two, at least 8, at most
    ``capacity``."""
    return min(capacity, max(8, 1 << max(n - 1, 0).bit_length()))
