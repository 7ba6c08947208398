"""The filter over a sequence of frames on the host: propagate, observe, update, with
divergence detection and reset; and the online frontend hand-off (each image tracked with the
filter's predicted rotation)."""

import enum
import functools
import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.config import Config, FilterConfig
from msckf_jax.core.camera import camera_from_config
from msckf_jax.core.filter import Filter, make_filter
from msckf_jax.core.geometry import quat_to_rot
from msckf_jax.core.slam import landmark_positions
from msckf_jax.core.state import (
    CORE_DIM,
    IMU_DIM,
    POS,
    Calibration,
    FilterState,
    FrameReport,
    NavState,
    calibration_sigma,
    empty_report,
    float64_array,
)
from msckf_jax.datasets.sequence import ImuSamples, Sequence, prefetched
from msckf_jax.datasets.tracks import TrackSequence
from msckf_jax.errors import InputError
from msckf_jax.frontend.prediction import camera_rotation, camera_translation, gyro_rotation_b
from msckf_jax.frontend.tracker import (
    PreparedImage,
    TrackerConfig,
    initial_state,
    prepare_image,
    track_frame,
)
from msckf_jax.pipeline.compilation import stored
from msckf_jax.pipeline.planning import (
    frame_chunk_width,
    frame_chunks,
    frames_by_index,
    gyro_at,
    imu_around,
    imu_frame_times,
    imu_gaps,
    imu_window,
    planner_for,
)


class RunResult(NamedTuple):
    """Per-frame output of a run."""

    t: np.ndarray  # (Nf,) s
    p_n: np.ndarray  # (Nf, 3) m
    q_nb: np.ndarray  # (Nf, 4)
    v_n: np.ndarray  # (Nf, 3)
    P_imu: np.ndarray  # (Nf, 15, 15) covariance of the IMU error state
    landmarks_n: np.ndarray  # (Nf, L, 3) m, each landmark slot's point after the frame (NaN: empty)
    reports: FrameReport  # stacked per frame
    calib: Calibration  # stacked per frame: the camera-IMU calibration estimate
    calib_sigma: np.ndarray  # (Nf, 7) its std: rotation (rad), translation (m), offset (s)
    too_short: int  # due features not used: too few observations
    over_capacity: int  # due features dropped: over a frame's update capacity, and lost
    resets: int  # times the filter diverged and was reset
    imu_restarts: int  # times an IMU gap over imu.max_bridge_s restarted the filter
    wall_s: float  # s, wall time of the loop
    waiting_s: float  # s of it the filter waited for ``observe`` (the frontend's thread)


class Divergence(enum.Enum):
    """Why the filter diverged; each kind says where the reset restarts from."""

    NON_FINITE = "non-finite state"
    POSITION_SIGMA = "position std over filter.divergence_max_sigma"
    ALL_GATED = "frames in a row rejected every feature"

    @property
    def restart_from_previous_frame(self) -> bool:
        """Restart from the last frame's estimate (this frame's is unusable), else from this
        frame's."""
        return self is Divergence.NON_FINITE


class Diverged(NamedTuple):
    """A divergence and its message."""

    kind: Divergence
    message: str


def divergence(nav: NavState, P_imu, gated_streak: int, fcfg: FilterConfig) -> Diverged | None:
    """Whether the filter has diverged: a non-finite state, a position std over
    ``divergence_max_sigma``, or ``divergence_gated_frames`` frames in a row that gated every
    triangulated feature; None when it has not."""
    if not all(np.all(np.isfinite(x)) for x in (*nav, P_imu)):
        return Diverged(Divergence.NON_FINITE, "non-finite state")
    sigma = float(np.sqrt(np.max(np.diag(P_imu)[POS])))
    if sigma > fcfg.divergence_max_sigma:
        return Diverged(Divergence.POSITION_SIGMA,
                        f"position std {sigma:.1f} m over filter.divergence_max_sigma")
    if gated_streak >= fcfg.divergence_gated_frames:
        return Diverged(Divergence.ALL_GATED,
                        f"{gated_streak} frames in a row rejected every feature")
    return None


def run_tracks(tracks: TrackSequence, config: Config, nav0: NavState, noise=None,
               progress=None) -> RunResult:
    """Run the filter from ``nav0`` over the pre-tracked frames at or after ``nav0.t``."""
    frames = frames_by_index(tracks)
    return run_frames(imu_frame_times(tracks.frame_t, config), tracks.imu(),
                      lambda k, nav: frames[k], config, nav0, noise, progress)


def run_frames(frame_t, imu: ImuSamples, observe, config: Config, nav0: NavState, noise=None,
               progress=None, warn=None, time_offset_s: float | None = None) -> RunResult:
    """The filter from ``nav0`` over the frames at ``frame_t`` (s, on the IMU clock:
    `imu_frame_times`) at or after ``nav0.t``.

    ``observe(k, nav) -> (ids, xy)``: the features of frame ``k``, given an estimate the host
    has read back (`NavState`, for the motion prediction's gyro drift, attitude and velocity:
    that of frame ``k - 3``, or the last before). Frame ``k + 1`` is observed on a thread of
    its own while this one propagates and updates frame ``k`` (OpenCV and XLA release the
    GIL), one frame at a time and in order. Frame ``k`` is read back (its divergence check,
    its outputs) once frame ``k + 1`` is dispatched, so that the host prepares a frame while
    XLA computes the one before (on the real tracks the host had waited 1.7 ms per frame for
    the result); the frame dispatched after one that diverged is computed again, from the
    reset. The result does not depend on the timing. ``progress(t, nav)`` is called once per
    frame with its estimate;
    ``warn(message)`` when the filter diverges and is reset (re-initialized at its last finite
    estimate with the initial covariance and an empty window), and at each IMU gap over
    ``imu.max_gap_s``: one up to ``imu.max_bridge_s`` is propagated across (the covariance
    grows with it), after a longer one the filter restarts from its last estimate (the frames
    inside the gap are skipped). ``time_offset_s`` (s): the camera-IMU clock offset to start
    (and reset) from, where the start found one (a dynamic initialization), else the
    configured one; ``frame_t`` stays on the configured offset's clock (the filter moves each
    clone over the difference).
    """
    noise = jax.device_put(config.noise if noise is None else noise)  # once, not per call
    fcfg = config.filter
    filt = make_filter(config)
    key = repr((config.camera, config.imu, config.calibration, fcfg))  # what filt closes over
    init, step, output = (stored(f, key) for f in (filt.init, filt.propagate, frame_output))
    frame = stored(frame_program(filt), key, donate=(0,))  # the state: updated in place
    width = frame_chunk_width(frame_t, imu, fcfg.max_imu_per_frame)
    start_offset = None if time_offset_s is None else float64_array(time_offset_s)

    def fresh(nav):
        """The initial state at ``nav``: initial covariance, empty window, the start's
        calibration (no host-side JAX operation: each would be a program to load)."""
        state = init(nav, noise, None, gyro_at(imu, float(nav.t)))
        if start_offset is None:
            return state
        return state._replace(calib=state.calib._replace(time_offset_s=start_offset))

    state, plans = fresh(nav0), planner_for(config)
    readback = jax.eval_shape(lambda s: (frame_output(s), empty_report()), state)
    first = int(np.searchsorted(frame_t, float(nav0.t) - 1e-9))
    log = _FrameLog(fcfg, read_back(nav0), progress)
    t_now = float(nav0.t)
    gaps = [g for g in imu_gaps(imu, config.imu.max_gap_s) if g[0] >= t_now]
    warn = warn or warn_stderr

    def chunks(t0, t1, last_width=None):
        return frame_chunks(imu, t0, max(t1, t0), fcfg.max_imu_per_frame, trim=True,
                            max_gap_s=config.imu.max_gap_s, last_width=last_width)

    def propagated(state, chunk_list):
        for chunk in chunk_list:
            state = step(state, chunk, noise)
        return state

    def dispatch(state, plans, t0, t1, features):
        """The frame at ``t1`` propagated from ``t0`` (at the start: not at all) and updated,
        in one program (the intervals a frame chunk does not hold, before it, in programs of
        their own): its state (``state`` is consumed), and what `settle` reads back of it
        (not waited for)."""
        plan, stats = plans.plan(*features, imu_window(imu, t1, fcfg.zupt_window_s))
        *leading, last = chunks(t0, t1, width)
        state, outputs = frame(propagated(state, leading), last, plan, noise)
        return state, (outputs, stats)

    def settle(pending):
        """Read back and record a dispatched frame; on a divergence, the reset (state and
        planner) to go on from, else None."""
        k, t_frame, (outputs, stats) = pending
        (nav, P_core, points, calib_now), report = unpacked(np.asarray(outputs), readback)
        diverged = log.check(nav, P_core, report, stats)
        reset = None
        if diverged is not None:
            restart = log.good_nav if diverged.kind.restart_from_previous_frame else nav
            warn(f"filter diverged at frame {k} (t = {t_frame:.3f} s): {diverged.message}; "
                 "reset")
            reset = fresh(restart), planner_for(config)
            nav, P_core, _, calib_now = read_back(output(reset[0]))
        log.keep(t_frame, nav, P_core, points, calib_now, report)
        return reset

    def warm_up(state):
        """The read-back of a reset compiled on a thread while the first frame's program
        compiles (its result is not used; errors are the loop's to raise)."""
        output(state)

    pending = None  # (k, t, handles) of the frame dispatched last, not yet read back
    start = time.perf_counter()
    with ThreadPoolExecutor(1, thread_name_prefix="msckf-jax-warm-up") as warming, \
            ObserveAhead(observe) as frontend:
        warming.submit(warm_up, fresh(nav0))  # its own: the first frame consumes ``state``
        for k in range(first, len(frame_t)):
            t_frame = float(frame_t[k])
            if pending is not None and ((gaps and gaps[0][0] < t_frame)
                                        or t_frame > imu.t[-1]):
                state, plans = settle(pending) or (state, plans)
                pending = None
            while gaps and gaps[0][0] < t_frame:
                (t_gap, t_end), gaps = gaps[0], gaps[1:]
                if t_end - t_gap <= config.imu.max_bridge_s:
                    warn(f"IMU gap of {t_end - t_gap:.3f} s after t = {t_gap:.3f} s: propagated "
                         "across it")
                    continue
                warn(f"IMU gap of {t_end - t_gap:.3f} s after t = {t_gap:.3f} s, over "
                     f"imu.max_bridge_s = {config.imu.max_bridge_s} s: the filter restarts "
                     "after it")
                nav = jax.device_get(propagated(state, chunks(t_now, t_gap)).nav)
                state = init(nav._replace(t=t_end), noise, state.calib, gyro_at(imu, t_end))
                plans, log.gated_streak = planner_for(config), 0
                t_now, log.restarts = t_end, log.restarts + 1
            if t_frame < t_now:
                continue  # inside a gap the filter restarted after
            if t_frame > imu.t[-1]:
                warn(f"{len(frame_t) - k} frames after the last IMU sample (t = {imu.t[-1]:.3f} s) "
                     "skipped")
                break
            features = frontend(k, log.good_nav)
            if k + 1 < len(frame_t) and frame_t[k + 1] <= imu.t[-1]:
                frontend.submit(k + 1, log.good_nav)  # tracked while frame k updates
            dispatched = dispatch(state, plans, t_now, t_frame, features)
            if pending is not None:
                reset = settle(pending)
                if reset is not None:  # frame k again, from the reset
                    dispatched = dispatch(*reset, t_now, t_frame, features)
                    plans = reset[1]
            state, handles = dispatched
            pending, t_now = (k, t_frame, handles), t_frame
        if pending is not None:
            settle(pending)
    return log.result(time.perf_counter() - start, frontend.waiting_s)


def read_back(tree):
    """``tree``'s arrays on the host, as numpy copies: the arrays `jax.device_get` returns hold
    XLA's buffers, which a log of them kept allocated (a 60 s run's memory grew 44 MiB over
    the run instead of 14)."""
    return jax.tree.map(np.array, jax.device_get(tree))


class _FrameLog:
    """What `run_frames` keeps of each frame it reads back, the divergence check and the
    counters."""

    def __init__(self, fcfg: FilterConfig, nav0: NavState, progress):
        self.fcfg, self.progress = fcfg, progress
        self.good_nav = nav0  # the estimate of the last frame kept (host arrays)
        self.frames: list = []  # (t, nav, P_imu, points, report, calib, calib_sigma) per frame
        self.too_short = self.over_capacity = self.resets = self.restarts = 0
        self.gated_streak = 0

    def check(self, nav: NavState, P_core, report: FrameReport, stats) -> Diverged | None:
        """Count a frame read back; its divergence, if it diverged."""
        self.too_short += stats.too_short
        self.over_capacity += stats.over_capacity
        fused = report.used > 0 or report.slam_used > 0
        self.gated_streak = 0 if fused else self.gated_streak + int(report.gated > 0)
        diverged = divergence(nav, P_core[:IMU_DIM, :IMU_DIM], self.gated_streak, self.fcfg)
        if diverged is not None:
            self.resets, self.gated_streak = self.resets + 1, 0
        return diverged

    def keep(self, t: float, nav: NavState, P_core, points, calib: Calibration,
             report: FrameReport) -> None:
        """Record a frame's estimate (after a reset, the reset's) and report its progress."""
        self.frames.append((t, nav, P_core[:IMU_DIM, :IMU_DIM], points, report, calib,
                            calibration_sigma(P_core)))
        self.good_nav = nav
        if self.progress is not None:
            self.progress(t, nav)

    def result(self, wall_s: float, waiting_s: float) -> RunResult:
        t, nav, P_imu, points, reports, calib, sigma = list(zip(*self.frames)) or [()] * 7
        stacked = FrameReport(*(np.asarray(x) for x in zip(*reports)))
        cal = (Calibration(*(np.asarray(x) for x in zip(*calib))) if calib else
               Calibration(np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0)))
        return RunResult(np.asarray(t), np.asarray([n.p_n for n in nav]),
                         np.asarray([n.q_nb for n in nav]), np.asarray([n.v_n for n in nav]),
                         np.asarray(P_imu), np.asarray(points).reshape(len(t), -1, 3), stacked,
                         cal, np.asarray(sigma).reshape(-1, 7), self.too_short,
                         self.over_capacity, self.resets, self.restarts, wall_s, waiting_s)


def packed(tree) -> jax.Array:
    """Every leaf of ``tree`` raveled into one float64 vector (integers and booleans exactly),
    so that the host reads a frame back in one transfer: leaf by leaf (`jax.device_get`), the
    23 leaves of a frame's outputs took 1.9 ms of the host's time per frame under cProfile;
    packed, the step-by-step replay of the real tracks took 1.63 instead of 2.05 ms per frame."""
    return jnp.concatenate([jnp.ravel(x).astype(jnp.float64) for x in jax.tree.leaves(tree)])


def unpacked(vector: np.ndarray, like):
    """`packed`'s inverse on the host: numpy arrays of the shapes and dtypes of ``like`` (a
    tree of `jax.ShapeDtypeStruct`, as `jax.eval_shape` gives)."""
    leaves, treedef = jax.tree.flatten(like)
    ends = np.cumsum([math.prod(x.shape) for x in leaves])
    if len(ends) and ends[-1] != vector.size:
        raise ValueError(f"packed vector of {vector.size} values, expected {ends[-1]}")
    parts = np.split(vector, ends[:-1])
    return treedef.unflatten([p.reshape(x.shape).astype(x.dtype) for p, x in zip(parts, leaves)])


@functools.lru_cache(maxsize=8)
def frame_program(filt: Filter):
    """The jitted ``(state, chunk, plan, noise) -> (state, packed((frame_output(state),
    report)))``: a frame (`Filter.frame`: propagation and ``on_frame``) and what the host
    reads back of it (`unpacked`), one call per frame."""
    def frame(state: FilterState, chunk, plan, noise):
        state, report = filt.frame(state, chunk, plan, noise)
        return state, packed((frame_output(state), report))

    return jax.jit(frame)


@jax.jit
def frame_output(state: FilterState):
    """What the host keeps of each frame, in one call: the navigation state, the covariance of
    the IMU and calibration block, each landmark slot's point in n (m, NaN: empty; (0, 3)
    without landmark slots) and the calibration."""
    points = (landmark_positions(state) if state.landmarks.valid.shape[0]
              else jnp.zeros((0, 3)))
    return state.nav, state.P[:CORE_DIM, :CORE_DIM], points, state.calib


class ObserveAhead:
    """``observe(k, nav)`` one frame ahead on a thread of its own: ``submit(k, nav)`` starts
    frame ``k``; calling it returns frame ``k``'s features, the submitted ones when they are
    frame ``k``'s (a submitted frame the caller skipped is finished first: ``observe`` runs one
    call at a time, in order). ``waiting_s``: the time spent waiting for the thread. Leaving
    the ``with`` block waits for it."""

    def __init__(self, observe):
        self.observe, self.waiting_s = observe, 0.0
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="msckf-jax-frontend")
        self.pending = None  # (k, future)

    def submit(self, k: int, nav: NavState) -> None:
        self.pending = (k, self.pool.submit(self.observe, k, nav))

    def __call__(self, k: int, nav: NavState):
        if self.pending is None:
            return self.observe(k, nav)
        (k_pending, future), self.pending = self.pending, None
        start = time.perf_counter()
        features = future.result()
        self.waiting_s += time.perf_counter() - start
        return features if k_pending == k else self.observe(k, nav)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.pool.shutdown(wait=True)


def warn_stderr(message: str) -> None:
    """Print ``message`` as a msckf-jax warning on stderr."""
    print(f"msckf-jax: warning: {message}", file=sys.stderr)


class Lookahead:
    """``observe(k, nav)`` that can also be asked for frames before the filter runs
    (``ahead(k)``, with ``nav`` None): those are kept and served again, in order, when the
    filter reaches them, so a frontend that reads its images once sees each frame once."""

    def __init__(self, observe):
        self.observe, self.cache = observe, {}

    def ahead(self, k: int):
        if k not in self.cache:
            self.cache[k] = self.observe(k, None)
        return self.cache[k]

    def __call__(self, k: int, nav: NavState | None):
        if k in self.cache:
            return self.cache.pop(k)
        return self.observe(k, nav)


class OnlineFrontend:
    """``observe(k, nav)`` for `run_frames` over a `Sequence`'s images, read, decoded and
    prepared (`prepare_image`: its FAST corners) ahead on a thread (`prefetched`;
    ``seconds["read"]`` is the time spent waiting for them), each tracked with
    the rotation since the previous tracked image predicted by the gyro ``imu``, less the
    drift estimate ``nav.bg_b``, and the translation of the velocity ``nav.v_n`` (held
    constant from ``nav.t``, the attitude ``nav.q_nb`` carried to the previous image by the
    gyro); ``nav`` None: tracked without a prediction."""

    def __init__(self, sequence: Sequence, config: Config, imu: ImuSamples,
                 tracker: TrackerConfig | None = None):
        self.tracker = tracker or TrackerConfig(max_features=config.filter.max_features)
        self.frames = prefetched((frame, prepare_image(self.tracker, frame.image))
                                 for frame in sequence.frames())
        self.imu = imu
        self.previous: int | None = None  # the frame tracked last
        self.cam = camera_from_config(config.camera)
        self.resolution = tuple(config.camera.resolution)
        self.R_bc, self.p_bc = config.camera.R_bc, config.camera.p_bc
        self.frame_t = sequence.frame_times()
        self.t_imu = imu_frame_times(self.frame_t, config)  # the same on the IMU clock
        self.track_state = None
        self.seconds = {"read": 0.0, "frontend": 0.0}
        self.featureless_frames = 0

    def close(self) -> None:
        """Stop the reader thread (`prefetched`) and wait for it."""
        self.frames.close()

    def _image(self, k: int) -> PreparedImage:
        start = time.perf_counter()
        item = next((item for item in self.frames if item[0].t >= self.frame_t[k] - 1e-9), None)
        if item is None:
            raise InputError(f"image stream ended before frame {k}")
        frame, prepared = item
        w, h = self.resolution
        if frame.image.shape != (h, w):
            raise InputError(f"{frame.source}: image is {frame.image.shape[1]}x"
                             f"{frame.image.shape[0]}, the camera config says {w}x{h}")
        self.seconds["read"] += time.perf_counter() - start
        return prepared

    def _gyro(self, t0: float, t1: float, nav: NavState) -> np.ndarray:
        """``R_{b0 b1}`` over ``[t0, t1]`` (s, either order) from the gyro less ``nav.bg_b``."""
        if t1 < t0:
            return self._gyro(t1, t0, nav).T
        around = imu_around(self.imu, t0, t1)
        return gyro_rotation_b(around.t, around.gyro_b, t0, t1, np.asarray(nav.bg_b))

    def _motion(self, k: int, nav: NavState) -> tuple[np.ndarray, np.ndarray]:
        """``R_cp`` and ``p_cp`` (m) from the previous tracked image's camera to frame ``k``'s."""
        t0, t1 = float(self.t_imu[self.previous]), float(self.t_imu[k])
        R_b0b1 = self._gyro(t0, t1, nav)
        R_nb0 = quat_to_rot(np.asarray(nav.q_nb), np) @ self._gyro(float(nav.t), t0, nav)
        p_cp = camera_translation(R_nb0, R_b0b1, nav.v_n, t1 - t0, self.p_bc, self.R_bc)
        return camera_rotation(R_b0b1, self.R_bc), p_cp

    def __call__(self, k: int, nav: NavState | None):
        image = self._image(k)
        start = time.perf_counter()
        if self.track_state is None:
            self.track_state, tracks = initial_state(self.tracker, self.cam, image)
        else:  # nav None: before the filter runs (dynamic initialization), no prediction
            R_cp, p_cp = (None, None) if nav is None else self._motion(k, nav)
            self.track_state, tracks = track_frame(self.tracker, self.cam, self.track_state,
                                                   image, R_cp, p_cp)
        self.previous = k
        self.seconds["frontend"] += time.perf_counter() - start
        self.featureless_frames += int(len(tracks.ids) < 10)
        return tracks.ids, tracks.xy_n
