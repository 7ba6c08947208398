"""Camera-clone augmentation, eq (15)-(18), with the camera-IMU calibration in the state.

A clone is the camera pose at the image's IMU time ``t_cam + time_offset_s``. The filter has
propagated to ``t_cam + time_offset_s0`` (the configured offset, which fixes the host's IMU
chunks); the clone is extrapolated over ``delta = time_offset_s - time_offset_s0`` with the
last measured body rate and the velocity, so that the offset estimate enters the clone, and
through it every measurement, with the Jacobian of `clone_jacobian`.
"""

import jax
import jax.numpy as jnp
from jax import lax

from msckf_jax.core.geometry import (
    quat_conj,
    quat_from_rotvec,
    quat_mul,
    quat_to_rot,
    skew,
    so3_left_jacobian,
)
from msckf_jax.core.state import (
    ATT,
    BG,
    CALIB,
    CLONE_DIM,
    CORE_DIM,
    EXT_POS,
    EXT_ROT,
    POS,
    TIME_OFFSET,
    VEL,
    Calibration,
    CloneWindow,
    FilterState,
    NavState,
    clone_index,
    with_rows,
)


def camera_pose(q_nb, p_n, calib: Calibration):
    """Camera pose (q_nc, p_nc) in n of the body pose ``(q_nb, p_n)`` with the extrinsic of
    ``calib``, eq (15)."""
    return quat_mul(q_nb, calib.q_bc), p_n + quat_to_rot(q_nb) @ calib.p_bc


def body_pose_of_camera(q_nc, p_nc, calib: Calibration):
    """Body pose (q_nb, p_n) of the camera pose ``(q_nc, p_nc)`` ((..., 4), (..., 3)) with the
    extrinsic of ``calib``: the inverse of `camera_pose`."""
    q_nb = quat_mul(q_nc, quat_conj(calib.q_bc))
    return q_nb, p_nc - quat_to_rot(q_nb) @ calib.p_bc


def body_pose(nav: NavState, omega_b, delta):
    """Body pose (q_nb, p_n) at IMU time ``nav.t + delta`` (s): moved on at the bias-corrected
    rate ``omega_b - bg_b`` (rad/s) and the velocity ``v_n``."""
    q_nb = quat_mul(nav.q_nb, quat_from_rotvec((omega_b - nav.bg_b) * delta))
    return q_nb, nav.p_n + nav.v_n * delta


def clone_pose(nav: NavState, omega_b, calib: Calibration, delta):
    """Camera pose (q_nc, p_nc) at IMU time ``nav.t + delta`` (s): `body_pose`, then the
    extrinsic."""
    return camera_pose(*body_pose(nav, omega_b, delta), calib)


def first_estimates(clones: CloneWindow, calib: Calibration):
    """The clones' camera poses for the first-estimate Jacobians, (N, 4) and (N, 3): each
    clone's body-pose first estimate with the extrinsic's current estimate (OpenVINS's choice),
    so that a correction of an estimated extrinsic reaches the Jacobians. (A camera pose frozen
    with the extrinsic at cloning kept the extrinsic's error for the clone's life; on the six
    misconfigured flights of ``test_calibration`` the mean ATE went 0.0366 -> 0.0359 m.)"""
    return jax.vmap(lambda q, p: camera_pose(q, p, calib))(clones.q_nb_fej, clones.p_nb_fej)


def held_first_estimates(state: FilterState, hold_sigma) -> FilterState:
    """``state`` with every first estimate moved to its estimate while the calibration is
    unsettled: the sigma ``sqrt(diag P)`` of each axis of the extrinsic rotation, or that of
    the clock offset, above ``hold_sigma`` (7,) (rad, m, s; inf: not estimated; the
    translation's entries are not looked at). Moved: the clones' body poses (from their camera
    poses and the current extrinsic), the IMU state's and the landmarks'. While the
    calibration is unsettled the Jacobians are taken at the estimates, and the first estimates
    are those from where it settled: a clone cloned with an extrinsic 2 deg off, or a clock
    10 ms off, would keep that error in its Jacobians for the clone's life (on
    `test_calibration`'s misconfigured flights, seeds 0-7, mean ATE 0.0356 -> 0.0336 m; on the
    right configuration 0.0300 -> 0.0311 m). One settled rotation axis ends the wait, so a
    motion that leaves an axis unobservable (yaw only, as a car's) does not hold FEJ off for
    the whole run (held throughout, the yaw NEES of `test_fej`'s case with the calibration on
    went 4.5 -> 25; with this rule it is 3.9)."""

    def reset(s: FilterState) -> FilterState:
        c = s.clones
        q_nb, p_nb = body_pose_of_camera(c.q_nc, c.p_nc, s.calib)
        return s._replace(nav_fej=s.nav, clones=c._replace(q_nb_fej=q_nb, p_nb_fej=p_nb),
                          landmarks=s.landmarks._replace(lam_fej=s.landmarks.lam))

    sigma = jnp.sqrt(jnp.diagonal(state.P)[CALIB])
    held = (jnp.min(sigma[0:3] - hold_sigma[0:3]) > 0) | (sigma[6] > hold_sigma[6])
    return lax.cond(held, reset, lambda s: s, state)


def clone_jacobian(nav: NavState, omega_b, calib: Calibration, delta) -> jnp.ndarray:
    """J (6 x 22): the clone's error ``(phi_C, dp_C)`` of `clone_pose` against the IMU and
    calibration errors, eq (18) extended. With ``R' = R_nb exp([w delta x])``,
    ``w = omega_b - bg_b`` and ``B = R' J_r(w delta) delta``:
    ``phi_C = phi - B eps + R' theta_bc - R' w dtd``;
    ``dp_C = dp + delta dv + [(R' p_bc) x] (phi - B eps) + R' dp_bc + (v + R'(w x p_bc)) dtd``.
    """
    w = omega_b - nav.bg_b
    R1 = quat_to_rot(quat_mul(nav.q_nb, quat_from_rotvec(w * delta)))
    B = R1 @ so3_left_jacobian(-w * delta) * delta
    S = skew(R1 @ calib.p_bc)
    eye = jnp.eye(3)
    J = jnp.zeros((CLONE_DIM, CORE_DIM))
    J = J.at[0:3, ATT].set(eye).at[0:3, BG].set(-B).at[0:3, EXT_ROT].set(R1)
    J = J.at[0:3, TIME_OFFSET].set(-R1 @ w)
    J = J.at[3:6, ATT].set(S).at[3:6, VEL].set(delta * eye).at[3:6, POS].set(eye)
    J = J.at[3:6, BG].set(-S @ B).at[3:6, EXT_POS].set(R1)
    return J.at[3:6, TIME_OFFSET].set(nav.v_n + R1 @ jnp.cross(w, calib.p_bc))


def augment(state: FilterState, slot, frame, time_offset_s0: float,
            fej: bool = False) -> FilterState:
    """Clone the camera pose at this image's IMU time into the empty window ``slot`` and grow
    P accordingly; ``time_offset_s0``: the configured offset the propagation used.

    The clone's first estimate is the body pose of the IMU state's first estimate (the pose
    as propagated, before this frame's updates), as if cloned before them (its camera pose:
    `first_estimates`); with ``fej`` the
    Jacobian `clone_jacobian` is taken there too, so the clone's unobservable directions are
    those of the IMU state's."""
    nav, calib = state.nav, state.calib
    delta = calib.time_offset_s - time_offset_s0
    q_nc, p_nc = clone_pose(nav, state.omega_b, calib, delta)
    q_nb_fej, p_nb_fej = body_pose(state.nav_fej, state.omega_b, delta)
    lin = state.nav_fej._replace(bg_b=nav.bg_b) if fej else nav
    J = clone_jacobian(lin, state.omega_b, calib, delta)
    P = state.P
    start = jnp.asarray(clone_index(slot), jnp.int32)
    P = with_rows(P, start, J @ P[:CORE_DIM, :])
    P = lax.dynamic_update_slice(P, J @ P[:CORE_DIM, :CORE_DIM] @ J.T, (start, start))
    c = state.clones
    clones = c._replace(
        q_nc=c.q_nc.at[slot].set(q_nc),
        p_nc=c.p_nc.at[slot].set(p_nc),
        q_nb_fej=c.q_nb_fej.at[slot].set(q_nb_fej),
        p_nb_fej=c.p_nb_fej.at[slot].set(p_nb_fej),
        frame=c.frame.at[slot].set(frame),
        valid=c.valid.at[slot].set(True),
    )
    return state._replace(clones=clones, P=P)
