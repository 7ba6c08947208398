"""The filter's starting state: from ground truth (`nav_state_at`), static initialization
(attitude and gyro drift from a still IMU interval, `static_initialize`), or in motion
(`msckf_jax.pipeline.dynamic_init`); `start_state` picks, ``auto`` static when the IMU is still
at the start and dynamic otherwise.

At rest the accelerometer measures ``f_b = R_nb^T [0, 0, g]``, so its mean gives roll and pitch
(yaw is unobservable and set to 0); the mean rate is the gyro drift. Stillness is judged on the
spread of 0.1 s means, so that rotor or engine vibration (high frequency, zero mean) on a
vehicle standing still does not count as motion; and, where the frames are at hand, on the
image (`camera_still`): a steady motion (no acceleration, a constant rate) passes the IMU's
test, and a start at rest from it loses the filter.
"""

from typing import NamedTuple

import jax
import numpy as np

from msckf_jax.config import Config
from msckf_jax.core.geometry import level_rotation, rot_to_quat
from msckf_jax.core.state import NavState, nav_state
from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.errors import InputError, NotInitializedError, NotStillError
from msckf_jax.pipeline.dynamic_init import DynamicInit, dynamic_initialize

STILLNESS_BLOCK_S = 0.1


@jax.jit  # one program, not one per operation
def _level_quaternion(accel_b):
    """``q_nb`` (4,) of the level attitude, zero yaw, under the mean specific force ``accel_b``."""
    return rot_to_quat(level_rotation(accel_b))


def static_initialize(imu_t, gyro_b, accel_b, t_end: float, init_config) -> NavState:
    """Nav state at ``t_end`` (s) from the still interval ``[t_end - duration_s, t_end]``.

    Raises `NotStillError` when the per-axis std of the 0.1 s means of gyro or accel exceeds
    the configured limits, or when the interval holds too few samples.
    """
    imu_t = np.asarray(imu_t, dtype=float)
    sel = (imu_t >= t_end - init_config.duration_s) & (imu_t <= t_end)
    if np.count_nonzero(sel) < 10:
        raise NotStillError(
            f"static initialization: only {np.count_nonzero(sel)} IMU samples in the "
            f"{init_config.duration_s} s before t = {t_end:.3f} s")
    gyro, accel = np.asarray(gyro_b)[sel], np.asarray(accel_b)[sel]
    block = np.floor((imu_t[sel] - imu_t[sel][0]) / STILLNESS_BLOCK_S).astype(int)
    counts = np.bincount(block)[:, None]
    means = [np.stack([np.bincount(block, x[:, j]) for j in range(3)], 1) / np.maximum(counts, 1)
             for x in (gyro, accel)]
    gyro_std, accel_std = (m[counts[:, 0] > 0].std(axis=0).max() for m in means)
    if gyro_std > init_config.max_gyro_std or accel_std > init_config.max_accel_std:
        raise NotStillError(
            f"static initialization: the IMU is not still in "
            f"[{t_end - init_config.duration_s:.3f}, {t_end:.3f}] s "
            f"(gyro std {gyro_std:.4f} rad/s, limit {init_config.max_gyro_std}; "
            f"accel std {accel_std:.4f} m/s^2, limit {init_config.max_accel_std})")
    q_nb = np.asarray(_level_quaternion(accel.mean(axis=0)))
    return nav_state(t_end, q_nb, np.zeros(3), np.zeros(3), gyro.mean(axis=0), np.zeros(3))


def nav_state_at(gt: GroundTruth, t: float, source="ground truth") -> NavState:
    """The ground-truth navigation state (with biases) within 50 ms of ``t`` (s)."""
    i = int(np.argmin(np.abs(gt.t - t)))
    if abs(gt.t[i] - t) > 0.05:
        raise InputError(f"{source}: no ground truth within 50 ms of t = {t:.3f} s")
    if not np.all(np.isfinite(gt.v_n[i])):
        raise InputError(f"{source}: a ground-truth start needs velocity and biases "
                         "(EuRoC csv), not TUM")
    return nav_state(gt.t[i], gt.q_nb[i], gt.v_n[i], gt.p_n[i], gt.bg_b[i], gt.ba_b[i])


class Start(NamedTuple):
    """The filter's starting state and how it was found."""

    nav: NavState
    method: str  # "gt", "static" or "dynamic"
    sigma: dict = {}  # noise.init_sigma_* name -> std the start needs at least (dynamic)
    time_offset_s: float | None = None  # s, the clock offset the start found (dynamic), else
    #   None: the configured one

    def noise(self, noise):
        """``noise`` with each initial sigma raised to what the start needs."""
        return noise._replace(**{k: max(getattr(noise, k), v) for k, v in self.sigma.items()})


def start_state(init: str, imu: ImuSamples, t_first: float, gt: GroundTruth | None,
                gt_source, config: Config, features=None, frame_t=None) -> Start:
    """The initial navigation state for ``init``: ``"gt"``, the ground truth at the first frame
    time ``t_first`` (s); ``"static"``, static initialization over the configured interval
    after it; ``"auto"``, static where the IMU is still there, else `dynamic_start` (which
    needs ``features(k) -> (ids, xy)`` of the frames at ``frame_t``, IMU clock)."""
    if init == "gt":
        if gt is None:
            raise InputError("--init gt needs ground truth (--gt, or one inside the dataset)")
        return Start(nav_state_at(gt, t_first, gt_source), "gt")
    if init not in ("static", "auto"):
        raise ValueError(f"start_state: unknown init {init!r}")
    scfg = config.static_init
    try:
        nav = static_initialize(imu.t, imu.gyro_b, imu.accel_b, t_first + scfg.duration_s,
                                scfg)
        if features is not None:
            camera_still(features, frame_t, t_first, t_first + scfg.duration_s,
                         float(np.mean(config.camera.intrinsics[:2])), scfg.max_disparity_px)
        return Start(nav, "static")
    except NotStillError as still_error:
        if init == "static" or features is None:
            raise
        try:
            found = dynamic_start(features, frame_t, t_first, imu, config)
            return Start(found.nav, "dynamic", found.sigma, found.time_offset_s)
        except NotInitializedError as err:
            raise NotInitializedError(f"--init auto: {still_error}; and {err}") from None


MIN_JUDGED_FEATURES = 10  # features over half a still interval or more that judge it


def camera_still(features, frame_t, t0: float, t1: float, focal_px: float,
                 max_disparity_px: float) -> None:
    """`NotStillError` when the camera moved over ``[t0, t1]`` (s, IMU clock) though the IMU
    may look still (a steady motion): the image moved more than ``max_disparity_px`` over the
    interval, that is its length times the median speed (px/s) of the features seen over half
    of it or more, each its least-squares rate of motion (so white pixel noise averages out and
    tracks need not live the whole interval). ``features(k) -> (ids, xy)`` (normalized) is
    asked for every frame of the interval, in order (a tracker sees each); fewer than
    `MIN_JUDGED_FEATURES` such features cannot tell, and do not refuse."""
    frame_t = np.asarray(frame_t, dtype=np.float64)
    k0 = int(np.searchsorted(frame_t, t0 - 1e-9))
    k1 = int(np.searchsorted(frame_t, t1 + 1e-9)) - 1
    span = frame_t[k1] - frame_t[k0] if k1 > k0 else 0.0
    if span <= 0.0:
        return
    seen = [features(k) for k in range(k0, k1 + 1)]
    ids = np.concatenate([np.asarray(i) for i, _ in seen])
    xy = focal_px * np.concatenate([np.asarray(x, np.float64).reshape(-1, 2) for _, x in seen])
    t = np.concatenate([np.full(len(i), frame_t[k0 + n] - frame_t[k0])
                        for n, (i, _) in enumerate(seen)])
    order = np.argsort(ids, kind="stable")  # each feature's observations in time order
    ids, xy, t = ids[order], xy[order], t[order]
    _, start, count = np.unique(ids, return_index=True, return_counts=True)
    long = (t[start + count - 1] - t[start]) >= 0.5 * span
    if np.count_nonzero(long) < MIN_JUDGED_FEATURES:
        return
    sums = np.add.reduceat(np.column_stack([t, t * t, xy, t[:, None] * xy]), start)[long]
    n = count[long][:, None]
    s_t, s_tt, s_x, s_tx = sums[:, :1], sums[:, 1:2], sums[:, 2:4], sums[:, 4:6]
    rate = (n * s_tx - s_t * s_x) / (n * s_tt - s_t ** 2)  # px/s, per axis
    moved = float(np.median(np.linalg.norm(rate, axis=1))) * span
    if moved > max_disparity_px:
        raise NotStillError(
            f"static initialization: the camera moved in [{frame_t[k0]:.3f}, "
            f"{frame_t[k1]:.3f}] s though the IMU may look still (the image moved {moved:.1f} "
            f"px, median; static_init.max_disparity_px = {max_disparity_px})")


def dynamic_start(features, frame_t, t_first: float, imu: ImuSamples,
                  config: Config) -> DynamicInit:
    """`dynamic_initialize` over the first window of ``dynamic_init.window_s`` from the frame
    at ``t_first`` that initializes (the frames up to ``dynamic_init.refine_window_s`` with it,
    to refine the solution), trying windows half a window apart up to
    ``dynamic_init.max_delay_s`` later; `NotInitializedError` with the last window's reason
    when none does."""
    dcfg = config.dynamic_init
    frame_t = np.asarray(frame_t, dtype=np.float64)
    k0 = int(np.searchsorted(frame_t, t_first - 1e-9))
    error = NotInitializedError(f"dynamic initialization: no frame window after t = "
                                f"{t_first:.3f} s")
    while k0 < len(frame_t) and frame_t[k0] <= t_first + dcfg.max_delay_s + 1e-9:
        k1 = int(np.searchsorted(frame_t, frame_t[k0] + dcfg.window_s + 1e-9))
        if k1 - k0 < 3 or frame_t[k1 - 1] > imu.t[-1]:
            break
        k1 = max(k1, int(np.searchsorted(frame_t, frame_t[k0] + dcfg.refine_window_s + 1e-9)))
        try:
            return dynamic_initialize([features(k) for k in range(k0, k1)], frame_t[k0:k1],
                                      imu, config)
        except NotInitializedError as err:
            error = err
        k0 = max(k0 + 1, int(np.searchsorted(frame_t, frame_t[k0] + 0.5 * dcfg.window_s - 1e-9)))
    raise error
