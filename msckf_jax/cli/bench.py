"""``msckf-jax bench``: timings of the frontend by stage, its KLT prediction's survival on a
rendered sideways slide (rotation alone, and with the translation), propagation, one frame's
update and a whole step-by-step replay (with 0, 25 and 50 landmark slots by default), the
compiled scan replay with its gradient, Monte-Carlo batches (`replay_batch`: vmapped on a GPU,
one run after another on a CPU), and the whole ``msckf-jax run`` process on a rendered
recording, first run (empty compilation cache) and second (this CPU).

The frontend part plays the shipped EuRoC V1_01 frames (752x480) forwards and backwards, so
every step tracks the previous image; the first steps warm up the compiled camera functions
and are not counted. Stages: ``pyramid`` (image preparation; the KLT pyramids themselves are
built inside ``cv2.calcOpticalFlowPyrLK`` and count as ``track``), ``track`` (prediction,
forward-backward KLT, undistortion), ``ransac``, ``detect`` (pruning and FAST).
"""

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.config import default_config_path, load_config, with_filter
from msckf_jax.core.camera import camera_from_config
from msckf_jax.core.filter import make_filter
from msckf_jax.core.geometry import quat_to_rot
from msckf_jax.core.state import FramePlan, nav_state
from msckf_jax.core.xla import jit, top_level_jit
from msckf_jax.datasets import DEMO_GT, DEMO_TRACKS, shipped
from msckf_jax.datasets.euroc import iter_images
from msckf_jax.datasets.groundtruth import load_groundtruth, poses
from msckf_jax.datasets.tracks import load_tracks
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame
from msckf_jax.pipeline import tuning
from msckf_jax.pipeline.consistency import batch_monte_carlo, simulated_batch
from msckf_jax.pipeline.evaluation import ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at
from msckf_jax.pipeline.online import run_tracks
from msckf_jax.pipeline.planning import imu_chunks
from msckf_jax.pipeline.replay import prepare, replay_batch, replay_program
from msckf_jax.pipeline.sweep import monte_carlo_on_dask
from msckf_jax.sim.slide import sideways_slide, step_survival

STAGES = ("pyramid", "track", "align", "ransac", "detect")


def _timed(fn, repeats):
    """Seconds of the first call (compilation included) and median ms of the next ``repeats``."""
    times = []
    for _ in range(repeats + 1):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return times[0], 1e3 * float(np.median(times[1:]))


def bench_frontend(config, passes: int = 4, warmup: int = 5) -> dict:
    """Median ms per frame for each stage and in total, and the median number of tracks."""
    tracker = TrackerConfig(max_features=config.filter.max_features)
    cam = camera_from_config(config.camera)
    frames = [image for _, image in iter_images(shipped("euroc_v1_01_micro"))]
    sequence = (frames + frames[-2:0:-1]) * passes
    state, _ = initial_state(tracker, cam, sequence[0])
    rows, counts = [], []
    for k, image in enumerate(sequence[1:]):
        timings = dict.fromkeys(STAGES, 0.0)
        state, tracks = track_frame(tracker, cam, state, image, timings=timings)
        if k >= warmup:
            rows.append([timings[s] for s in STAGES])
            counts.append(len(tracks.ids))
    ms = 1e3 * np.asarray(rows)
    result = {f"frontend_{s}_ms": float(np.median(ms[:, i])) for i, s in enumerate(STAGES)}
    result["frontend_total_ms"] = float(np.median(ms.sum(axis=1)))
    result["frontend_frames"] = len(rows)
    result["frontend_tracks"] = float(np.median(counts))
    return result


def bench_prediction(config, steps_m=(0.1, 0.2, 0.3), frames=8) -> dict:
    """The KLT prediction on a rendered camera sliding sideways past a wall 2.5 m ahead
    (`sim.slide`) at ``steps_m`` (m per frame): the tracks surviving each step and the
    ``track`` stage's ms per frame (prediction, KLT both ways; OpenCV's iterations are not
    reported, the stage's time stands for them), with the rotation alone and with the
    translation and the tracks' own depths."""
    result = {}
    for step in steps_m:
        slide = sideways_slide(config.camera, frames, step)
        for name, translation in (("rotation", False), ("translation", True)):
            run = step_survival(config.camera, slide, translation)
            result[f"prediction_{step:g}m_{name}_survival"] = run.survival
            result[f"prediction_{step:g}m_{name}_track_ms"] = run.track_ms
    return result


def bench_propagation(config, repeats=200, steps=100) -> dict:
    """10 IMU intervals (one 20 Hz frame of a 200 Hz IMU) with N_max clone slots, in the chunk
    the online filter cuts them into (`imu_chunks` trimmed: 16 wide): one call of its own
    (``propagate_ms``, the call's overhead included), and inside a program, as in the online
    filter's frame program and the compiled replay (``propagate_in_program_ms``: a loop of
    ``steps`` propagations in one call, per propagation)."""
    filt = make_filter(config)
    nav = nav_state(0.0, [1.0, 0, 0, 0], [0.5, 0, 0], [0, 0, 0])
    state = filt.init(nav, config.noise)
    rng = np.random.default_rng(0)
    t = np.arange(11) * 0.005
    (chunk,) = imu_chunks(t, rng.normal(size=(11, 3)), rng.normal(size=(11, 3)) + [0, 0, 9.81],
                          0.0, t[-1], config.filter.max_imu_per_frame, trim=True)
    noise = jax.device_put(config.noise)  # once, as `run_frames` does
    propagate = top_level_jit(filt.propagate)  # with the options `run_frames`'s programs have
    compile_s, ms = _timed(lambda: propagate(state, chunk, noise), repeats)
    looped = top_level_jit(lambda s, c, n: jax.lax.fori_loop(
        0, steps, lambda _, s: filt.propagate(s, c, n), s))
    _, loop_ms = _timed(lambda: looped(state, chunk, noise), 5)
    return {"propagate_ms": ms, "propagate_compile_s": compile_s,
            "propagate_in_program_ms": loop_ms / steps}


def bench_on_frame(config, n_features=40, repeats=50) -> dict:
    """on_frame (ZUPT check + update of ``n_features`` + marginalize + augment, and with
    landmarks their re-anchoring and an update with every one seen), full window."""
    filt = make_filter(config)
    fcfg = config.filter
    N, F, L, K = fcfg.max_clones, fcfg.max_features, fcfg.max_slam_features, \
        fcfg.max_update_features
    rng = np.random.default_rng(1)
    state = filt.init(nav_state(0.0, [1.0, 0, 0, 0], [1.0, 0, 0], [0, 0, 0]), config.noise)
    on_frame = top_level_jit(filt.on_frame)  # with the options `run_frames`'s programs have
    # fill the window with clones along a line and a table of consistent observations
    for k in range(N):  # the first estimate moved too, as propagation moves it
        nav = state.nav._replace(p_n=jnp.array([0.05 * k, 0, 0]))
        state = state._replace(nav=nav, nav_fej=nav)
        state = on_frame(state, _plan(k % N, k, F, 0, L, K), config.noise)[0]
    if L > 0:  # landmarks anchored in the newest clone, 3-8 m ahead, each with 1 cm^2 / m^2
        lam = np.column_stack([rng.uniform(-0.3, 0.3, (L, 2)), 1 / rng.uniform(3, 8, L)])
        n = state.P.shape[0]
        P = state.P.at[n - 3 * L:, n - 3 * L:].set(1e-4 * jnp.eye(3 * L))
        state = state._replace(P=P, landmarks=state.landmarks._replace(
            lam=jnp.asarray(lam), lam_fej=jnp.asarray(lam),
            anchor=jnp.full(L, N - 1, jnp.int32), valid=jnp.ones(L, bool)))
    pts = rng.uniform([-2, -2, 3], [2, 2, 8], size=(F, 3))
    c = jax.device_get(state.clones)
    R = np.asarray(quat_to_rot(jnp.asarray(c.q_nc)))
    p_c = np.einsum("iba,fib->fia", R, pts[:, None, :] - c.p_nc[None])
    xy = p_c[..., :2] / p_c[..., 2:3] + rng.normal(size=(F, N, 2)) * 1e-3
    state = state._replace(tracks=state.tracks._replace(
        xy=jnp.asarray(xy), obs=jnp.ones((F, N), bool)))
    plan = _plan(0, N, F, n_features, L, K)._replace(landmark_seen=jnp.ones(L, bool))
    noise = jax.device_put(config.noise)
    compile_s, ms = _timed(lambda: on_frame(state, plan, noise), repeats)
    return {"on_frame_ms": ms, "on_frame_compile_s": compile_s, "features": n_features,
            "landmarks": L}


def _plan(slot, frame, F, n_update, L, K):
    """The planner's form of a frame that updates rows ``0 .. n_update - 1`` (of ``K``)."""
    valid = np.arange(K) < n_update
    rows = np.where(valid, np.arange(K), 0).astype(np.int32)
    return FramePlan(
        slot=jnp.int32(slot), frame=jnp.int32(frame), xy=jnp.zeros((F, 2)),
        seen=jnp.zeros(F, bool), update_rows=jnp.asarray(rows),
        update_valid=jnp.asarray(valid), clear=jnp.zeros(F, bool).at[:n_update].set(True),
        still=jnp.bool_(False), gyro_mean_b=jnp.zeros(3), accel_mean_b=jnp.zeros(3),
        window_s=jnp.float64(0.0), promote=jnp.zeros(K, bool),
        promote_slot=jnp.zeros(K, jnp.int32), landmark_xy=jnp.zeros((L, 2)),
        landmark_seen=jnp.zeros(L, bool), landmark_drop=jnp.zeros(L, bool))


def bench_replay(config) -> dict:
    """The shipped 30 s real V1_01 tracks: first run (with compilation) and a second run."""
    tracks = load_tracks(DEMO_TRACKS)
    gt = load_groundtruth(DEMO_GT)
    nav0 = nav_state_at(gt, float(tracks.frame_t[0]))
    first = run_tracks(tracks, config, nav0)
    second = run_tracks(tracks, config, nav0)
    duration = float(tracks.frame_t[-1] - tracks.frame_t[0])
    return {"replay_first_s": first.wall_s, "replay_s": second.wall_s,
            "replay_ms_per_frame": 1e3 * second.wall_s / len(second.t),
            "realtime_factor": duration / second.wall_s,
            "replay_ate_m": ate_rmse(poses(second.t, second.p_n, second.q_nb), gt)}


def bench_scan(config) -> dict:
    """The compiled scan replay on the shipped 30 s real tracks: compilation, real-time
    factor, and one NLL gradient as a multiple of one replay."""
    tracks = load_tracks(DEMO_TRACKS)
    nav0 = nav_state_at(load_groundtruth(DEMO_GT), float(tracks.frame_t[0]))
    prep_s = time.perf_counter()
    padded = prepare(tracks, config, nav0)
    prep_s = time.perf_counter() - prep_s
    program = replay_program(config)
    compile_s, scan_ms = _timed(lambda: program(config.noise, padded, nav0), 3)
    grad = jit(jax.grad(tuning.loss_function("nll", config)))
    data = tuning.LossData(padded, nav0)
    grad_compile_s, grad_ms = _timed(lambda: grad(config.noise, data), 2)
    scan_s, grad_s = 1e-3 * scan_ms, 1e-3 * grad_ms
    duration = float(padded.t[-1] - padded.t[0])
    return {"scan_prepare_s": prep_s, "scan_first_s": compile_s, "scan_s": scan_s,
            "scan_realtime_factor": duration / scan_s, "grad_first_s": grad_compile_s,
            "grad_s": grad_s, "grad_over_scan": grad_s / scan_s}


def bench_monte_carlo(config, runs=32, duration_s=10.0, workers=0) -> dict:
    """`replay_batch` over ``runs`` simulated flights of ``duration_s`` s; with
    ``workers``, also the same runs split over that many Dask worker processes
    (`monte_carlo_on_dask`, twice: the second finds the programs in the compilation cache)
    against the whole `batch_monte_carlo` in this process (``mc_whole_s``)."""
    mc = simulated_batch(config, runs, duration_s)
    first_s, mc_ms = _timed(lambda: replay_batch(config.noise, mc.padded, mc.nav0, config), 1)
    mc_s = 1e-3 * mc_ms
    out = {"mc_runs": runs, "mc_seconds_each": duration_s, "mc_first_call_s": first_s,
           "mc_s": mc_s, "mc_runs_per_s": runs / mc_s,
           "mc_realtime_factor": runs * duration_s / mc_s}
    if workers:  # against the whole in-process Monte-Carlo: simulation, preparation, replay
        start = time.perf_counter()
        batch_monte_carlo(config, runs, duration_s)
        out["mc_whole_s"] = time.perf_counter() - start
        cache = jax.config.jax_compilation_cache_dir is not None
        times = []
        for _ in range(2):
            start = time.perf_counter()
            monte_carlo_on_dask(config, runs, duration_s, workers=workers, cache=cache)
            times.append(time.perf_counter() - start)
        out.update(mc_dask_workers=workers, mc_dask_first_s=times[0], mc_dask_s=times[1],
                   mc_dask_runs_per_s=runs / times[1])
    return out


def _process(args, env, log) -> float:
    """Wall seconds of the process ``python -m msckf_jax ARGS`` (its stderr to the file
    ``log``); RuntimeError with the end of its log when it fails."""
    start = time.perf_counter()
    with open(log, "w") as stderr:
        done = subprocess.run([sys.executable, "-m", "msckf_jax", *args], env=env,
                              stdout=subprocess.DEVNULL, stderr=stderr)
    if done.returncode != 0:
        raise RuntimeError(f"msckf-jax {' '.join(args)} failed: "
                           f"{Path(log).read_text().strip()[-500:]}")
    return time.perf_counter() - start


def bench_end_to_end(seconds: float = 60.0) -> dict:
    """The whole ``msckf-jax run --init gt`` process on a rendered ``seconds`` s, 20 Hz, 752x480
    recording, twice: first with an empty compilation cache, then with the one it filled; and
    a third run with the default start (``auto``: the recording starts in flight, so a dynamic
    initialization)."""
    with tempfile.TemporaryDirectory(prefix="msckf_jax_bench_") as tmp:
        env = {**os.environ, "MSCKF_JAX_CACHE_DIR": str(Path(tmp) / "cache")}
        log = Path(tmp) / "stderr.txt"
        _process(["simulate", "--out", tmp, "--mode", "images", "--duration", str(seconds)],
                 env, log)
        first_s, second_s = (
            _process(["run", tmp, "--init", "gt", "--out", str(Path(tmp) / f"out{k}")], env, log)
            for k in range(2))
        auto_s = _process(["run", tmp, "--out", str(Path(tmp) / "out2")], env, log)
        first, metrics, auto = (json.loads((Path(tmp) / f"out{k}" / "metrics.json").read_text())
                                for k in range(3))
    split = metrics["seconds"]
    return {"e2e_seconds": seconds, "e2e_first_run_s": first_s, "e2e_second_run_s": second_s,
            "e2e_realtime_factor": seconds / second_s,
            "e2e_first_peak_mb": first["peak_memory_mb"],  # compilation included
            "e2e_second_peak_mb": metrics["peak_memory_mb"],  # the whole process, plot too
            "e2e_reading_s": split["reading"], "e2e_frontend_s": split["frontend"],
            "e2e_backend_s": split["backend"], "e2e_ate_m": metrics["ate_rmse_m"],
            "e2e_default_init_run_s": auto_s, "e2e_default_init": auto["init_method"],
            "e2e_default_init_ate_m": auto["ate_rmse_m"]}


def run_bench(args) -> int:
    config = load_config(default_config_path())
    parts = [bench_frontend, bench_prediction, bench_propagation]
    for landmarks in args.landmarks:  # the cost of SLAM features: on_frame and a whole replay
        parts += [lambda c, n=landmarks: {**bench_on_frame(with_filter(c, max_slam_features=n)),
                                          **bench_replay(with_filter(c, max_slam_features=n))}]
    parts.append(bench_scan)
    if args.mc_runs > 0:
        parts.append(lambda c: bench_monte_carlo(c, args.mc_runs, args.mc_seconds,
                                                 args.mc_workers))
    if args.e2e_seconds > 0:
        parts.append(lambda c: bench_end_to_end(args.e2e_seconds))
    for part in parts:
        results = part(config)
        print(", ".join(f"{k} {v}" if isinstance(v, str) else f"{k} {v:.4g}"
                        for k, v in results.items()), flush=True)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak_memory_mb {peak_mb:.0f}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("bench", help="time the frontend, propagation, on_frame, "
                                            "replays, the gradient and Monte-Carlo batches")
    p.add_argument("--mc-runs", type=int, default=32,
                   help="Monte-Carlo runs in one replay_batch (default 32; 0 skips them)")
    p.add_argument("--mc-seconds", type=float, default=10.0,
                   help="simulated seconds per Monte-Carlo run (default 10)")
    p.add_argument("--mc-workers", type=int, default=2,
                   help="also split the Monte-Carlo runs over this many Dask worker processes, "
                        "cluster start and simulation included (default 2; 0 skips it)")
    p.add_argument("--e2e-seconds", type=float, default=60.0,
                   help="rendered recording for the whole-process run, s (default 60; 0 "
                        "skips it)")
    p.add_argument("--landmarks", type=lambda s: [int(x) for x in s.split(",")],
                   default=[0, 25, 50], help="landmark capacities (filter.max_slam_features) "
                   "to time on_frame and the step-by-step replay with (default 0,25,50)")
    p.set_defaults(func=run_bench)
