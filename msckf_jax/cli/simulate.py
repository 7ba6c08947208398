"""``msckf-jax simulate``: write a simulated sequence (feature tracks or images) and its truth."""

import argparse
import sys
from pathlib import Path

from msckf_jax.config import default_config_path, load_config
from msckf_jax.datasets.euroc import EurocSequence
from msckf_jax.sim.render import make_scene, write_asl
from msckf_jax.sim.sequence import room_box, simulate
from msckf_jax.sim.trajectory import GENERATED, named_trajectory
from msckf_jax.sim.writers import write_groundtruth_csv, write_tracks_csv


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``simulate`` subcommand to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "simulate",
        help="simulate a visual-inertial sequence",
        description="Write groundtruth.csv (EuRoC format, at the camera times) and, with --mode "
        "features, tracks.csv (feature-track CSV) or, with --mode images, an EuRoC ASL folder "
        "mav0/ of rendered images (and, with --bag, the same as the ROS1 bag sim.bag), for a "
        "trajectory fitted to ground truth or generated.",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument("--trajectory", default="figure8",
                   help=f"ground-truth file (EuRoC csv or TUM) or one of {', '.join(GENERATED)}")
    p.add_argument("--duration", type=float, default=60.0, help="seconds (default 60)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mode", choices=("features", "images"), default="features")
    p.add_argument("--config", type=Path, default=default_config_path(),
                   help="msckf_jax YAML config: camera, IMU rate and noise (default: EuRoC)")
    p.add_argument("--camera-rate", type=float, default=20.0, help="Hz (default 20)")
    p.add_argument("--pixel-noise", type=float, default=None,
                   help="px (default: the config's noise.pixel_noise)")
    p.add_argument("--outlier-rate", type=float, default=0.0,
                   help="fraction of observations replaced by random points")
    p.add_argument("--noiseless", action="store_true", help="no IMU or pixel noise")
    p.add_argument("--bag", action="store_true",
                   help="with --mode images, also write the ASL folder as the ROS1 bag sim.bag "
                   "(the config's topics; replaced when present)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Run ``simulate`` with parsed ``args``; returns the exit status."""
    if args.bag and args.mode != "images":
        print("simulate: --bag needs --mode images", file=sys.stderr)
        return 2
    config = load_config(args.config)
    traj = named_trajectory(args.trajectory, args.duration, config.camera.R_bc)
    sim = simulate(
        traj, config, seed=args.seed, duration_s=args.duration, camera_rate_hz=args.camera_rate,
        pixel_noise_px=args.pixel_noise, outlier_rate=args.outlier_rate,
        noiseless=args.noiseless,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    write_groundtruth_csv(args.out / "groundtruth.csv", sim.truth, sim.epoch_ns)
    if args.mode == "images":
        scene = make_scene(args.seed, *room_box(traj))
        write_asl(args.out, scene, traj, sim.imu, sim.tracks.t, config.camera, sim.epoch_ns,
                  rng=args.seed, noise_std=0.0 if args.noiseless else 0.01)
        print(f"simulate: {len(sim.tracks.t)} images, {len(sim.imu.t)} IMU samples "
              f"-> {args.out / 'mav0'}")
        if args.bag:
            from msckf_jax.datasets.bags import write_ros1_bag  # rosbags: only for --bag

            bag = args.out / "sim.bag"
            bag.unlink(missing_ok=True)
            write_ros1_bag(bag, EurocSequence(args.out), config.topics)
            print(f"simulate: ROS1 bag ({config.topics.imu}, {config.topics.image}) -> {bag}")
        return 0
    write_tracks_csv(args.out / "tracks.csv", sim, config.camera)
    print(f"simulate: {len(sim.tracks.t)} frames, {len(sim.imu.t)} IMU samples, "
          f"{len(sim.tracks.obs_id)} observations of {len(sim.tracks.track_landmark)} tracks "
          f"-> {args.out}")
    return 0
