"""Rotations: skew matrices, Hamilton quaternions, rotation-vector exp/log.

Conventions (DESIGN.md section 1): quaternions are Hamilton, stored ``[w, x, y, z]``;
``q_ab`` rotates vectors from frame ``b`` into frame ``a`` (``v_a = R_ab @ v_b``), so
``q_ac = quat_mul(q_ab, q_bc)``. Rotation vectors are in radians. Every function is pure,
jit- and grad-safe (NaN-free branches at zero angle) and works in float64.
"""

import jax.numpy as jnp

_SMALL_ANGLE = 1e-6


def skew(v):
    """3x3 cross-product matrix: ``skew(a) @ b == cross(a, b)``."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = jnp.zeros_like(x)
    return jnp.stack(
        [
            jnp.stack([zero, -z, y], axis=-1),
            jnp.stack([z, zero, -x], axis=-1),
            jnp.stack([-y, x, zero], axis=-1),
        ],
        axis=-2,
    )


def _angle_terms(theta_sq):
    """sin(t)/t, (1-cos t)/t^2, (t - sin t)/t^3 with a Taylor branch that is safe under grad."""
    small = theta_sq < _SMALL_ANGLE**2
    safe_sq = jnp.where(small, 1.0, theta_sq)
    theta = jnp.sqrt(safe_sq)
    a = jnp.where(small, 1.0 - theta_sq / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - theta_sq / 24.0, (1.0 - jnp.cos(theta)) / safe_sq)
    c = jnp.where(small, 1.0 / 6.0 - theta_sq / 120.0, (theta - jnp.sin(theta)) / (safe_sq * theta))
    return a, b, c


def so3_exp(phi):
    """Rotation matrix ``exp([phi x])`` of a rotation vector ``phi`` (rad)."""
    a, b, _ = _angle_terms(jnp.sum(phi * phi, axis=-1))
    K = skew(phi)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=phi.dtype), K.shape)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def so3_left_jacobian(phi):
    """Left Jacobian ``J_l(phi)``: ``exp(phi + d) ~= exp(J_l d) exp(phi)``."""
    _, b, c = _angle_terms(jnp.sum(phi * phi, axis=-1))
    K = skew(phi)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=phi.dtype), K.shape)
    return eye + b[..., None, None] * K + c[..., None, None] * (K @ K)


def quat_from_rotvec(phi):
    """Unit quaternion ``[w, x, y, z]`` of a rotation vector (rad), eq (3) of the seed."""
    theta_sq = jnp.sum(phi * phi, axis=-1)
    small = theta_sq < _SMALL_ANGLE**2
    theta = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    half_sinc = jnp.where(small, 0.5 - theta_sq / 48.0, jnp.sin(0.5 * theta) / theta)
    w = jnp.where(small, 1.0 - theta_sq / 8.0, jnp.cos(0.5 * theta))
    return jnp.concatenate([w[..., None], half_sinc[..., None] * phi], axis=-1)


def rotvec_from_quat(q):
    """Rotation vector (rad, angle in [0, pi]) of a unit quaternion ``[w, x, y, z]``."""
    q = jnp.where(q[..., :1] < 0.0, -q, q)
    w, xyz = q[..., 0], q[..., 1:]
    s_sq = jnp.sum(xyz * xyz, axis=-1)
    small = s_sq < _SMALL_ANGLE**2
    s = jnp.sqrt(jnp.where(small, 1.0, s_sq))
    scale = jnp.where(small, 2.0 / w * (1.0 - s_sq / (3.0 * w * w)), 2.0 * jnp.arctan2(s, w) / s)
    return scale[..., None] * xyz


def quat_mul(q_ab, q_bc):
    """Hamilton product ``q_ac = q_ab * q_bc``."""
    w1, x1, y1, z1 = (q_ab[..., i] for i in range(4))
    w2, x2, y2, z2 = (q_bc[..., i] for i in range(4))
    return jnp.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def quat_conj(q_ab):
    """Inverse ``q_ba`` of a unit quaternion ``q_ab``."""
    return q_ab * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q_ab.dtype)


def quat_normalize(q):
    """Unit quaternion with non-negative scalar part."""
    q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
    return jnp.where(q[..., :1] < 0.0, -q, q)


def quat_to_rot(q_ab, xp=jnp):
    """Rotation matrix ``R_ab`` of a unit quaternion ``q_ab``; ``xp`` numpy: on the host, with
    no device program (the online frontend's, once per frame)."""
    w, x, y, z = (q_ab[..., i] for i in range(4))
    return xp.stack(
        [
            xp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            xp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            xp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def rot_to_quat(R_ab):
    """Unit quaternion ``q_ab`` (w >= 0) of a rotation matrix, by Shepperd's method."""
    m00, m11, m22 = R_ab[..., 0, 0], R_ab[..., 1, 1], R_ab[..., 2, 2]
    trace = m00 + m11 + m22
    cands = jnp.stack(
        [
            jnp.stack(
                [1 + trace, R_ab[..., 2, 1] - R_ab[..., 1, 2],
                 R_ab[..., 0, 2] - R_ab[..., 2, 0], R_ab[..., 1, 0] - R_ab[..., 0, 1]], -1),
            jnp.stack(
                [R_ab[..., 2, 1] - R_ab[..., 1, 2], 1 + m00 - m11 - m22,
                 R_ab[..., 0, 1] + R_ab[..., 1, 0], R_ab[..., 0, 2] + R_ab[..., 2, 0]], -1),
            jnp.stack(
                [R_ab[..., 0, 2] - R_ab[..., 2, 0], R_ab[..., 0, 1] + R_ab[..., 1, 0],
                 1 - m00 + m11 - m22, R_ab[..., 1, 2] + R_ab[..., 2, 1]], -1),
            jnp.stack(
                [R_ab[..., 1, 0] - R_ab[..., 0, 1], R_ab[..., 0, 2] + R_ab[..., 2, 0],
                 R_ab[..., 1, 2] + R_ab[..., 2, 1], 1 - m00 - m11 + m22], -1),
        ],
        axis=-2,
    )
    pivot = jnp.argmax(jnp.stack([trace, m00, m11, m22], -1), axis=-1)
    q = jnp.take_along_axis(cands, pivot[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(q)


def so3_log(R_ab):
    """Rotation vector (rad) of a rotation matrix."""
    return rotvec_from_quat(rot_to_quat(R_ab))


def level_rotation(f_b):
    """``R_nb`` (ZYX Euler, yaw 0) of a body whose accelerometer reads ``f_b`` at rest, i.e.
    that maps the body-frame direction ``f_b`` onto n's z axis (up)."""
    fx, fy, fz = (jnp.asarray(f_b, dtype=jnp.float64)[i] for i in range(3))
    roll, pitch = jnp.arctan2(fy, fz), jnp.arctan2(-fx, jnp.hypot(fy, fz))
    cr, sr, cp, sp = jnp.cos(roll), jnp.sin(roll), jnp.cos(pitch), jnp.sin(pitch)
    R_y = jnp.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    R_x = jnp.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return R_y @ R_x
