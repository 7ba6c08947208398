"""``msckf-jax track DATASET [--config FILE] --out TRACKS.csv``: run the KLT frontend on an
EuRoC ASL folder and write the feature-track CSV that ``msckf-jax replay`` reads.

The CSV holds ``meta`` rows, then ``imu`` rows (between the first and last image) and
``vision_feature`` rows (undistorted normalized cam0 coordinates) in time order; ``seq``
counts events (a frame is one event and comes before an IMU sample at the same time);
``frame_idx`` counts the frames written (frames without features are skipped). The gyro
rotation between frames is bias-corrected with the mean rate of the first
``static_init.duration_s`` when the IMU is still then (as the filter's static initialization).
"""

import csv
from collections import deque
from pathlib import Path

import numpy as np
from tqdm import tqdm

from msckf_jax.config import default_config_path, load_config
from msckf_jax.datasets.euroc_images import image_index, read_image, read_imu
from msckf_jax.datasets.tracks import HEADER
from msckf_jax.frontend.camera import camera_from_config
from msckf_jax.frontend.prediction import camera_rotation, gyro_rotation_b
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame
from msckf_jax.initialization import NotStillError, static_initialize

_COLUMN = {name: i for i, name in enumerate(HEADER)}


def add_parser(subparsers) -> None:
    """Register the ``track`` command on an ``argparse`` subparsers object."""
    parser = subparsers.add_parser("track", help="track features in an EuRoC ASL folder")
    parser.add_argument("dataset", help="EuRoC ASL folder (containing mav0/)")
    parser.add_argument("--config", help="configuration YAML (default: the shipped EuRoC one)")
    parser.add_argument("--out", required=True, help="feature-track CSV to write")
    parser.set_defaults(func=run)


def _row(row_type: str, **values) -> list[str]:
    row = [""] * len(HEADER)
    row[0] = row_type
    for name, value in values.items():
        row[_COLUMN[name]] = repr(float(value)) if isinstance(value, float) else str(value)
    return row


def _meta_rows(dataset: Path, camera, t0_s: float, duration_s: float) -> list[list[str]]:
    fu, fv, cu, cv = camera.intrinsics
    meta = {
        "format_version": 1,
        "measurement_space": "normalized",
        "source_mode": "asl",
        "dataset_path": str(dataset),
        "duration_sec": duration_s,
        "t0_abs": t0_s,
        "camera_fx": fu,
        "camera_fy": fv,
        "camera_cx": cu,
        "camera_cy": cv,
    }
    return [_row("meta", key=key, value=value) for key, value in meta.items()]


def _imu_row(t_s: float, t0_s: float, seq: int, gyro_b, accel_b) -> list[str]:
    values = dict(zip(("gx", "gy", "gz", "ax", "ay", "az"), map(float, [*gyro_b, *accel_b])))
    biases = dict.fromkeys(("bgx", "bgy", "bgz", "bax", "bay", "baz"), 0)
    return _row("imu", t_abs=t_s, t_rel=t_s - t0_s, seq=seq, **values, **biases)


def _feature_rows(t_s: float, t0_s: float, seq: int, frame_idx: int, tracks):
    return [
        _row("vision_feature", t_abs=t_s, t_rel=t_s - t0_s, seq=seq, frame_idx=frame_idx,
             landmark_id=int(i), u_norm=float(x), v_norm=float(y))
        for i, (x, y) in zip(tracks.ids, tracks.xy_n)
    ]


def _static_gyro_bias(t_imu_s, gyro_b, accel_b, t0_s: float, static_config):
    """Gyro drift (3,) rad/s from a still start ``[t0_s, t0_s + duration_s]``, else None."""
    t_end_s = t0_s + static_config.duration_s
    try:
        return np.asarray(static_initialize(t_imu_s, gyro_b, accel_b, t_end_s, static_config).bg_b)
    except NotStillError:
        return None


def run(args) -> int:
    """Track ``args.dataset`` with ``args.config`` and write ``args.out``; returns 0."""
    dataset = Path(args.dataset)
    config = load_config(args.config or default_config_path())
    cam = camera_from_config(config.camera)
    tracker_config = TrackerConfig(max_features=config.filter.max_features)
    images = image_index(dataset)
    imu_ns, gyro_b, accel_b = read_imu(dataset)
    t_frames_s = np.array([t for t, _ in images]) * 1e-9
    t_imu_s = imu_ns * 1e-9
    t0_s, t_end_s = float(t_frames_s[0]), float(t_frames_s[-1])
    imu_rows = deque(np.flatnonzero((t_imu_s >= t0_s) & (t_imu_s <= t_end_s)))
    gyro_bias_b = _static_gyro_bias(t_imu_s, gyro_b, accel_b, t0_s, config.static_init)
    seq, frame_idx, state = 0, 0, None
    with Path(args.out).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(HEADER)
        writer.writerows(_meta_rows(dataset, config.camera, t0_s, t_end_s - t0_s))
        for k, (_, path) in enumerate(tqdm(images, desc="track", unit="frame")):
            t_s = float(t_frames_s[k])
            while imu_rows and t_imu_s[imu_rows[0]] < t_s:
                i = imu_rows.popleft()
                writer.writerow(_imu_row(float(t_imu_s[i]), t0_s, seq, gyro_b[i], accel_b[i]))
                seq += 1
            image = read_image(path)
            if state is None:
                state, tracks = initial_state(tracker_config, cam, image)
            else:
                R_b0b1 = gyro_rotation_b(t_imu_s, gyro_b, float(t_frames_s[k - 1]), t_s,
                                         gyro_bias_b)
                R_cp = camera_rotation(R_b0b1, config.camera.R_bc)
                state, tracks = track_frame(tracker_config, cam, state, image, R_cp)
            if len(tracks.ids):
                writer.writerows(_feature_rows(t_s, t0_s, seq, frame_idx, tracks))
                seq += 1
                frame_idx += 1
        for i in imu_rows:
            writer.writerow(_imu_row(float(t_imu_s[i]), t0_s, seq, gyro_b[i], accel_b[i]))
            seq += 1
    return 0
