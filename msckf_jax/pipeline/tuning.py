"""Gradient-based noise tuning through the compiled replay, and ``msckf-jax tune``.

Losses of a `ReplayResult` (both differentiable with respect to every `NoiseParams` leaf,
through propagation, triangulation, projection and update; masks and gating decisions are
booleans, hence constants to the gradient):

* supervised, `trajectory_loss`: mean squared position error (m^2) against ground truth at the
  frame times, from a ground-truth start (no alignment), plus optionally a weighted squared
  orientation error (rad^2, ``4 (1 - <q, q_gt>^2)``, the squared angle to second order);
* self-supervised, `nll_loss`: negative log-likelihood of the fused innovations,
  ``0.5 (NIS + log det S + dof log 2 pi)`` summed over the MSCKF features (their projected
  innovations) and the landmark observations, per frame (nats).

`tune` runs Adam on the log-parameters (positive by construction) with a cosine schedule.
`tune_tracks` tunes on a feature-track file. The helpers at the end (`prepared`, `replay_ate`,
`scaled`, `log_distance`) serve the tuning experiments of ``msckf-jax tune-study`` and
notebook 03: every replay there starts from the ground-truth state at its first frame.
"""

import dataclasses
import functools
import math
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from msckf_jax.config import Config, NoiseParams, default_config_path, load_config
from msckf_jax.core.state import NavState
from msckf_jax.datasets.groundtruth import GroundTruth, load_groundtruth, poses
from msckf_jax.datasets.sequence import check_imu
from msckf_jax.datasets.tracks import TrackSequence, load_tracks
from msckf_jax.errors import InputError
from msckf_jax.pipeline.evaluation import associate, ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at, start_state
from msckf_jax.pipeline.planning import imu_frame_times
from msckf_jax.pipeline.replay import PaddedSequence, ReplayResult, prepare, replay, replay_program

LOG_2PI = math.log(2.0 * math.pi)
SENSOR_NOISE = ("gyro_noise_density", "accel_noise_density", "gyro_drift_noise",
                "accel_bias_noise", "pixel_noise")


class Reference(NamedTuple):
    """Ground truth at the frame times of a `PaddedSequence`."""

    p_n: jnp.ndarray  # (T, 3) m
    q_nb: jnp.ndarray  # (T, 4) nearest ground-truth sample
    valid: jnp.ndarray  # (T,) bool, inside the ground truth and not across a gap


class TuneResult(NamedTuple):
    """Outcome of `tune`."""

    noise: NoiseParams  # the parameters of the lowest loss seen
    losses: np.ndarray  # (steps,) loss at each step's parameters (before its update)
    best_loss: float


def reference_at(gt: GroundTruth, t) -> Reference:
    """Ground-truth positions (interpolated) and orientations (nearest) at times ``t`` (s)."""
    t = np.asarray(t)
    p, ok = associate(t, gt.t, gt.p_n)
    j = np.clip(np.searchsorted(gt.t, t), 1, len(gt.t) - 1)
    j = np.where(np.abs(gt.t[j - 1] - t) < np.abs(gt.t[j] - t), j - 1, j)
    return Reference(jnp.asarray(p), jnp.asarray(gt.q_nb[j]), jnp.asarray(ok))


def trajectory_loss(result: ReplayResult, ref: Reference, orientation_weight=0.0):
    """Mean over the valid frames of ``|p - p_gt|^2`` (m^2) plus ``orientation_weight`` (m^2 /
    rad^2) times the squared orientation error."""
    dp2 = jnp.sum((result.p_n - ref.p_n) ** 2, axis=-1)
    dq2 = 4.0 * (1.0 - jnp.sum(result.q_nb * ref.q_nb, axis=-1) ** 2)
    per_frame = jnp.where(ref.valid, dp2 + orientation_weight * dq2, 0.0)
    return jnp.sum(per_frame) / jnp.maximum(jnp.sum(ref.valid), 1)


def nll_loss(result: ReplayResult):
    """Negative log-likelihood of the fused innovations (MSCKF features and landmark
    observations) per frame (nats)."""
    r = result.reports
    return 0.5 * jnp.mean(r.nis + r.logdet + r.dof * LOG_2PI
                          + r.slam_nis + r.slam_logdet + 2 * r.slam_used * LOG_2PI)


def to_log(noise: NoiseParams) -> NoiseParams:
    """Leaf-wise natural logarithm."""
    return jax.tree_util.tree_map(jnp.log, noise)


def from_log(theta: NoiseParams) -> NoiseParams:
    """Leaf-wise exponential, the inverse of `to_log`."""
    return jax.tree_util.tree_map(jnp.exp, theta)


class LossData(NamedTuple):
    """What a loss needs besides the noise: one prepared sequence (arguments of the compiled
    loss, so that new data of the same shapes reuses it)."""

    padded: PaddedSequence
    nav0: NavState
    ref: Reference | None = None  # ground truth at the frames ("ate" only)


def loss_data(padded: PaddedSequence, nav0: NavState, gt: GroundTruth | None = None):
    """`LossData` of a prepared sequence, with the ground truth at its frames if given."""
    return LossData(padded, nav0, None if gt is None else reference_at(gt, np.asarray(padded.t)))


def loss_function(kind: str, config: Config, orientation_weight: float = 0.0):
    """``(noise, data: LossData) -> loss`` of one replay; ``kind`` "ate" (the data need a
    ``ref``) or "nll". Cached: the same object for the same static settings."""
    if kind not in ("ate", "nll"):
        raise ValueError(f"unknown loss {kind!r}: expected 'ate' or 'nll'")
    return _loss_function(kind, replay_program(config), orientation_weight)


@functools.lru_cache(maxsize=16)
def _loss_function(kind: str, program, orientation_weight: float):
    if kind == "ate":
        return lambda noise, d: trajectory_loss(program(noise, d.padded, d.nav0), d.ref,
                                                orientation_weight)
    return lambda noise, d: nll_loss(program(noise, d.padded, d.nav0))


@functools.lru_cache(maxsize=16)
def _value_and_grad(loss, free: tuple):
    """Jitted value and gradient of ``loss`` in the log-parameters; the leaves where ``free``
    is False are held (no gradient)."""
    def of_log(theta, data):
        held = NoiseParams(*(x if f else jax.lax.stop_gradient(x) for x, f in zip(theta, free)))
        return loss(from_log(held), data)

    return jax.jit(jax.value_and_grad(of_log))


def tune(loss, data, noise0: NoiseParams, steps=100, learning_rate=0.05, names=None,
         progress=False) -> TuneResult:
    """Minimize ``loss(noise, data)`` with Adam on the logs of the parameters in ``names``
    (default: all), cosine-decayed learning rate (per step, in log units). Non-finite losses
    and gradients (a diverged replay) are skipped. Returns the best parameters seen. Compiled
    once per (loss, names, data shapes)."""
    names = NoiseParams._fields if names is None else tuple(names)
    value_and_grad = _value_and_grad(loss, tuple(n in names for n in NoiseParams._fields))
    schedule = optax.cosine_decay_schedule(learning_rate, steps, alpha=0.1)
    opt = optax.adam(schedule)
    theta = to_log(NoiseParams(*(jnp.asarray(np.float64(x)) for x in noise0)))
    state = opt.init(theta)
    losses, best = [], (np.inf, theta)
    with tqdm(total=steps, unit="step", disable=not progress, file=sys.stderr) as bar:
        for _ in range(steps):
            value, grad = value_and_grad(theta, data)
            value = float(value)
            losses.append(value)
            finite = np.isfinite(value) and all(np.all(np.isfinite(g))
                                                for g in jax.tree_util.tree_leaves(grad))
            if finite and value < best[0]:
                best = (value, theta)
            if finite:
                update, state = opt.update(grad, state)
                theta = optax.apply_updates(theta, update)
            bar.set_postfix(loss=f"{value:.5g}")
            bar.update()
    noise = NoiseParams(*(float(x) for x in from_log(best[1])))
    return TuneResult(noise, np.asarray(losses), best[0])


class TunedConfig(NamedTuple):
    """Outcome of `tune_tracks`."""

    config: Config  # the starting configuration with the tuned noise
    result: TuneResult


def tune_tracks(tracks_path, loss_kind: str, gt_path=None, config_path=None, steps=100,
                learning_rate=0.05, progress=True) -> TunedConfig:
    """Tune the noise of ``config_path`` (default EuRoC) on a feature-track file. The start is
    the ground truth at the first frame when ``gt_path`` is given, else static."""
    config = load_config(config_path or default_config_path())
    tracks = load_tracks(tracks_path)
    imu = check_imu(tracks.imu(), str(tracks_path))
    gt = load_groundtruth(gt_path) if gt_path else None
    if loss_kind == "ate" and gt is None:
        raise InputError("--loss ate needs ground truth (--gt)")
    init = "gt" if gt is not None else "static"
    nav0 = start_state(init, imu, float(imu_frame_times(tracks.frame_t, config)[0]), gt,
                       gt_path, config).nav
    data = loss_data(prepare(tracks, config, nav0), nav0, gt)
    result = tune(loss_function(loss_kind, config), data, config.noise, steps, learning_rate,
                  progress=progress)
    return TunedConfig(dataclasses.replace(config, noise=result.noise), result)


class Split(NamedTuple):
    """One sequence prepared for tuning or evaluation, with its ground truth."""

    data: LossData
    gt: GroundTruth


def prepared(tracks: TrackSequence, gt: GroundTruth, config: Config) -> Split:
    """``tracks`` from the ground-truth state at their first frame, with the ground truth."""
    nav0 = nav_state_at(gt, float(imu_frame_times(tracks.frame_t, config)[0]))
    return Split(loss_data(prepare(tracks, config, nav0), nav0, gt), gt)


def replay_ate(noise, split: Split, config: Config) -> float:
    """SE(3)-aligned ATE RMSE (m) of one replay with ``noise``; inf if it diverged."""
    out = replay(noise, split.data.padded, split.data.nav0, config)
    p_n = np.asarray(out.p_n)
    if not np.all(np.isfinite(p_n)):
        return float("inf")
    return ate_rmse(poses(np.asarray(split.data.padded.t), p_n, np.asarray(out.q_nb)), split.gt)


def scaled(noise: NoiseParams, names, factor: float) -> NoiseParams:
    """``noise`` with the parameters in ``names`` multiplied by ``factor``."""
    return noise._replace(**{n: factor * getattr(noise, n) for n in names})


def log_distance(noise: NoiseParams, truth: NoiseParams, names) -> float:
    """RMS over ``names`` of ``log10(noise / truth)`` (1.0: a factor of 10 off)."""
    return float(np.sqrt(np.mean([np.log10(getattr(noise, n) / getattr(truth, n)) ** 2
                                  for n in names])))
