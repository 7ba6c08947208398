"""Compiled replay: a pre-tracked sequence padded to fixed shapes and filtered in one `lax.scan`.

`prepare` (host side) cuts the IMU into one chunk per frame, as wide as the busiest frame
needs (at most ``filter.max_imu_per_frame`` intervals), and plans every frame's update with
`TrackPlanner` (the same plans as the step-by-step filter of `online.run_tracks`, so the same
numbers). `replay` runs propagate + on_frame over all frames in one compiled
program (one compilation per sequence shape); its scan body is rematerialized
(`jax.checkpoint`) so that a gradient stores only the per-frame filter state. Unlike
`online.run_frames` there is no divergence detection or reset: a diverged replay stays
diverged (non-finite or huge covariance), which a loss sees.
"""

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from msckf_jax.config import Config
from msckf_jax.core.filter import Filter, make_filter
from msckf_jax.core.state import (
    IMU_DIM,
    Calibration,
    FramePlan,
    FrameReport,
    ImuChunk,
    NavState,
    calibration_sigma,
)
from msckf_jax.core.update import UPDATE_CHUNK
from msckf_jax.core.xla import jit
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.datasets.tracks import TrackSequence
from msckf_jax.pipeline.planning import (
    frame_chunks,
    frames_by_index,
    gyro_at,
    imu_frame_times,
    imu_window,
    planner_for,
)


class PaddedSequence(NamedTuple):
    """A whole sequence as stacked device arrays, ``T`` frames (leading axis)."""

    t: jnp.ndarray  # (T,) s, frame times
    imu: ImuChunk  # (T, C) IMU intervals from the previous frame (or the start) to each
    plan: FramePlan  # (T, ...) each frame's plan, update rows padded to K
    omega0_b: jnp.ndarray  # (3,) rad/s, the gyro's rate at the start


class ReplayResult(NamedTuple):
    """Per-frame filter output of a replay (after each frame's update)."""

    p_n: jnp.ndarray  # (T, 3) m
    q_nb: jnp.ndarray  # (T, 4) body -> nav
    v_n: jnp.ndarray  # (T, 3) m/s
    P_imu: jnp.ndarray  # (T, 15, 15) covariance of the IMU error state (its diagonal: variances)
    reports: FrameReport  # (T,) each
    calib: Calibration  # (T, ...) the camera-IMU calibration estimate
    calib_sigma: jnp.ndarray  # (T, 7) its std: rotation (rad), translation (m), offset (s)


def slice_tracks(tracks: TrackSequence, t0: float, t1: float) -> TrackSequence:
    """The frames with times in ``[t0, t1]`` (s), re-indexed from 0, and the IMU samples that
    cover them (one sample either side)."""
    keep = np.flatnonzero((tracks.frame_t >= t0) & (tracks.frame_t <= t1))
    if keep.size == 0:
        raise ValueError(f"slice_tracks: no frame in [{t0}, {t1}] s")
    obs = (tracks.obs_frame >= keep[0]) & (tracks.obs_frame <= keep[-1])
    lo = max(int(np.searchsorted(tracks.imu_t, t0, side="right")) - 1, 0)
    hi = int(np.searchsorted(tracks.imu_t, t1, side="left")) + 1
    imu = slice(lo, hi)
    return TrackSequence(tracks.imu_t[imu], tracks.gyro_b[imu], tracks.accel_b[imu],
                         tracks.frame_t[keep], tracks.obs_frame[obs] - keep[0],
                         tracks.obs_id[obs], tracks.obs_xy[obs], dict(tracks.meta))


def frame_chunk(imu: ImuSamples, t0: float, t1: float, capacity: int,
                max_gap_s: float = np.inf) -> ImuChunk:
    """The IMU intervals from ``t0`` to ``t1`` (s) as one chunk of ``capacity`` intervals
    (`frame_chunks`); ValueError when they need more (raise ``filter.max_imu_per_frame`` in
    the config)."""
    chunks = frame_chunks(imu, t0, t1, capacity, max_gap_s=max_gap_s)
    if len(chunks) > 1:
        raise ValueError(
            f"the IMU intervals from {t0:.6f} s to {t1:.6f} s do not fit in one chunk of "
            f"filter.max_imu_per_frame = {capacity}; raise filter.max_imu_per_frame in the "
            "configuration YAML")
    return chunks[0]


UPDATE_FIELDS = ("update_rows", "update_valid", "promote", "promote_slot")  # (K,) each


def _map_update_fields(plan: FramePlan, fn) -> FramePlan:
    """``plan`` with ``fn`` applied to each of its per-update-row fields."""
    return plan._replace(**{name: fn(getattr(plan, name)) for name in UPDATE_FIELDS})


def prepare(tracks: TrackSequence, config: Config, nav0: NavState) -> PaddedSequence:
    """Host side: the frames at or after ``nav0.t`` as a `PaddedSequence` (the same chunks and
    plans as `online.run_tracks`). Each frame's chunk has as many intervals as the busiest
    frame needs (at most ``filter.max_imu_per_frame``), each plan as many update rows as the
    busiest frame uses, in whole blocks of the update's loop (`UPDATE_CHUNK`). Padding
    intervals (``dt = 0``) are exact identities and the rows cut off or padded invalid, so
    the widths change no number (`pad_sequence`)."""
    fcfg = config.filter
    frames = frames_by_index(tracks)
    imu = tracks.imu()
    planner = planner_for(config)
    frame_t = imu_frame_times(tracks.frame_t, config)
    first = int(np.searchsorted(frame_t, float(nav0.t) - 1e-9))
    t_prev = float(nav0.t)
    chunks, plans = [], []
    for k in range(first, len(frame_t)):
        t_frame = float(frame_t[k])
        chunks.append(frame_chunk(imu, t_prev, t_frame, fcfg.max_imu_per_frame,
                                  config.imu.max_gap_s))
        window = imu_window(imu, t_frame, fcfg.zupt_window_s)
        plans.append(planner.plan(*frames[k], window)[0])
        t_prev = t_frame
    imu_capacity = max(int(np.count_nonzero(np.asarray(c.dt))) for c in chunks) or 1
    chunks = [ImuChunk(*(x[:imu_capacity] for x in c)) for c in chunks]
    busiest = max(int(np.count_nonzero(p.update_valid)) for p in plans)  # rows valid first
    width = UPDATE_CHUNK * max(1, -(-busiest // UPDATE_CHUNK))
    plans = [_map_update_fields(p, lambda x: x[:width]) for p in plans]
    return PaddedSequence(jnp.asarray(frame_t[first:]), stack(chunks), stack(plans),
                          jnp.asarray(gyro_at(imu, float(nav0.t))))


def pad_sequence(padded: PaddedSequence, imu_capacity: int, update_capacity: int):
    """``padded`` widened to ``imu_capacity`` IMU intervals and ``update_capacity`` update rows
    per frame (padding intervals have ``dt = 0``, padding rows are invalid: no number changes)."""
    def widen(x, width):
        extra = width - x.shape[1]
        if extra < 0:
            raise ValueError(f"pad_sequence: width {x.shape[1]} exceeds {width}")
        return jnp.pad(x, [(0, 0), (0, extra)] + [(0, 0)] * (x.ndim - 2))

    plan = _map_update_fields(padded.plan, lambda x: widen(x, update_capacity))
    imu = ImuChunk(*(widen(x, imu_capacity) for x in padded.imu))
    return padded._replace(imu=imu, plan=plan)


def stack_sequences(sequences: list[PaddedSequence]) -> PaddedSequence:
    """Prepared sequences of one length stacked for `replay_batch`, widened to a common IMU
    and update width."""
    imu_capacity = max(s.imu.dt.shape[1] for s in sequences)
    update_capacity = max(s.plan.update_rows.shape[1] for s in sequences)
    return stack([pad_sequence(s, imu_capacity, update_capacity) for s in sequences])


def stack(trees):
    """Pytrees of identical structure and shapes stacked on a new leading axis (device arrays);
    ValueError naming the shapes when they differ."""
    shapes = {tuple(np.shape(x) for x in jax.tree_util.tree_leaves(t)) for t in trees}
    if len(shapes) > 1:
        raise ValueError(f"stack: the pytrees differ in shape: {sorted(shapes)[:2]}")
    return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs)), *trees)


def replay(noise, padded: PaddedSequence, nav0: NavState, config: Config) -> ReplayResult:
    """The filter from ``nav0`` over ``padded`` in one compiled scan; ``noise``: `NoiseParams`
    (differentiable)."""
    return replay_program(config)(noise, padded, nav0)


def replay_program(config: Config):
    """The jitted ``(noise, padded, nav0) -> ReplayResult`` for the static settings of
    ``config``; cached, and compiled once per sequence shape."""
    return _replay_program(make_filter(config))


@functools.lru_cache(maxsize=8)
def _replay_program(filt: Filter):
    def run(noise, padded: PaddedSequence, nav0: NavState) -> ReplayResult:
        @jax.checkpoint
        def body(state, frame):
            chunk, plan = frame
            state, report = filt.frame(state, chunk, plan, noise)
            nav = state.nav
            return state, ReplayResult(nav.p_n, nav.q_nb, nav.v_n,
                                       state.P[:IMU_DIM, :IMU_DIM], report, state.calib,
                                       calibration_sigma(state.P))

        state0 = filt.init(nav0, noise, None, padded.omega0_b)
        _, out = jax.lax.scan(body, state0, (padded.imu, padded.plan))
        return out

    return jit(run)


def replay_batch(noise, padded: PaddedSequence, nav0: NavState, config: Config,
                 runs: bool = True, params: bool = False, devices=None) -> ReplayResult:
    """`replay` over Monte-Carlo runs (``padded`` stacked with `stack_sequences`, ``nav0``
    with `stack`, leading axis R) and/or parameter sets (``noise`` with leaf shape (S,)); the
    result's leading axes are (S, R) in that order where batched.

    By default, with accelerators (GPUs), one `vmap`ped program whose batch (the runs, else
    the parameter sets) is split over them with `jax.sharding`, padded to a multiple of their
    number. On a CPU the runs and sets are replayed one after another with `replay`'s
    program instead (the same numbers; faster there, as under `vmap` the update computes
    every block of rows, valid or not). Given ``devices``, the vmapped program runs on them
    (one runs it whole). Forced host devices (``--xla_force_host_platform_device_count``)
    share one thread pool with the LAPACK kernels, which wedges it (the program hangs on a
    2-core machine); on CPUs split batches over processes instead (`msckf-jax sweep`)."""
    if devices is None:
        devices = jax.devices()
        if devices[0].platform == "cpu":
            return _one_after_another(noise, padded, nav0, config, runs, params)
    program = _batch_program(make_filter(config), runs, params)
    devices = list(devices)
    if len(devices) == 1:
        return program(noise, padded, nav0)
    if runs:
        (padded, nav0), size = shard_batch((padded, nav0), devices)
        out = program(noise, padded, nav0)
        return jax.tree_util.tree_map(lambda x: x[:, :size] if params else x[:size], out)
    noise, size = shard_batch(noise, devices)
    return jax.tree_util.tree_map(lambda x: x[:size], program(noise, padded, nav0))


def _one_after_another(noise, padded, nav0, config, runs, params) -> ReplayResult:
    """`replay_batch`'s result from single `replay`s (one compiled program), stacked."""
    def entry(tree, i):
        return jax.tree_util.tree_map(lambda x: x[i], tree)

    def over_runs(noise):
        if not runs:
            return replay(noise, padded, nav0, config)
        return stack([replay(noise, entry(padded, r), entry(nav0, r), config)
                      for r in range(padded.t.shape[0])])

    if not params:
        return over_runs(noise)
    return stack([over_runs(entry(noise, s))
                  for s in range(jax.tree_util.tree_leaves(noise)[0].shape[0])])


def shard_batch(tree, devices):
    """``tree``'s leading (batch) axis padded, by repeating its last entry, to a multiple of
    ``len(devices)`` and split over them; returns the sharded tree and the batch size."""
    size = jax.tree_util.tree_leaves(tree)[0].shape[0]
    extra = -size % len(devices)
    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))

    def split(x):
        x = jnp.asarray(x)
        if extra:
            x = jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)])
        return jax.device_put(x, sharding)

    return jax.tree_util.tree_map(split, tree), size


@functools.lru_cache(maxsize=8)
def _batch_program(filt: Filter, runs: bool, params: bool):
    fn = _replay_program(filt)
    if runs:
        fn = jax.vmap(fn, in_axes=(None, 0, 0))
    if params:
        fn = jax.vmap(fn, in_axes=(0, None, None))
    return jit(fn)
