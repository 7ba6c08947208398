"""The commands that run the filter: ``run`` (images, online), ``replay`` (pre-tracked features)
and ``demo`` (replay of the shipped real EuRoC tracks).

Each writes ``DIR/trajectory.txt`` (TUM, flushed frame by frame, so it survives an error or
Ctrl-C), ``DIR/metrics.json`` and ``DIR/trajectory.png``; bad input ends in a one-line error
and exit code 2.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msckf_jax.config import ConfigError, default_config_path, load_config
from msckf_jax.datasets import shipped
from msckf_jax.datasets.bags import BagSequence
from msckf_jax.datasets.groundtruth import load_groundtruth, nav_state_at
from msckf_jax.datasets.sequence import EurocSequence, ImuSamples, Sequence, check_imu
from msckf_jax.datasets.tracks import InputError, load_tracks
from msckf_jax.evaluation import TumWriter, ate_rmse
from msckf_jax.initialization import NotStillError, static_initialize
from msckf_jax.online import OnlineFrontend
from msckf_jax.pipeline import frames_by_index, run_frames
from msckf_jax.plots import plot_run
from msckf_jax.state import POS

DEMO_TRACKS = ("eqvio_v1_01_30s", "eqvio_processed_30s.csv.gz")
DEMO_GT = ("eqvio_v1_01_30s", "groundtruth_V1_01_easy.csv.gz")


def _start(init: str, imu: ImuSamples, t_first: float, gt, gt_source, config):
    """The initial navigation state: ground truth at the first frame, or static."""
    if init == "gt":
        if gt is None:
            raise InputError("--init gt needs ground truth (--gt, or one inside the dataset)")
        return nav_state_at(gt, t_first, gt_source)
    return static_initialize(imu.t, imu.gyro_b, imu.accel_b,
                             t_first + config.static_init.duration_s, config.static_init)


def _execute(config, imu, frame_t, observe, gt, gt_source, init, out_dir, show_progress):
    """Run the filter with trajectory output and metrics; returns (metrics, result)."""
    nav0 = _start(init, imu, float(frame_t[0]), gt, gt_source, config)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_frames = int(np.sum(frame_t >= float(nav0.t) - 1e-9))
    writer = TumWriter(out / "trajectory.txt")
    started = time.perf_counter()
    with tqdm(total=n_frames, unit="frame", disable=not show_progress, file=sys.stderr) as bar:
        def progress(t, nav):
            writer.append(t, nav.p_n, nav.q_nb)
            bar.update()
            if bar.n % 20 == 0:
                elapsed = time.perf_counter() - started
                bar.set_postfix(realtime=f"{(t - float(nav0.t)) / elapsed:.1f}x")

        try:
            result = run_frames(frame_t, imu, observe, config, nav0, progress=progress)
        finally:
            writer.close()
    r = result.reports
    metrics = {
        "frames": len(result.t),
        "wall_time_s": round(result.wall_s, 3),
        "realtime_factor": round(float(result.t[-1] - result.t[0]) / result.wall_s, 2),
        "frames_without_update": int(np.sum(r.used == 0)),
        "features_used": int(r.used.sum()),
        "features_gated": int(r.gated.sum()),
        "features_failed_triangulation": int(r.failed.sum()),
        "features_dropped": int(result.dropped),
        "zero_velocity_frames": int(r.still.sum()),
        "divergence_resets": int(result.resets),
        "mean_nis_per_dof": float(r.nis.sum() / max(int(r.dof.sum()), 1)),
        "init": init,
    }
    if gt is not None:
        ate, _ = ate_rmse(result.t, result.p_n, gt.t, gt.p_n)
        metrics["ate_rmse_m"] = round(ate, 4)
    plot_run(out / "trajectory.png", result.t, result.p_n, result.P_imu[:, POS, POS], gt)
    return metrics, result


def _write_metrics(metrics: dict, out_dir) -> dict:
    (Path(out_dir) / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def replay(tracks_path, config_path=None, gt_path=None, init="gt", out_dir="out",
           show_progress=True) -> dict:
    """The backend over a feature-track file; writes trajectory.txt, metrics.json."""
    config = load_config(config_path or default_config_path())
    tracks = load_tracks(tracks_path)
    imu = check_imu(ImuSamples(tracks.imu_t, tracks.gyro_b, tracks.accel_b), str(tracks_path),
                    config.imu.max_gap_s)
    gt = load_groundtruth(gt_path) if gt_path else None
    frames = frames_by_index(tracks)
    metrics, _ = _execute(config, imu, tracks.frame_t, lambda k, state: frames[k], gt, gt_path,
                          init, out_dir, show_progress)
    return _write_metrics(metrics, out_dir)


def open_sequence(path, config) -> Sequence:
    """An EuRoC ASL folder, a ROS1 ``.bag`` file or a ROS2 bag folder."""
    path = Path(path)
    if path.is_file() or (path / "metadata.yaml").is_file():
        return BagSequence(path, config.topics)
    return EurocSequence(path)


def run_dataset(dataset, config_path=None, gt_path=None, init="static", out_dir="out",
                show_progress=True) -> dict:
    """Frontend and backend online over an ASL folder or a bag; writes trajectory.txt,
    metrics.json (with the time split between reading, frontend and backend) and
    trajectory.png."""
    config = load_config(config_path or default_config_path())
    sequence = open_sequence(dataset, config)
    imu = check_imu(sequence.imu(), sequence.source, config.imu.max_gap_s)
    gt = load_groundtruth(gt_path) if gt_path else sequence.groundtruth()
    frame_t = sequence.frame_times()
    if np.any(np.diff(frame_t) <= 0):
        k = int(np.argmax(np.diff(frame_t) <= 0)) + 1
        raise InputError(f"{sequence.source}: image timestamps not increasing at image {k}")
    gaps = np.diff(frame_t) > 1.5 * np.median(np.diff(frame_t))
    if gaps.any():
        print(f"msckf-jax: warning: {sequence.source}: {int(gaps.sum())} gaps in the image "
              f"stream (dropped frames), first after t = {frame_t[np.argmax(gaps)]:.3f} s; "
              "the filter propagates across them", file=sys.stderr)
    frontend = OnlineFrontend(sequence, config)
    start = time.perf_counter()
    metrics, result = _execute(config, imu, frame_t, frontend, gt, gt_path or sequence.source,
                               init, out_dir, show_progress)
    total = time.perf_counter() - start
    metrics["seconds"] = {
        "reading": round(frontend.seconds["read"], 3),
        "frontend": round(frontend.seconds["frontend"], 3),
        "backend": round(total - frontend.seconds["read"] - frontend.seconds["frontend"], 3),
    }
    metrics["featureless_frames"] = frontend.featureless_frames
    return _write_metrics(metrics, out_dir)


def add_parsers(subparsers) -> None:
    r = subparsers.add_parser("run", help="track and filter an ASL folder or a bag online")
    r.add_argument("dataset", help="EuRoC ASL folder, ROS1 .bag file or ROS2 bag folder")
    r.add_argument("--config", help="YAML configuration (default: EuRoC)")
    r.add_argument("--gt", help="ground truth (default: the one inside the ASL folder, if any)")
    r.add_argument("--init", choices=("gt", "static"), default="static")
    r.add_argument("--out", default="out", help="output folder")
    r.set_defaults(func=_run_run)
    p = subparsers.add_parser("replay", help="run the backend over a feature-track CSV")
    p.add_argument("tracks", help="feature-track CSV (.csv or .csv.gz)")
    p.add_argument("--config", help="YAML configuration (default: EuRoC)")
    p.add_argument("--gt", help="ground truth, EuRoC csv or TUM")
    p.add_argument("--init", choices=("gt", "static"), default="gt")
    p.add_argument("--out", default="out", help="output folder")
    p.set_defaults(func=_run_replay)
    d = subparsers.add_parser("demo", help="replay the shipped real EuRoC V1_01 tracks")
    d.add_argument("--out", default="out/demo", help="output folder")
    d.set_defaults(func=_run_demo)


def _report(metrics: dict, out) -> int:
    ate = metrics.get("ate_rmse_m")
    line = f"frames {metrics['frames']}, features used {metrics['features_used']}"
    if ate is not None:
        line = f"ATE RMSE (SE(3)-aligned): {ate:.4f} m; " + line
    print(line)
    print(f"wrote {Path(out) / 'trajectory.txt'}, {Path(out) / 'metrics.json'} and "
          f"{Path(out) / 'trajectory.png'}")
    return 0


def _guarded(fn):
    try:
        return fn()
    except (ConfigError, InputError, NotStillError) as err:
        print(f"msckf-jax: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("msckf-jax: interrupted; the trajectory so far is written", file=sys.stderr)
        return 130


def _run_run(args) -> int:
    return _guarded(lambda: _report(
        run_dataset(args.dataset, args.config, args.gt, args.init, args.out), args.out))


def _run_replay(args) -> int:
    return _guarded(lambda: _report(
        replay(args.tracks, args.config, args.gt, args.init, args.out), args.out))


def _run_demo(args) -> int:
    print("msckf-jax demo: real EuRoC V1_01_easy, first 30 s (shipped tracks), "
          "ground-truth start")
    return _guarded(lambda: _report(
        replay(shipped(*DEMO_TRACKS), None, shipped(*DEMO_GT), "gt", args.out), args.out))
