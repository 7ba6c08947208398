"""``msckf-jax tune-study``: does gradient tuning recover the noise? Two experiments.

* Simulated, true noise known (``config.noise``): the sensor noise parameters start a factor
  of 10 off (both directions); tune on one flight, report the ATE on another flight of the
  same trajectory (new noise draws) against the ATE with the true parameters, and the RMS
  log10 distance of the parameters to the truth before and after.
* Real EuRoC V1_01 tracks (shipped): tune on the first ``split_s`` seconds from the
  datasheet parameters, report the ATE of the rest before and after.

Every replay starts from the ground-truth state at its first frame; ATE is SE(3)-aligned.
"""

import argparse
import sys

from msckf_jax.config import Config, NoiseParams, default_config_path, load_config
from msckf_jax.datasets import DEMO_GT, DEMO_TRACKS
from msckf_jax.datasets.groundtruth import load_groundtruth
from msckf_jax.datasets.tracks import load_tracks
from msckf_jax.pipeline.replay import slice_tracks
from msckf_jax.pipeline.tuning import (
    SENSOR_NOISE,
    log_distance,
    loss_function,
    prepared,
    replay_ate,
    scaled,
    tune,
)
from msckf_jax.sim import sequence, trajectory


def simulated_recovery(config: Config, factors=(10.0, 0.1), duration_s=15.0, steps=30,
                       learning_rate=0.2, losses=("ate", "nll"), progress=False) -> list[dict]:
    """The simulated experiment: one row per (loss, factor)."""
    traj = trajectory.figure_eight(max(duration_s, 20.0), R_bc=config.camera.R_bc)
    train, test = (prepared(sequence.track_sequence(sim), sim.truth, config)
                   for sim in (sequence.simulate(traj, config, seed=s, duration_s=duration_s,
                                                 prior_biases=True) for s in (21, 22)))
    truth = config.noise
    ate_true = replay_ate(truth, test, config)
    rows = []
    for kind in losses:
        loss = loss_function(kind, config)
        for factor in factors:
            start = scaled(truth, SENSOR_NOISE, factor)
            result = tune(loss, train.data, start, steps, learning_rate, SENSOR_NOISE, progress)
            rows.append({
                "loss": kind, "factor": factor, "ate_true_m": ate_true,
                "ate_start_m": replay_ate(start, test, config),
                "ate_tuned_m": replay_ate(result.noise, test, config),
                "log10_off_start": log_distance(start, truth, SENSOR_NOISE),
                "log10_off_tuned": log_distance(result.noise, truth, SENSOR_NOISE),
                "loss_start": float(result.losses[0]), "loss_best": result.best_loss,
                "tuned": result.noise,
            })
    return rows


def real_split(config: Config, split_s=15.0, steps=30, learning_rate=0.05,
               losses=("ate", "nll"), progress=False) -> list[dict]:
    """The real experiment on the shipped V1_01 tracks: one row per loss."""
    tracks = load_tracks(DEMO_TRACKS)
    gt = load_groundtruth(DEMO_GT)
    t0, t1 = float(tracks.frame_t[0]), float(tracks.frame_t[-1])
    train = prepared(slice_tracks(tracks, t0, t0 + split_s), gt, config)
    test = prepared(slice_tracks(tracks, t0 + split_s, t1), gt, config)
    datasheet = config.noise
    ate_before = replay_ate(datasheet, test, config)
    rows = []
    for kind in losses:
        result = tune(loss_function(kind, config), train.data, datasheet, steps, learning_rate,
                      SENSOR_NOISE, progress)
        rows.append({"loss": kind, "ate_datasheet_m": ate_before,
                     "ate_tuned_m": replay_ate(result.noise, test, config),
                     "train_ate_datasheet_m": replay_ate(datasheet, train, config),
                     "train_ate_tuned_m": replay_ate(result.noise, train, config),
                     "loss_start": float(result.losses[0]), "loss_best": result.best_loss,
                     "tuned": result.noise})
    return rows


def _parameters(noise: NoiseParams) -> str:
    return ", ".join(f"{n} {getattr(noise, n):.3g}" for n in SENSOR_NOISE)


def report(sim_rows, real_rows, truth: NoiseParams) -> str:
    """Both experiments as Markdown tables."""
    lines = ["Simulated (true parameters: " + _parameters(truth) + ")", "",
             "| loss | start | ATE true (m) | ATE start (m) | ATE tuned (m) | tuned / true | "
             "log10 off start | log10 off tuned |", "|---|---|---|---|---|---|---|---|"]
    for r in sim_rows:
        lines.append(f"| {r['loss']} | x{r['factor']:g} | {r['ate_true_m']:.4f} | "
                     f"{r['ate_start_m']:.4f} | {r['ate_tuned_m']:.4f} | "
                     f"{r['ate_tuned_m'] / r['ate_true_m']:.3f} | {r['log10_off_start']:.2f} | "
                     f"{r['log10_off_tuned']:.2f} |")
    lines += ["", "Real V1_01 (tune on the first part, ATE on the rest)", "",
              "| loss | ATE datasheet (m) | ATE tuned (m) | train ATE datasheet (m) | "
              "train ATE tuned (m) |", "|---|---|---|---|---|"]
    for r in real_rows:
        lines.append(f"| {r['loss']} | {r['ate_datasheet_m']:.4f} | {r['ate_tuned_m']:.4f} | "
                     f"{r['train_ate_datasheet_m']:.4f} | {r['train_ate_tuned_m']:.4f} |")
    lines.append("")
    for r in sim_rows:
        lines.append(f"- sim {r['loss']} x{r['factor']:g} tuned: {_parameters(r['tuned'])}")
    for r in real_rows:
        lines.append(f"- real {r['loss']} tuned: {_parameters(r['tuned'])}")
    return "\n".join(lines) + "\n"


def add_parser(subparsers) -> None:
    """Register ``msckf-jax tune-study``."""
    p = subparsers.add_parser("tune-study", help="tuning from 10x-wrong noise (simulated) and "
                                                 "train/test tuning on the real tracks")
    p.add_argument("--steps", type=int, default=30, help="Adam steps per tuning (default 30)")
    p.add_argument("--lr", type=float, default=0.2,
                   help="simulated: initial learning rate (log units, default 0.2)")
    p.add_argument("--real-lr", type=float, default=0.05,
                   help="real tracks, starting near the optimum: initial learning rate "
                        "(default 0.05)")
    p.add_argument("--sim-seconds", type=float, default=15.0, help="simulated flight length")
    p.add_argument("--split", type=float, default=15.0, help="real tracks: seconds to tune on")
    p.add_argument("--out", help="also write the tables to this Markdown file")
    p.set_defaults(func=_run_study)


def _run_study(args: argparse.Namespace) -> int:
    config = load_config(default_config_path())
    sim_rows = simulated_recovery(config, duration_s=args.sim_seconds, steps=args.steps,
                                  learning_rate=args.lr, progress=True)
    real_rows = real_split(config, args.split, args.steps, args.real_lr, progress=True)
    text = report(sim_rows, real_rows, config.noise)
    sys.stdout.write(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    return 0
