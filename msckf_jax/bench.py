"""``msckf-jax bench``: timings of propagation, one frame's update and a whole replay (CPU)."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax import ins
from msckf_jax.config import default_config_path, load_config
from msckf_jax.datasets import shipped
from msckf_jax.datasets.groundtruth import load_groundtruth, nav_state_at
from msckf_jax.datasets.tracks import load_tracks
from msckf_jax.filter import make_filter
from msckf_jax.geometry import quat_to_rot
from msckf_jax.pipeline import run_tracks
from msckf_jax.run_cli import DEMO_GT, DEMO_TRACKS
from msckf_jax.state import nav_state
from msckf_jax.track_table import FramePlan


def _timed(fn, repeats):
    """Seconds of the first call (compilation included) and median ms of the next ``repeats``."""
    times = []
    for _ in range(repeats + 1):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return times[0], 1e3 * float(np.median(times[1:]))


def bench_propagation(config, repeats=200) -> dict:
    """10 IMU samples (one 20 Hz frame) with N_max clone slots."""
    filt = make_filter(config)
    nav = nav_state(0.0, [1.0, 0, 0, 0], [0.5, 0, 0], [0, 0, 0])
    state = filt.init(nav, config.noise)
    K = config.filter.max_imu_per_frame
    rng = np.random.default_rng(0)
    dt = np.zeros(K)
    dt[:10] = 0.005
    chunk = ins.ImuChunk(jnp.asarray(dt), jnp.asarray(rng.normal(size=(K, 3))),
                         jnp.asarray(rng.normal(size=(K, 3)) + [0, 0, 9.81]))
    compile_s, ms = _timed(lambda: filt.propagate(state, chunk, config.noise), repeats)
    return {"propagate_ms": ms, "propagate_compile_s": compile_s}


def bench_on_frame(config, n_features=40, repeats=50) -> dict:
    """on_frame (ZUPT check + update of ``n_features`` + marginalize + augment), full window."""
    filt = make_filter(config)
    N, F = config.filter.max_clones, config.filter.max_features
    rng = np.random.default_rng(1)
    state = filt.init(nav_state(0.0, [1.0, 0, 0, 0], [1.0, 0, 0], [0, 0, 0]), config.noise)
    # fill the window with clones along a line and a table of consistent observations
    for k in range(N):
        state = state._replace(nav=state.nav._replace(p_n=jnp.array([0.05 * k, 0, 0])))
        state = filt.on_frame(state, _plan(k % N, k, F, 0), config.noise)[0]
    pts = rng.uniform([-2, -2, 3], [2, 2, 8], size=(F, 3))
    c = jax.device_get(state.clones)
    R = np.asarray(quat_to_rot(jnp.asarray(c.q_nc)))
    p_c = np.einsum("iba,fib->fia", R, pts[:, None, :] - c.p_nc[None])
    xy = p_c[..., :2] / p_c[..., 2:3] + rng.normal(size=(F, N, 2)) * 1e-3
    state = state._replace(tracks=state.tracks._replace(
        xy=jnp.asarray(xy), obs=jnp.ones((F, N), bool)))
    plan = _plan(0, N, F, n_features)
    compile_s, ms = _timed(lambda: filt.on_frame(state, plan, config.noise), repeats)
    return {"on_frame_ms": ms, "on_frame_compile_s": compile_s, "features": n_features}


def _plan(slot, frame, F, n_update):
    rows = np.arange(n_update, dtype=np.int32)
    return FramePlan(
        slot=jnp.int32(slot), frame=jnp.int32(frame), xy=jnp.zeros((F, 2)),
        seen=jnp.zeros(F, bool), update_rows=jnp.asarray(rows),
        update_valid=jnp.ones(n_update, bool), clear=jnp.zeros(F, bool).at[rows].set(True),
        still=jnp.bool_(False))


def bench_replay(config) -> dict:
    """The shipped 30 s real V1_01 tracks: first run (with compilation) and a second run."""
    tracks = load_tracks(shipped(*DEMO_TRACKS))
    gt = load_groundtruth(shipped(*DEMO_GT))
    nav0 = nav_state_at(gt, float(tracks.frame_t[0]))
    first = run_tracks(tracks, config, nav0)
    second = run_tracks(tracks, config, nav0)
    duration = float(tracks.frame_t[-1] - tracks.frame_t[0])
    return {"replay_first_s": first.wall_s, "replay_s": second.wall_s,
            "replay_ms_per_frame": 1e3 * second.wall_s / len(second.t),
            "realtime_factor": duration / second.wall_s}


def run_bench(_args=None) -> int:
    config = load_config(default_config_path())
    results = {}
    for part in (bench_propagation, bench_on_frame, bench_replay):
        results.update(part(config))
        print(", ".join(f"{k} {v:.4g}" for k, v in results.items()), flush=True)
        results = {}
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="time propagation, on_frame and a replay on this CPU")
    p.set_defaults(func=run_bench)
