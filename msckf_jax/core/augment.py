"""Camera-clone augmentation, eq (15)-(18)."""

import jax.numpy as jnp
from jax import lax

from msckf_jax.core.geometry import quat_mul, quat_to_rot, rot_to_quat, skew
from msckf_jax.core.state import CLONE_DIM, IMU_DIM, FilterState, clone_index


def camera_pose(q_nb, p_n, R_bc, p_bc):
    """Camera pose in n from the body pose and the extrinsic, eq (15): (q_nc, p_nc)."""
    q_nc = quat_mul(q_nb, rot_to_quat(R_bc))
    return q_nc, p_n + quat_to_rot(q_nb) @ p_bc


def clone_jacobian(q_nb, p_bc) -> jnp.ndarray:
    """J_N (6x15), eq (18): ``phi_C = phi``, ``dp_C = dp + [(R_nb p_bc) x] phi``."""
    J = jnp.zeros((CLONE_DIM, IMU_DIM))
    J = J.at[0:3, 0:3].set(jnp.eye(3))
    J = J.at[3:6, 0:3].set(skew(quat_to_rot(q_nb) @ p_bc))
    return J.at[3:6, 6:9].set(jnp.eye(3))


def augment(state: FilterState, slot, frame, R_bc, p_bc, fej: bool = False) -> FilterState:
    """Clone the current camera pose into the empty window ``slot`` and grow P accordingly.

    The clone's first estimate is the camera pose of the IMU state's first estimate (the pose
    as propagated, before this frame's updates), as if cloned before them; with ``fej`` the
    Jacobian `clone_jacobian` is taken there too, so the clone's unobservable directions are
    those of the IMU state's."""
    nav = state.nav
    q_nc, p_nc = camera_pose(nav.q_nb, nav.p_n, R_bc, p_bc)
    q_nc_fej, p_nc_fej = camera_pose(state.nav_fej.q_nb, state.nav_fej.p_n, R_bc, p_bc)
    J = clone_jacobian((state.nav_fej if fej else nav).q_nb, p_bc)
    P = state.P
    start = jnp.asarray(clone_index(slot), jnp.int32)
    zero = jnp.zeros((), jnp.int32)
    rows = J @ P[:IMU_DIM, :]
    P = lax.dynamic_update_slice(P, rows, (start, zero))
    P = lax.dynamic_update_slice(P, rows.T, (zero, start))
    P = lax.dynamic_update_slice(P, J @ P[:IMU_DIM, :IMU_DIM] @ J.T, (start, start))
    c = state.clones
    clones = c._replace(
        q_nc=c.q_nc.at[slot].set(q_nc),
        p_nc=c.p_nc.at[slot].set(p_nc),
        q_nc_fej=c.q_nc_fej.at[slot].set(q_nc_fej),
        p_nc_fej=c.p_nc_fej.at[slot].set(p_nc_fej),
        frame=c.frame.at[slot].set(frame),
        valid=c.valid.at[slot].set(True),
    )
    return state._replace(clones=clones, P=P)
