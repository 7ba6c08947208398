"""Gradient-based noise tuning through the compiled replay, and ``msckf-jax tune``.

Losses of a `ReplayResult`, differentiable with respect to every `NoiseParams` leaf through
propagation, triangulation, projection and update:

* supervised, `trajectory_loss`: mean squared position error (m^2) against ground truth at the
  frame times, from a ground-truth start (no alignment), plus optionally a weighted squared
  orientation error (rad^2, ``4 (1 - <q, q_gt>^2)``, the squared angle to second order);
* self-supervised, `nll_loss`: negative log-likelihood per frame (nats) of the innovations
  over a support that no gate decides (the same features whatever the parameters, so losses
  compare across steps): every triangulated MSCKF feature (its projected innovation, each
  track once), the zero-velocity pseudo-measurement of every frame the host found still
  (a test that uses the noise: `tune` plans them again for the noise its factor search
  found, so that every start tunes over the same support);
  each ``0.5 (huber_cost(NIS) + log det S + dof log 2 pi)`` (`msckf_jax.core.update`), so a
  gated outlier costs in proportion to its norm and still has a gradient. Not the
  landmarks' frame-by-frame re-observations: a KLT track's error is not white over time, and
  on the real V1_01 tracks their innovations grew with the landmark's age (gated: 3 % of the
  first two observations, 24 % after 40 frames; 99th percentile NIS 2.6e4). Counted, they
  added +40 nats per frame at the datasheet noise, -24 at the IMU noise 10x and -54 at 100x
  (the rest: -49.4, -49.8, -48.0), driving the NLL to ever larger IMU noise (its minimum at
  about 100x, ATE 19x the datasheet's); `tune` from every value 10x ended at 8.8x the
  datasheet's ATE, from 0.1x at 33x. Without them: 2.8x and 1.8x. Either
  way the NLL's minimum on real tracks is not the ATE's, and the pixel noise is why: `tune`
  on the first two 10 s segments ends at the same point from 1x, 10x and 0.1x (the common
  factor undoes the start), mean segment ATE 1.9x the datasheet's, with the pixel noise at
  0.26x and the IMU noise 5-60x. With its pixel noise put back to the datasheet's, that
  point replays at 1.4x (1.1x at 1.5 px); with every other value put back instead, at
  122x. The projected innovations are small (their NIS per degree of freedom at 1 px: 0.14
  on full-length tracks), but the error that costs accuracy is not white noise. Against
  ground-truth poses (interpolated at the frames, EuRoC's extrinsic), each real track's
  residual after the fit of its point is 0.70 / 0.84 / 0.80 px RMS over its first 10 / 20 /
  30 frames, with a lag-1 autocorrelation of 0.70 / 0.87 / 0.90 and largest at the track's
  ends (white noise through the same fit: -0.15 / -0.07 / -0.04, level); the part common to
  a frame's tracks is 0.2 px RMS, the part tied to the image position at most 0.14 px. So
  each track drifts slowly on its own; the point absorbs part of the drift, and against
  estimated poses the rest looks more like pose error than like pixel noise, most likely
  why the NLL prefers a larger IMU noise and a smaller pixel noise. (A joint NLL of each
  frame's features, correlated through the clones, was within 0.2 nats per frame of this
  one and ended at the same pixel noise.) With that drift modelled, each track's error
  correlated over ``noise.tau_pixel`` frames (``filter.correlated_tracks``,
  `msckf_jax.core.update`), the innovations are far likelier and the NLL's minimum in the
  pixel noise moves to 1-1.5 px (the whole 30 s from the ground truth at the datasheet's IMU
  noise: -57.2 / -58.1 nats per frame at 1 / 1.5 px and 50 frames, replays 0.0154 / 0.0182
  m; white: -51.4 at 0.5 px, replay 0.435 m). Yet the NLL still prefers about 10x the
  datasheet's IMU noise (by 0.5 nats per frame; the replay 2x worse): from every value 10x,
  with ``tau_pixel`` started at 1 frame, `tune` ends at 0.0617 m on the whole tracks (3.7x
  the datasheet's; white, 0.0768 m, 4.5x), at 6.4 frames, 0.53 px and the IMU noise 6-16x.
  Counting the landmarks' re-observations too (differenced, as the filter fuses them):
  0.199 m held out.

The replay a loss differentiates runs the configuration with ``filter.gate: huber``
(`differentiable`): a feature beyond the 95 % quantile is down-weighted, not dropped, so the
trajectory depends continuously on the noise, and a filter that starts overconfident (every
feature gated by the hard gate, a constant to the gradient, and the filter lost) stays on
track and has a gradient. The tuned noise is evaluated and written for the configuration as it
is (its own gate). (A straight-through estimate instead, the hard gate's value with Huber's
derivative, was measured and dropped: from every value 0.1x on the real tracks the hard
filter is lost, and neither loss improved on its start in 60 steps.)

Start state and covariance: a replay starts from the ground-truth state at its first frame
(`prepared`; the filter's own static start without ground truth) with the initial covariance
of the ``init_sigma_*`` parameters, which are tuned with the rest (all 14 leaves by default).
Tuned from a ground-truth start they shrink toward that start's (zero) error; were they held
at the datasheet's, a larger process noise would compensate for the too-wide prior.

`tune` runs Adam on the log-parameters (positive by construction) with a cosine schedule, the
loss averaged over a batch of sequences (`lax.map`). One direction the gradient cannot see:
every noise and sigma value times a common factor leaves the Kalman gain unchanged, and only
the gate's decisions (constants to the gradient, or Huber weights where features reach the
quantile) depend on it (exactly so with no calibration state estimated: the calibration's
prior sigmas are not tuned, so with the clock offset estimated, the default, the factor
moves the loss a little, 3 % at 7x on 4 s of the real tracks). `tune` searches that factor
on the loss of the filter as configured, before Adam and around its result. `tune_tracks`
tunes on feature-track files, the last seconds of each held out and the rest tuned on whole
(long enough to see the drift a run accumulates) or in segments. The helpers
at the end (`cut`, `prepared`, `replay_ate`, `scaled`, `log_distance`) serve ``msckf-jax
tune-study`` and notebook 03.
"""

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from msckf_jax.config import Config, NoiseParams, default_config_path, load_config, with_filter
from msckf_jax.core.state import NavState
from msckf_jax.core.xla import jit
from msckf_jax.datasets.groundtruth import GroundTruth, load_groundtruth, poses
from msckf_jax.datasets.sequence import check_imu
from msckf_jax.datasets.tracks import TrackSequence, load_tracks
from msckf_jax.errors import InputError
from msckf_jax.pipeline.evaluation import associate, ate_rmse
from msckf_jax.pipeline.initialization import nav_state_at, start_state
from msckf_jax.pipeline.planning import imu_frame_times
from msckf_jax.pipeline.progress import progress_bar
from msckf_jax.pipeline.replay import (
    PaddedSequence,
    ReplayResult,
    prepare,
    replay,
    replay_program,
    slice_tracks,
    stack,
    stack_sequences,
)

SENSOR_NOISE = ("gyro_noise_density", "accel_noise_density", "gyro_drift_noise",
                "accel_bias_noise", "pixel_noise")
# every noise and sigma value: all but the correlation times
NOISE_AND_SIGMA = tuple(n for n in NoiseParams._fields if not n.startswith("tau"))


class Reference(NamedTuple):
    """Ground truth at the frame times of a `PaddedSequence`."""

    p_n: jnp.ndarray  # (T, 3) m
    q_nb: jnp.ndarray  # (T, 4) nearest ground-truth sample
    valid: jnp.ndarray  # (T,) bool, inside the ground truth and not across a gap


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
    """Robust negative log-likelihood of the innovations per frame (nats; `FrameReport.nll`:
    every triangulated feature, seen landmark and still frame, gated or not)."""
    return jnp.mean(result.reports.nll)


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


def differentiable(config: Config) -> Config:
    """``config`` as a loss replays it: ``filter.gate: huber`` (see the module docstring)."""
    return with_filter(config, gate="huber")


def loss_function(kind: str, config: Config, orientation_weight: float = 0.0,
                  as_configured: bool = False):
    """``(noise, data: LossData) -> loss`` of one replay; ``kind`` "ate" (the data need a
    ``ref``) or "nll"; of the `differentiable` filter, or with ``as_configured`` of the filter
    as configured (its own gate: the loss `tune` searches the common factor on). Cached: the
    same object for the same static settings."""
    if kind not in ("ate", "nll"):
        raise ValueError(f"unknown loss {kind!r}: expected 'ate' or 'nll'")
    program = replay_program(config if as_configured else differentiable(config))
    return _loss_function(kind, program, orientation_weight)


@functools.lru_cache(maxsize=16)
def _loss_function(kind: str, program, orientation_weight: float):
    if kind == "ate":
        return lambda noise, d: trajectory_loss(program(noise, d.padded, d.nav0), d.ref,
                                                orientation_weight)
    return lambda noise, d: nll_loss(program(noise, d.padded, d.nav0))


def batch_data(data: list[LossData]) -> LossData:
    """Sequences of one frame count stacked on a leading axis (widened to common IMU and
    update widths), for `tune`."""
    padded = stack_sequences([d.padded for d in data])
    return LossData(padded, stack([d.nav0 for d in data]),
                    None if data[0].ref is None else stack([d.ref for d in data]))


@functools.lru_cache(maxsize=16)
def _value_and_grad(loss, free: tuple):
    """Jitted value and gradient, in the log-parameters, of ``loss`` averaged over a batch
    (`batch_data`, one sequence after another: `lax.map`); the leaves where ``free`` is False
    are held (no gradient)."""
    def of_log(theta, batch):
        held = NoiseParams(*(x if f else jax.lax.stop_gradient(x) for x, f in zip(theta, free)))
        return _batch_mean(loss, from_log(held), batch)

    return jit(jax.value_and_grad(of_log))


def _batch_mean(loss, noise, batch: LossData):
    """``loss`` averaged over a batch (`batch_data`), one sequence after another."""
    return jnp.mean(jax.lax.map(lambda d: loss(noise, d), batch))


STEPS = 60  # the defaults of `tune` and ``msckf-jax tune``: from 10x and 0.1x off
LEARNING_RATE = 0.15
HELD_OUT_S = 10.0  # the last seconds of each file `tune_tracks` holds out
# the common factor on every tuned noise and sigma value, searched before Adam and around its
# result: the Kalman gain is the same under it, so the gradient sees it only through the gate
SEARCH_FACTORS = tuple(10.0 ** np.arange(-1.5, 1.51, 0.25))
REFINE_FACTORS = tuple(10.0 ** np.arange(-0.5, 0.51, 0.125))


@functools.lru_cache(maxsize=16)
def _batch_value(loss):
    """Jitted ``loss`` averaged over a batch (`batch_data`, `lax.map`)."""
    return jit(functools.partial(_batch_mean, loss))


def common_factor(loss, batch: LossData, noise: NoiseParams, names, factors):
    """``(value, factor, noise)``: of ``factors``, the one on the parameters ``names`` of
    ``noise`` with the lowest ``loss`` averaged over ``batch`` (non-finite values skipped;
    factor 1 if none is finite)."""
    best = (np.inf, 1.0, noise)
    value = _batch_value(loss)
    for factor in factors:
        candidate = scaled(noise, names, float(factor))
        v = float(value(candidate, batch))
        if np.isfinite(v) and v < best[0]:
            best = (v, float(factor), candidate)
    return best


class TuneResult(NamedTuple):
    """Outcome of `tune`."""

    noise: NoiseParams  # the tuned parameters
    losses: np.ndarray  # (steps,) loss at each step's parameters (before its update)
    best_loss: float  # the lowest of ``losses``
    factors: tuple[float, float] = (1.0, 1.0)  # common factors found before and after Adam
    adam_kept: bool = True  # False: the factor-searched start did better as configured


def tune(loss, data, noise0: NoiseParams, steps=STEPS, learning_rate=LEARNING_RATE, names=None,
         progress=False, search=None, prepare=None) -> TuneResult:
    """Minimize ``loss(noise, data)`` averaged over ``data`` (one `LossData`, or a list of
    them of one frame count) with Adam on the logs of the parameters in ``names`` (default:
    all), cosine-decayed learning rate (per step, in log units, to a tenth). Non-finite losses
    and gradients (a diverged replay) are skipped; Adam's result is the best parameters seen.

    ``search``: the same loss of the filter as configured (``loss_function(...,
    as_configured=True)``). Every noise and sigma value among ``names`` times one common
    factor leaves the Kalman gain as it is, so the gradient sees that direction only through
    the gate (and not at all where no feature is near it: from every value 10x, the ATE loss
    on the first 20 s of the real tracks, 60 steps: the whole 30 s replays at 1.67x the
    datasheet's ATE; with the search, 0.73x). With
    ``search`` that factor is searched instead: over `SEARCH_FACTORS` before Adam starts, and
    over `REFINE_FACTORS` around its result; of the two, the one with the lower ``search``
    loss is returned. (A start no common factor mends, the IMU values 10x and the pixel noise
    0.1x, was not recovered with or without it: the search found a factor that gates every
    feature, which scores well on short segments from a ground-truth start.)

    ``prepare``: ``noise -> data`` (of the shapes of ``data``), the sequences prepared again
    for the noise the search found, before Adam. The host plans each frame's still-frame
    candidates from the noise (`planning.planner_for`), so without it the support of the
    zero-velocity terms is the starting noise's: measured on the real tracks, 36 candidates
    in the first 10 s from every value 0.1x, 94 at the datasheet's and 95 from 10x, and the
    two starts, equal after the search, tuned over different losses.
    Compiled once per (loss, names, data shapes)."""
    batch = batch_data(_as_list(data))
    names = NoiseParams._fields if names is None else tuple(names)
    common = tuple(n for n in names if n in NOISE_AND_SIGMA)
    factors, adam_kept = (1.0, 1.0), True
    if search is not None:
        start_value, factor0, noise0 = common_factor(search, batch, noise0, common,
                                                     SEARCH_FACTORS)
        if prepare is not None:
            batch = batch_data(_as_list(prepare(noise0)))
            start_value = float(_batch_value(search)(noise0, batch))
    value_and_grad = _value_and_grad(loss, tuple(n in names for n in NoiseParams._fields))
    schedule = optax.cosine_decay_schedule(learning_rate, steps, alpha=0.1)
    opt = optax.adam(schedule)
    theta = to_log(NoiseParams(*(jnp.asarray(np.float64(x)) for x in noise0)))
    state = opt.init(theta)
    losses, best = [], (np.inf, theta)
    with progress_bar(steps, progress, unit="step") as bar:
        for _ in range(steps):
            value, grad = value_and_grad(theta, batch)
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
    if search is not None:
        end_value, factor1, noise = common_factor(search, batch, noise, common, REFINE_FACTORS)
        factors, adam_kept = (factor0, factor1), end_value <= start_value
        if not adam_kept:
            noise = noise0
    return TuneResult(noise, np.asarray(losses), best[0], factors, adam_kept)


def _as_list(data) -> list[LossData]:
    return [data] if isinstance(data, LossData) else list(data)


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


def mean_ate(noise, splits: list[Split], config: Config) -> float:
    """Mean over ``splits`` of `replay_ate` (m)."""
    return float(np.mean([replay_ate(noise, split, config) for split in splits]))


def cut(tracks: TrackSequence, frames: int) -> list[TrackSequence]:
    """``tracks`` cut into consecutive segments of ``frames`` frames (the rest dropped; all of
    them as one when shorter)."""
    t = tracks.frame_t
    n = min(frames, len(t))
    return [slice_tracks(tracks, t[k], t[k + n - 1]) for k in range(0, len(t) - n + 1, n)]


class TunedConfig(NamedTuple):
    """Outcome of `tune_tracks`."""

    config: Config  # the starting configuration with the tuned noise
    result: TuneResult
    ate: dict | None  # mean SE(3)-aligned ATE (m) of the train and held-out segments, before
    #                   and after ("train_before", ...); None without ground truth
    segments: tuple[int, int]  # segments tuned on, held out


def tune_tracks(tracks_paths, loss_kind: str, gt_paths=(), config_path=None, steps=STEPS,
                learning_rate=LEARNING_RATE, segment_s=0.0, held_out_s=HELD_OUT_S,
                progress=True) -> TunedConfig:
    """Tune the noise of ``config_path`` (default EuRoC) on feature-track files. With ground
    truth (one file per track file) the last ``held_out_s`` seconds of each file are held out
    and the rest is tuned on, in segments of ``segment_s`` seconds (0: as long as the shortest
    file's part allows, so one file is tuned on whole), each replayed from the ground truth at
    its first frame; the ATE of both parts is reported before and after. Without ground truth
    (NLL only): one file, replayed whole from the static start.

    Why long segments: the loss must see the drift the filter is judged on. From every value
    10x on the real V1_01 tracks, the ATE loss tuned on two 10 s segments made each 10 s
    segment better than the datasheet's noise (0.0054 / 0.0147 / 0.0156 m against 0.0079 /
    0.0182 / 0.0185, the last held out) and the whole 30 s worse (0.0229 m against 0.0169):
    it raised the gyro drift noise 22x, which a 10 s segment from the ground truth does not
    pay for. Tuned on the first 20 s whole (the default), the whole 30 s replays at 0.0123 m
    from 10x and 0.0100 m from 0.1x, the last 10 s held out at 0.0092 / 0.0095 m (the
    datasheet's: 0.0185 m). The NLL gains less: from 10x, 0.0364 m (on 10 s segments,
    0.0768)."""
    config = load_config(config_path or default_config_path())
    tracks = [load_tracks(path) for path in tracks_paths]
    for path, seq in zip(tracks_paths, tracks):
        check_imu(seq.imu(), str(path))
    if gt_paths and len(gt_paths) != len(tracks):
        raise InputError(f"{len(tracks)} track files but {len(gt_paths)} ground-truth files: "
                         "give one --gt per track file")
    loss = loss_function(loss_kind, config)
    search = loss_function(loss_kind, config, as_configured=True)
    if not gt_paths:
        if loss_kind == "ate":
            raise InputError("--loss ate needs ground truth (--gt)")
        if len(tracks) > 1:
            raise InputError("several track files need their ground truth (--gt), to start "
                             "each segment")
        imu = tracks[0].imu()
        t0 = float(imu_frame_times(tracks[0].frame_t, config)[0])

        def static_start(noise):
            noisy = dataclasses.replace(config, noise=noise)
            nav0 = start_state("static", imu, t0, None, None, noisy).nav
            return loss_data(prepare(tracks[0], noisy, nav0), nav0)

        result = tune(loss, static_start(config.noise), config.noise, steps, learning_rate,
                      progress=progress, search=search, prepare=static_start)
        return TunedConfig(dataclasses.replace(config, noise=result.noise), result, None, (1, 0))
    parts = [split_held_out(seq, held_out_s, path) for path, seq in zip(tracks_paths, tracks)]
    rate = 1.0 / float(np.median(np.diff(tracks[0].frame_t)))
    shortest = min(len(part.frame_t) for part, _ in parts)  # segments of one frame count
    frames = shortest if segment_s <= 0 else min(max(int(round(segment_s * rate)), 2), shortest)
    train, test = [], []  # (segment, its ground truth)
    for (part, rest), gt_path in zip(parts, gt_paths):
        gt = load_groundtruth(gt_path)
        train += [(piece, gt) for piece in cut(part, frames)]
        test += [] if rest is None else [(rest, gt)]

    def splits(pieces, noise):
        noisy = dataclasses.replace(config, noise=noise)
        return [prepared(piece, gt, noisy) for piece, gt in pieces]

    before = splits(train, config.noise)
    result = tune(loss, [s.data for s in before], config.noise, steps, learning_rate,
                  progress=progress, search=search,
                  prepare=lambda noise: [s.data for s in splits(train, noise)])
    tuned = dataclasses.replace(config, noise=result.noise)
    # each configuration replayed as `run` would: its sequences prepared with its own noise
    ate = {"train_before": mean_ate(config.noise, before, config),
           "train_after": mean_ate(result.noise, splits(train, result.noise), tuned)}
    if test:
        ate |= {"held_out_before": mean_ate(config.noise, splits(test, config.noise), config),
                "held_out_after": mean_ate(result.noise, splits(test, result.noise), tuned)}
    return TunedConfig(tuned, result, ate, (len(train), len(test)))


def split_held_out(tracks: TrackSequence, held_out_s: float, path="tracks"):
    """``(tuned on, held out)``: ``tracks`` before and from ``held_out_s`` seconds before their
    last frame (held out None for 0); InputError naming ``path`` when either part would have
    fewer than 2 frames."""
    t = tracks.frame_t
    if held_out_s <= 0:
        return tracks, None
    k = int(np.searchsorted(t, t[-1] - held_out_s))
    if k < 2 or len(t) - k < 2:
        raise InputError(f"{path}: {t[-1] - t[0]:.1f} s of frames, too short to hold out the "
                         f"last {held_out_s:g} s and tune on the rest; lower --held-out-s")
    return slice_tracks(tracks, t[0], t[k - 1]), slice_tracks(tracks, t[k], t[-1])


def scaled(noise: NoiseParams, names, factor: float) -> NoiseParams:
    """``noise`` with the parameters in ``names`` multiplied by ``factor``."""
    return noise._replace(**{n: factor * getattr(noise, n) for n in names})


def log_distance(noise: NoiseParams, truth: NoiseParams, names) -> float:
    """RMS over ``names`` of ``log10(noise / truth)`` (1.0: a factor of 10 off)."""
    return float(np.sqrt(np.mean([np.log10(getattr(noise, n) / getattr(truth, n)) ** 2
                                  for n in names])))
