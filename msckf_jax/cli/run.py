"""The commands that run the filter: ``run`` (images, online), ``replay`` (pre-tracked features)
and ``demo`` (replay of the shipped real EuRoC tracks).

Each writes ``DIR/trajectory.txt`` (TUM), ``DIR/metrics.json`` and ``DIR/trajectory.png``;
bad input ends in a one-line error and exit code 2.
"""

from pathlib import Path

from msckf_jax.cli.common import guarded
from msckf_jax.cli.plots import plot_run
from msckf_jax.core.state import POS
from msckf_jax.datasets import DEMO_GT, DEMO_TRACKS
from msckf_jax.pipeline.runs import Run, peak_memory_mb, replay_tracks, run_dataset, write_metrics


def add_parsers(subparsers) -> None:
    """Register ``run``, ``replay`` and ``demo``."""
    r = subparsers.add_parser("run", help="track and filter an ASL folder or a bag online")
    r.add_argument("dataset", help="EuRoC ASL folder, ROS1 .bag file or ROS2 bag folder")
    _filter_options(r, "ground truth (default: the one inside the ASL folder, if any)",
                    "auto: static when the IMU is still at the start, else in motion")
    r.set_defaults(func=_run_run)
    p = subparsers.add_parser("replay", help="run the backend over a feature-track CSV")
    p.add_argument("tracks", help="feature-track CSV (.csv or .csv.gz)")
    _filter_options(p, "ground truth, EuRoC csv or TUM", "gt with --gt, else auto")
    p.set_defaults(func=_run_replay)
    d = subparsers.add_parser("demo", help="replay the shipped real EuRoC V1_01 tracks")
    d.add_argument("--out", default="out/demo", help="output folder")
    d.set_defaults(func=_run_demo)


def _filter_options(parser, gt_help: str, init_help: str) -> None:
    parser.add_argument("--config", help="YAML configuration (default: EuRoC)")
    parser.add_argument("--gt", help=gt_help)
    parser.add_argument("--init", choices=("gt", "static", "auto"),
                        help=f"starting state (default: {init_help})")
    parser.add_argument("--out", default="out", help="output folder")


def _report(run: Run, out) -> int:
    """Plot the run, print its summary line and the files written."""
    result = run.result
    plot_run(Path(out) / "trajectory.png", result.t, result.p_n, result.P_imu[:, POS, POS],
             run.gt)
    metrics = run.metrics
    if "peak_memory_mb" in metrics:  # the whole process's, the figure's memory too
        metrics["peak_memory_mb"] = round(peak_memory_mb(), 1)
        write_metrics(run, out)
    ate = metrics.get("ate_rmse_m")
    line = f"frames {metrics['frames']}, features used {metrics['features_used']}"
    if ate is not None:
        line = f"ATE RMSE (SE(3)-aligned): {ate:.4f} m; " + line
    print(line)
    names = ("trajectory.txt", "metrics.json", "calibration.yaml")
    print(f"wrote {', '.join(str(Path(out) / n) for n in names)} and "
          f"{Path(out) / 'trajectory.png'}")
    return 0


def _run_run(args) -> int:
    return guarded(lambda: _report(
        run_dataset(args.dataset, args.config, args.gt, args.init, args.out),
        args.out))


def _run_replay(args) -> int:
    return guarded(lambda: _report(
        replay_tracks(args.tracks, args.config, args.gt, args.init, args.out), args.out))


def _run_demo(args) -> int:
    print("msckf-jax demo: real EuRoC V1_01_easy, first 30 s (shipped tracks), "
          "ground-truth start")
    return guarded(lambda: _report(
        replay_tracks(DEMO_TRACKS, None, DEMO_GT, "gt", args.out), args.out))
