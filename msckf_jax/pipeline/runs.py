"""Whole runs with their files: the filter online over images (`run_dataset`: an EuRoC ASL
folder or a bag, frontend and backend in step) or over pre-tracked features (`replay_tracks`).

Each writes ``DIR/trajectory.txt`` (TUM, flushed frame by frame, so it survives an error or
Ctrl-C), ``DIR/metrics.json`` and ``DIR/calibration.yaml``, and returns a `Run` (the metrics,
the per-frame result and the ground truth, for plots). Bad input raises `InputError`,
`ConfigError` or `NotInitializedError` with a message that names the file.
"""

import json
import resource
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import yaml

from msckf_jax.config import Config, default_config_path, load_config
from msckf_jax.core.geometry import quat_to_rot
from msckf_jax.datasets.euroc import EurocSequence
from msckf_jax.datasets.groundtruth import GroundTruth, load_groundtruth, poses
from msckf_jax.datasets.sequence import ImuSamples, Sequence, check_imu
from msckf_jax.datasets.tracks import load_tracks
from msckf_jax.datasets.tum import TumWriter
from msckf_jax.errors import InputError
from msckf_jax.frontend.tracker import opencv_threads
from msckf_jax.pipeline.evaluation import ate_rmse, rpe_rmse
from msckf_jax.pipeline.initialization import start_state
from msckf_jax.pipeline.online import (
    Lookahead,
    OnlineFrontend,
    RunResult,
    run_frames,
    warn_stderr,
)
from msckf_jax.pipeline.planning import frames_by_index, imu_frame_times
from msckf_jax.pipeline.progress import progress_bar

BLIND_WARNING_S = 1.0  # s without any update (no feature, landmark or zero-velocity update)
#   after which `execute` warns: a normal run has single frames without one, a lost or blind
#   filter (black frames, a dead camera, every feature rejected) long runs of them


def longest_run(mask) -> tuple[int, int]:
    """``(i, j)``: the longest run of True in ``mask`` is ``mask[i:j]`` (the first of equal
    ones; ``(0, 0)`` when none)."""
    edges = np.diff(np.concatenate([[0], np.asarray(mask, dtype=np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    if len(starts) == 0:
        return 0, 0
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


class Run(NamedTuple):
    """The outcome of a run."""

    metrics: dict  # as written to metrics.json
    result: RunResult  # per frame
    gt: GroundTruth | None  # the ground truth used, if any


def execute(config: Config, source: str, imu: ImuSamples, frame_t, observe, gt, gt_source,
            init: str, out_dir, show_progress: bool = True) -> Run:
    """The filter over the images stamped ``frame_t`` (s, camera clock) with ``observe`` (see
    `run_frames`), a TUM trajectory written as it goes (IMU clock), a progress bar, the run's
    metrics (ATE when ``gt`` is given) and ``DIR/calibration.yaml`` (`write_calibration`).
    Frames before the first IMU sample are skipped with a warning. ``source``: the input's
    name, for messages."""
    frame_t = imu_frame_times(frame_t, config)
    first = int(np.searchsorted(frame_t, imu.t[0]))
    if first == len(frame_t):
        raise InputError(f"{source}: no image after the first IMU sample "
                         f"(t = {imu.t[0]:.3f} s)")
    if first > 0:
        warn_stderr(f"{source}: {first} frames before the first IMU sample "
                    f"(t = {imu.t[0]:.3f} s) skipped")
    observe = Lookahead(observe)
    start = start_state(init, imu, float(frame_t[first]), gt, gt_source, config,
                        observe.ahead, frame_t)
    nav0 = start.nav
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_frames = int(np.sum(frame_t >= float(nav0.t) - 1e-9))
    writer = TumWriter(out / "trajectory.txt")
    started = time.perf_counter()
    with progress_bar(n_frames, show_progress) as bar:
        def progress(t, nav):
            writer.append(t, nav.p_n, nav.q_nb)
            bar.update()
            if bar.n % 20 == 0:
                elapsed = time.perf_counter() - started
                bar.set_postfix(realtime=f"{(t - float(nav0.t)) / elapsed:.1f}x")

        try:
            result = run_frames(frame_t, imu, observe, config, nav0, start.noise(config.noise),
                                progress=progress, time_offset_s=start.time_offset_s)
        finally:
            writer.close()
    r = result.reports
    no_update = (r.used == 0) & (r.slam_used == 0)
    blind = longest_run(no_update & ~r.still.astype(bool))
    blind_s = float(result.t[blind[1] - 1] - result.t[blind[0]]) if blind[1] > blind[0] else 0.0
    if blind_s > BLIND_WARNING_S:
        warn_stderr(f"{source}: the filter fused nothing for {blind_s:.2f} s (frames "
                    f"{blind[0]}-{blind[1] - 1}, t = {result.t[blind[0]]:.3f}-"
                    f"{result.t[blind[1] - 1]:.3f} s): its estimate there is the IMU's alone")
    metrics = {
        "frames": len(result.t),
        "wall_time_s": round(result.wall_s, 3),
        "realtime_factor": round(float(result.t[-1] - result.t[0]) / result.wall_s, 2),
        "frames_without_update": int(np.sum(no_update)),
        "longest_without_update_s": round(blind_s, 3),  # nor a zero-velocity update
        "features_used": int(r.used.sum()),
        "features_gated": int(r.gated.sum()),
        "features_failed_triangulation": int(r.failed.sum()),
        "features_too_short": int(result.too_short),
        "features_dropped_capacity": int(result.over_capacity),
        "landmarks_mean": round(float(r.landmarks.mean()), 2),
        "landmark_updates": int(r.slam_used.sum()),
        "mean_nis_per_dof_landmarks": float(r.slam_nis.sum() / max(2 * int(r.slam_used.sum()), 1)),
        "zero_velocity_frames": int(r.still.sum()),
        "divergence_resets": int(result.resets),
        "imu_gap_restarts": int(result.imu_restarts),
        "mean_nis_per_dof": float(r.nis.sum() / max(int(r.dof.sum()), 1)),
        "mean_nis_per_dof_triangulated": float(r.nis_all.sum() / max(int(r.dof_all.sum()), 1)),
        "init": init,
        "init_method": start.method,
        "init_delay_s": round(float(nav0.t) - float(frame_t[first]), 3),
    }
    if gt is not None:
        est = poses(result.t, result.p_n, result.q_nb)
        metrics["ate_rmse_m"] = round(ate_rmse(est, gt), 4)
        rpe = rpe_rmse(est, gt)
        metrics["rpe_rmse_m"] = None if rpe is None else round(rpe, 4)  # 1 m apart
    if len(result.t):
        write_calibration(result, out / "calibration.yaml")
    return Run(metrics, result, gt)


def write_calibration(result: RunResult, path) -> None:
    """The run's final camera-IMU calibration as YAML: ``T_body_cam`` (4x4, camera -> body,
    as ``camera.T_body_cam``) and ``time_offset_s`` (``t_imu = t_cam + time_offset_s``), with
    their final std (the configured values, std 0, where not estimated)."""
    cal, sigma = result.calib, result.calib_sigma
    T = np.eye(4)
    T[:3, :3] = np.asarray(jax.jit(quat_to_rot)(cal.q_bc[-1]))  # one program, not one per op
    T[:3, 3] = cal.p_bc[-1]
    data = {
        "T_body_cam": [[float(x) for x in row] for row in T],
        "time_offset_s": float(cal.time_offset_s[-1]),
        "sigma_rotation_deg": [round(float(x), 6) for x in np.degrees(sigma[-1, 0:3])],
        "sigma_translation_m": [round(float(x), 6) for x in sigma[-1, 3:6]],
        "sigma_time_offset_s": round(float(sigma[-1, 6]), 7),
    }
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


def write_metrics(run: Run, out_dir) -> Run:
    """``run`` after writing its metrics to ``DIR/metrics.json``."""
    (Path(out_dir) / "metrics.json").write_text(json.dumps(run.metrics, indent=2) + "\n")
    return run


def replay_tracks(tracks_path, config_path=None, gt_path=None, init=None, out_dir="out",
                  show_progress=True) -> Run:
    """The backend over a feature-track file; writes trajectory.txt, metrics.json. ``init``
    None: ``gt`` with ground truth, else ``auto``."""
    init = init or ("gt" if gt_path else "auto")
    config = load_config(config_path or default_config_path())
    tracks = load_tracks(tracks_path)
    imu = check_imu(tracks.imu(), str(tracks_path))
    gt = load_groundtruth(gt_path) if gt_path else None
    frames = frames_by_index(tracks)
    run = execute(config, str(tracks_path), imu, tracks.frame_t, lambda k, nav: frames[k], gt,
                  gt_path, init, out_dir, show_progress)
    return write_metrics(run, out_dir)


def open_sequence(path, config: Config) -> Sequence:
    """An EuRoC ASL folder, a ROS1 ``.bag`` file or a ROS2 bag folder."""
    path = Path(path)
    if path.is_file() or (path / "metadata.yaml").is_file():
        from msckf_jax.datasets.bags import BagSequence  # rosbags: 0.2 s to import, bags only

        return BagSequence(path, config.topics)
    return EurocSequence(path)


def run_dataset(dataset, config_path=None, gt_path=None, init=None, out_dir="out",
                show_progress=True) -> Run:
    """Frontend and backend online over an ASL folder or a bag; writes trajectory.txt and
    metrics.json (with the time split between reading, frontend and backend). ``init`` None:
    ``auto``."""
    init = init or "auto"
    config = load_config(config_path or default_config_path())
    sequence = open_sequence(dataset, config)
    imu = check_imu(sequence.imu(), sequence.source)
    gt = load_groundtruth(gt_path) if gt_path else sequence.groundtruth()
    frame_t = sequence.frame_times()
    if np.any(np.diff(frame_t) <= 0):
        k = int(np.argmax(np.diff(frame_t) <= 0)) + 1
        raise InputError(f"{sequence.source}: image timestamps not increasing at image {k}")
    gaps = np.diff(frame_t) > 1.5 * np.median(np.diff(frame_t))
    if gaps.any():
        warn_stderr(f"{sequence.source}: {int(gaps.sum())} gaps in the image stream (dropped "
                    f"frames), first after t = {frame_t[np.argmax(gaps)]:.3f} s; the filter "
                    "propagates across them")
    frontend = OnlineFrontend(sequence, config, imu)
    try:
        with opencv_threads(1):  # the filter's programs run on the other core meanwhile
            run = execute(config, sequence.source, imu, frame_t, frontend, gt,
                          gt_path or sequence.source, init, out_dir, show_progress)
    finally:  # also when the run fails: no reader left decoding while the process exits
        frontend.close()
    run.metrics["seconds"] = {  # the reader decodes and finds corners, the frontend tracks,
        "reading": round(frontend.seconds["read"], 3),  # each on its own thread, meanwhile
        "frontend": round(frontend.seconds["frontend"], 3),
        "backend": round(run.result.wall_s - run.result.waiting_s, 3),
    }
    run.metrics["featureless_frames"] = frontend.featureless_frames
    run.metrics["peak_memory_mb"] = round(peak_memory_mb(), 1)
    return write_metrics(run, out_dir)


def peak_memory_mb() -> float:
    """This process's peak resident memory (MiB): Linux's VmHWM (of this program alone, where
    ``ru_maxrss`` also counts a parent's memory at the fork), else ``ru_maxrss``."""
    status = Path("/proc/self/status")
    if status.is_file():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024  # bytes there, else KiB
