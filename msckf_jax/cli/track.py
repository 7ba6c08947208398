"""``msckf-jax track DATASET [--config FILE] --out TRACKS.csv``: run the KLT frontend on an
EuRoC ASL folder and write the feature-track CSV that ``msckf-jax replay`` reads.

The CSV (`msckf_jax.datasets.tracks.write_tracks`) holds the IMU between the first and last
image and the undistorted normalized cam0 observations; ``frame_idx`` counts the frames written
(frames without features are skipped). The gyro
rotation between frames is bias-corrected with the mean rate of the first
``static_init.duration_s`` when the IMU is still then (as the filter's static initialization).
"""

from pathlib import Path

import numpy as np

from msckf_jax.config import default_config_path, load_config
from msckf_jax.core.camera import camera_from_config
from msckf_jax.datasets.euroc import image_index, read_image, read_imu
from msckf_jax.datasets.files import ns_to_s
from msckf_jax.datasets.tracks import TrackSequence, write_tracks
from msckf_jax.errors import NotStillError
from msckf_jax.frontend.prediction import camera_rotation, gyro_rotation_b
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame
from msckf_jax.pipeline.initialization import static_initialize
from msckf_jax.pipeline.progress import progress_bar


def add_parser(subparsers) -> None:
    """Register the ``track`` command on an ``argparse`` subparsers object."""
    parser = subparsers.add_parser("track", help="track features in an EuRoC ASL folder")
    parser.add_argument("dataset", help="EuRoC ASL folder (containing mav0/)")
    parser.add_argument("--config", help="configuration YAML (default: the shipped EuRoC one)")
    parser.add_argument("--out", required=True, help="feature-track CSV to write")
    parser.set_defaults(func=run)


def _meta(dataset: Path, camera, t0_s: float, duration_s: float) -> dict:
    fu, fv, cu, cv = camera.intrinsics
    return {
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
    t_frames_s = ns_to_s([t for t, _ in images])
    t_imu_s = ns_to_s(imu_ns)
    t0_s, t_end_s = float(t_frames_s[0]), float(t_frames_s[-1])
    in_span = (t_imu_s >= t0_s) & (t_imu_s <= t_end_s)
    gyro_bias_b = _static_gyro_bias(t_imu_s, gyro_b, accel_b, t0_s, config.static_init)
    state, frame_t, obs_frame, obs_id, obs_xy = None, [], [], [], []
    with progress_bar(len(images)) as bar:
        for k, (_, path) in enumerate(images):
            t_s = float(t_frames_s[k])
            image = read_image(path)
            if state is None:
                state, tracks = initial_state(tracker_config, cam, image)
            else:
                R_b0b1 = gyro_rotation_b(t_imu_s, gyro_b, float(t_frames_s[k - 1]), t_s,
                                         gyro_bias_b)
                R_cp = camera_rotation(R_b0b1, config.camera.R_bc)
                state, tracks = track_frame(tracker_config, cam, state, image, R_cp)
            if len(tracks.ids):
                obs_frame.append(np.full(len(tracks.ids), len(frame_t)))
                obs_id.append(np.asarray(tracks.ids))
                obs_xy.append(np.asarray(tracks.xy_n))
                frame_t.append(t_s)
            bar.update()
    sequence = TrackSequence(
        t_imu_s[in_span], gyro_b[in_span], accel_b[in_span], np.asarray(frame_t),
        np.concatenate(obs_frame), np.concatenate(obs_id), np.concatenate(obs_xy), {})
    write_tracks(args.out, sequence, _meta(dataset, config.camera, t0_s, t_end_s - t0_s))
    return 0
