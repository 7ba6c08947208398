"""Filter state pytrees: nominal navigation state, clone window, covariance.

Error state (eq 9, 13), the order of the covariance rows:
``[phi (3), dv_n (3), dp_n (3), eps_b (3), nabla_b (3), theta_bc (3), dp_bc (3), dtd (1),
(phi_Ci, dp_Ci) for each clone slot, dlam_l for each landmark slot]``.
``phi``, ``dv_n``, ``dp_n`` follow the navigation convention estimate = truth + error with
``R_nb(est) = (I - [phi x]) R_nb``; ``eps_b``, ``nabla_b`` are the residual (uncompensated)
gyro drift and accel bias, true minus estimated, which is what eq (7) and F of eq (11) mean.
A landmark's error ``dlam`` (3) is that of its anchored inverse depth (`msckf_jax.core.slam`),
estimate minus truth. The camera-IMU calibration's errors (`Calibration`) follow the same
conventions: ``R_bc(est) = (I - [theta_bc x]) R_bc``, ``dp_bc`` and ``dtd`` estimate minus
truth; their rows are zero when the calibration is not estimated. The covariance is
``(22 + 6 N_max + 3 L_max)^2`` always; rows of empty clone and landmark slots are zero.

Also the per-frame inputs and outputs of the jitted filter: `ImuChunk` (the IMU intervals up to
a frame), `FramePlan` (the frame's observations and update rows, planned on the host) and
`FrameReport` (what the update did).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.core.geometry import rot_to_quat

IMU_DIM = 15
CALIB_DIM = 7
CORE_DIM = IMU_DIM + CALIB_DIM  # the rows before the clone window
CLONE_DIM = 6
LANDMARK_DIM = 3
ATT, VEL, POS, BG, BA, EXT_ROT, EXT_POS = (slice(i, i + 3) for i in range(0, 21, 3))
CALIB = slice(IMU_DIM, CORE_DIM)
TIME_OFFSET = CORE_DIM - 1
NO_CALIBRATION_PRIOR = (0.0,) * CALIB_DIM  # std of a calibration that is not estimated


class NavState(NamedTuple):
    """Nominal INS state at time ``t``: body (IMU) in the navigation frame n (z up)."""

    t: jnp.ndarray  # () s
    q_nb: jnp.ndarray  # (4,) Hamilton [w, x, y, z], body -> nav
    v_n: jnp.ndarray  # (3,) m/s, body velocity in n
    p_n: jnp.ndarray  # (3,) m, body origin in n
    bg_b: jnp.ndarray  # (3,) rad/s, estimated gyro Markov drift
    ba_b: jnp.ndarray  # (3,) m/s^2, estimated accel Markov bias


class CloneWindow(NamedTuple):
    """Fixed-capacity window of camera poses (eq 15), ``N_max`` slots."""

    q_nc: jnp.ndarray  # (N, 4) camera -> nav
    p_nc: jnp.ndarray  # (N, 3) m, camera origin in n
    q_nb_fej: jnp.ndarray  # (N, 4) first estimate of the body's q_nb at the clone's time, for
    #                        the Jacobians (with the current extrinsic: `augment.first_estimates`)
    p_nb_fej: jnp.ndarray  # (N, 3) m, first estimate of the body's p_n at the clone's time
    frame: jnp.ndarray  # (N,) int, frame index of the clone (-1 when empty)
    valid: jnp.ndarray  # (N,) bool


class TrackTable(NamedTuple):
    """Feature observations in fixed rows, one column per clone slot (DESIGN.md section 5)."""

    xy: jnp.ndarray  # (F, N, 2) undistorted normalized coordinates
    obs: jnp.ndarray  # (F, N) bool, row f was seen in the clone of slot n


class LandmarkMap(NamedTuple):
    """Fixed-capacity SLAM landmarks, ``L_max`` slots: anchored inverse depth in a clone."""

    lam: jnp.ndarray  # (L, 3) [x/z, y/z, 1/z] (1/m) of the point in the anchor camera
    lam_fej: jnp.ndarray  # (L, 3) first estimate of lam, relative to the anchor's first estimate
    anchor: jnp.ndarray  # (L,) int, window slot of the anchor clone
    valid: jnp.ndarray  # (L,) bool
    last_xy: jnp.ndarray  # (L, 2) the last fused re-observation (normalized image units)
    last_slot: jnp.ndarray  # (L,) int, window slot of the clone that made it
    last_frame: jnp.ndarray  # (L,) int, that clone's frame index (-1: none since initialized)


class Calibration(NamedTuple):
    """Camera-IMU calibration estimate: the extrinsic and the clock offset."""

    q_bc: jnp.ndarray  # (4,) camera -> body
    p_bc: jnp.ndarray  # (3,) m, camera origin in the body frame
    time_offset_s: jnp.ndarray  # () s, t_imu = t_cam + time_offset_s


def float64_array(x) -> jax.Array:
    """``x`` as a float64 JAX array, put on the device as it is (`jax.device_put`; JAX
    compiles a program per shape for ``jnp.asarray`` of a numpy array, none for this)."""
    return jax.device_put(np.asarray(x, dtype=np.float64))


def calibration(R_bc, p_bc, time_offset_s) -> Calibration:
    """`Calibration` from a rotation matrix, a translation and an offset (float64)."""
    return Calibration(rot_to_quat(jnp.asarray(R_bc, dtype=jnp.float64)),
                       *map(float64_array, (p_bc, time_offset_s)))


class FilterState(NamedTuple):
    """Everything the filter carries from one step to the next."""

    nav: NavState
    nav_fej: NavState  # the IMU state's first estimate: as propagated, before any update
    calib: Calibration
    omega_b: jnp.ndarray  # (3,) rad/s, measured body rate of the last IMU interval
    clones: CloneWindow
    P: jnp.ndarray  # (22 + 6N + 3L)^2 error-state covariance
    tracks: TrackTable
    landmarks: LandmarkMap


class ImuChunk(NamedTuple):
    """IMU intervals between two frames, padded to a fixed capacity (``dt = 0`` is padding);
    host (numpy) or device arrays."""

    dt: jnp.ndarray  # (K,) s, length of each interval
    gyro_b: jnp.ndarray  # (K, 3) rad/s, mean measured rate over the interval
    accel_b: jnp.ndarray  # (K, 3) m/s^2, mean measured specific force over the interval
    unmeasured: jnp.ndarray  # (K,) 1.0 where the interval lies inside an IMU gap (its
    #   measurements interpolated across the gap), else 0.0


class FramePlan(NamedTuple):
    """Device inputs of one frame (fixed shapes: ``update_rows`` has ``max_update_features``)."""

    slot: jnp.ndarray  # () int32, window slot of this frame's clone
    frame: jnp.ndarray  # () int32, frame index
    xy: jnp.ndarray  # (F, 2) this frame's observation per row
    seen: jnp.ndarray  # (F,) bool
    update_rows: jnp.ndarray  # (K,) int32, rows used in this frame's update
    update_valid: jnp.ndarray  # (K,) bool
    clear: jnp.ndarray  # (F,) bool, rows forgotten after the update
    still: jnp.ndarray  # () bool, image and accelerometer look still: try a zero-velocity update
    gyro_mean_b: jnp.ndarray  # (3,) rad/s, mean gyro over the zero-motion window
    accel_mean_b: jnp.ndarray  # (3,) m/s^2, mean specific force over the zero-motion window
    window_s: jnp.ndarray  # () s, span those means average (0: no samples)
    promote: jnp.ndarray  # (K,) bool, the update row becomes a landmark (delayed initialization)
    promote_slot: jnp.ndarray  # (K,) int32, its landmark slot
    landmark_xy: jnp.ndarray  # (L, 2) this frame's observation of each landmark slot
    landmark_seen: jnp.ndarray  # (L,) bool
    landmark_drop: jnp.ndarray  # (L,) bool, the landmark's track ended: marginalize it first


class FrameReport(NamedTuple):
    """Per-frame outcome of the update."""

    used: jnp.ndarray  # () features fused
    gated: jnp.ndarray  # () triangulated features rejected by the chi-square gate
    failed: jnp.ndarray  # () features whose triangulation failed (status != OK)
    nis: jnp.ndarray  # () summed NIS of the fused features
    dof: jnp.ndarray  # () summed degrees of freedom of the fused features
    nis_all: jnp.ndarray  # () summed NIS of every triangulated feature, gated ones too
    dof_all: jnp.ndarray  # () their summed degrees of freedom
    still: jnp.ndarray  # () bool, a zero-velocity update was applied
    slam_used: jnp.ndarray  # () landmark observations inside the gate (2 dof each)
    slam_nis: jnp.ndarray  # () NIS of the fused observations (jointly, as fused)
    nll: jnp.ndarray  # () nats, summed `robust_nll` over a support that no gate decides:
    #   every triangulated feature and the zero-velocity pseudo-measurement of a frame the
    #   host found still (normalized image units); not the landmarks' re-observations (see
    #   `msckf_jax.pipeline.tuning`)
    landmarks: jnp.ndarray  # () landmarks in the state after the frame


def empty_report() -> FrameReport:
    """A `FrameReport` of a frame that fused nothing (the dtypes of the filled-in sums)."""
    counts = {"used", "gated", "failed", "dof", "dof_all", "slam_used", "landmarks"}
    return FrameReport(**{name: jnp.bool_(False) if name == "still" else
                          jnp.zeros((), int if name in counts else float)
                          for name in FrameReport._fields})


def clone_index(slot):
    """First covariance row of clone ``slot``."""
    return CORE_DIM + CLONE_DIM * slot


def with_rows(P, start, rows):
    """``P`` with rows ``start .. start + k - 1`` set to ``rows`` (k, n) and the same columns to
    ``rows^T`` (``start`` may be traced; the rows' own k x k block must be symmetric): two
    slice writes, not a pass over ``P``."""
    start, zero = jnp.asarray(start, jnp.int32), jnp.zeros((), jnp.int32)
    P = jax.lax.dynamic_update_slice(P, rows, (start, zero))
    return jax.lax.dynamic_update_slice(P, rows.T, (zero, start))


def clone_rows(max_clones: int) -> slice:
    """The covariance rows of the whole clone window."""
    return slice(CORE_DIM, CORE_DIM + CLONE_DIM * max_clones)


def landmark_rows(max_clones: int) -> slice:
    """The covariance rows of every landmark slot (after the window)."""
    return slice(CORE_DIM + CLONE_DIM * max_clones, None)


def calibration_sigma(P) -> jnp.ndarray:
    """(7,) std of the calibration error state in ``P`` (a JAX or numpy array; at least the
    first 22 rows and columns): rotation (rad), translation (m), time offset (s)."""
    return P.diagonal()[CALIB] ** 0.5


def nav_state(t, q_nb, v_n, p_n, bg_b=(0.0, 0.0, 0.0), ba_b=(0.0, 0.0, 0.0)) -> NavState:
    """`NavState` from array-likes, in float64."""
    return NavState(*map(float64_array, (t, q_nb, v_n, p_n, bg_b, ba_b)))


def empty_window(max_clones: int) -> CloneWindow:
    """A window with every slot empty."""
    n = max_clones
    identity = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1))
    return CloneWindow(
        q_nc=identity,
        p_nc=jnp.zeros((n, 3)),
        q_nb_fej=identity,
        p_nb_fej=jnp.zeros((n, 3)),
        frame=jnp.full(n, -1, dtype=jnp.int32),
        valid=jnp.zeros(n, dtype=bool),
    )


def empty_landmarks(max_landmarks: int) -> LandmarkMap:
    """A map with every landmark slot empty (placeholder points at unit inverse depth)."""
    lam = jnp.tile(jnp.array([0.0, 0.0, 1.0]), (max_landmarks, 1))
    return LandmarkMap(lam, lam, jnp.zeros(max_landmarks, dtype=jnp.int32),
                       jnp.zeros(max_landmarks, dtype=bool), jnp.zeros((max_landmarks, 2)),
                       jnp.zeros(max_landmarks, dtype=jnp.int32),
                       jnp.full(max_landmarks, -1, dtype=jnp.int32))


def initial_covariance(noise, max_clones: int, max_landmarks: int = 0,
                       calib_sigma=NO_CALIBRATION_PRIOR) -> jnp.ndarray:
    """Diagonal initial covariance of the IMU block from the config's initial sigmas and of
    the calibration block from ``calib_sigma`` (7,) (the clone and landmark blocks empty)."""
    sig = jnp.concatenate([
        jnp.full(3, noise.init_sigma_attitude),
        jnp.full(3, noise.init_sigma_velocity),
        jnp.full(3, noise.init_sigma_position),
        jnp.full(3, noise.init_sigma_gyro_drift),
        jnp.full(3, noise.init_sigma_accel_bias),
        jnp.asarray(calib_sigma, dtype=jnp.float64),
        jnp.zeros(CLONE_DIM * max_clones + LANDMARK_DIM * max_landmarks),
    ])
    return jnp.diag(sig**2)


def initial_state(nav: NavState, noise, max_clones: int, max_features: int,
                  max_landmarks: int = 0, calib: Calibration | None = None,
                  calib_sigma=NO_CALIBRATION_PRIOR, omega_b=None) -> FilterState:
    """Filter state with an empty window, no tracks or landmarks, and the configured initial
    uncertainty; ``calib`` (default: identity extrinsic, no offset) with prior std
    ``calib_sigma`` (7,); ``omega_b`` (3,) rad/s: the measured body rate at ``nav.t`` (the
    first clone is moved over the offset with it; default 0)."""
    tracks = TrackTable(jnp.zeros((max_features, max_clones, 2)),
                        jnp.zeros((max_features, max_clones), dtype=bool))
    calib = calibration(np.eye(3), np.zeros(3), 0.0) if calib is None else calib
    omega_b = jnp.zeros(3) if omega_b is None else jnp.asarray(omega_b, dtype=jnp.float64)
    return FilterState(nav, nav, calib, omega_b, empty_window(max_clones),
                       initial_covariance(noise, max_clones, max_landmarks, calib_sigma),
                       tracks, empty_landmarks(max_landmarks))
