"""``msckf-jax replay`` and ``msckf-jax demo``: the backend over a pre-tracked sequence."""

import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msckf_jax.config import ConfigError, default_config_path, load_config
from msckf_jax.datasets import shipped
from msckf_jax.datasets.groundtruth import load_groundtruth, nav_state_at
from msckf_jax.datasets.tracks import InputError, load_tracks
from msckf_jax.evaluation import ate_rmse, write_tum
from msckf_jax.initialization import NotStillError, static_initialize
from msckf_jax.pipeline import FilterDivergence, run_tracks

DEMO_TRACKS = ("eqvio_v1_01_30s", "eqvio_processed_30s.csv.gz")
DEMO_GT = ("eqvio_v1_01_30s", "groundtruth_V1_01_easy.csv.gz")


def replay(tracks_path, config_path=None, gt_path=None, init="gt", out_dir="out",
           show_progress=True) -> dict:
    """Run the backend over a track file; write trajectory.txt and metrics.json; return metrics."""
    config = load_config(config_path or default_config_path())
    tracks = load_tracks(tracks_path)
    gt = load_groundtruth(gt_path) if gt_path else None
    if init == "gt":
        if gt is None:
            raise InputError("--init gt needs --gt")
        nav0 = nav_state_at(gt, float(tracks.frame_t[0]), gt_path)
    else:
        nav0 = static_initialize(tracks.imu_t, tracks.gyro_b, tracks.accel_b,
                                 float(tracks.frame_t[0]) + config.static_init.duration_s,
                                 config.static_init)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n_frames = int(np.sum(tracks.frame_t >= float(nav0.t) - 1e-9))
    with tqdm(total=n_frames, unit="frame", disable=not show_progress, file=sys.stderr) as bar:
        result = run_tracks(tracks, config, nav0, progress=bar.update)
    write_tum(out / "trajectory.txt", result.t, result.p_n, result.q_nb)
    r = result.reports
    metrics = {
        "frames": len(result.t),
        "wall_time_s": round(result.wall_s, 3),
        "frames_without_update": int(np.sum(r.used == 0)),
        "features_used": int(r.used.sum()),
        "features_gated": int(r.gated.sum()),
        "features_failed_triangulation": int(r.failed.sum()),
        "features_dropped": int(result.dropped),
        "zero_velocity_frames": int(r.still.sum()),
        "mean_nis_per_dof": float(r.nis.sum() / max(int(r.dof.sum()), 1)),
        "init": init,
    }
    if gt is not None:
        ate, _ = ate_rmse(result.t, result.p_n, gt.t, gt.p_n)
        metrics["ate_rmse_m"] = round(ate, 4)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def add_parsers(subparsers) -> None:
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
    print(f"wrote {Path(out) / 'trajectory.txt'} and {Path(out) / 'metrics.json'}")
    return 0


def _guarded(fn):
    try:
        return fn()
    except (ConfigError, InputError, NotStillError, FilterDivergence) as err:
        print(f"msckf-jax: error: {err}", file=sys.stderr)
        return 2


def _run_replay(args) -> int:
    return _guarded(lambda: _report(
        replay(args.tracks, args.config, args.gt, args.init, args.out), args.out))


def _run_demo(args) -> int:
    print("msckf-jax demo: real EuRoC V1_01_easy, first 30 s (shipped tracks), "
          "ground-truth start")
    return _guarded(lambda: _report(
        replay(shipped(*DEMO_TRACKS), None, shipped(*DEMO_GT), "gt", args.out), args.out))
