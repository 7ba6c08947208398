"""Feature triangulation, eq (20)-(31): two-view least squares, then Gauss-Newton on the
anchor camera's inverse depth ``y = [X/Z, Y/Z, 1/Z]``. Works on the fixed window slots with an
observation mask and returns a status code instead of raising: too few observations, a depth
out of range, too little parallax, Gauss-Newton not converged (its last step still large), or a
reprojection error over the limit in some observation.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from msckf_jax.core.geometry import quat_to_rot
from msckf_jax.core.linalg import inv_spd

OK, TOO_FEW_OBSERVATIONS, BAD_DEPTH, LOW_PARALLAX, NOT_CONVERGED, BAD_REPROJECTION = range(6)
CONVERGED_STEP = 1e-4  # largest last Gauss-Newton step of a converged y, relative to |y|


class Triangulation(NamedTuple):
    """A triangulated feature."""

    p_f_n: jnp.ndarray  # (3,) m, the point in n, eq (31)
    y: jnp.ndarray  # (3,) anchor inverse-depth parameters
    anchor: jnp.ndarray  # () int, window slot of the anchor camera
    status: jnp.ndarray  # () int, OK or the reason it is unusable


def relative_poses(R_nc, p_nc, anchor):
    """``R_iA``, ``t_iA``: anchor camera A in each camera i (rotation A->i, A's origin in i)."""
    R_iA = jnp.einsum("iba,bc->iac", R_nc, R_nc[anchor])
    t_iA = jnp.einsum("iba,ib->ia", R_nc, p_nc[anchor] - p_nc)
    return R_iA, t_iA


def inverse_depth_residual(y, xy, R_iA, t_iA):
    """e_i(y) = z_i - h_12 / h_3 with h = R_iA [a, b, 1] + rho t_iA, eq (28)-(29); (N, 2)."""
    h = R_iA @ jnp.array([y[0], y[1], 1.0]) + y[2] * t_iA
    h3 = _safe_depth(h[:, 2])
    return xy - h[:, :2] / h3[:, None]


def inverse_depth_jacobian(y, R_iA, t_iA):
    """de_i/dy (N, 2, 3), analytic."""
    h = R_iA @ jnp.array([y[0], y[1], 1.0]) + y[2] * t_iA
    h3 = _safe_depth(h[:, 2])
    zero = jnp.zeros_like(h3)
    d_pi = jnp.stack([
        jnp.stack([1.0 / h3, zero, -h[:, 0] / h3**2], -1),
        jnp.stack([zero, 1.0 / h3, -h[:, 1] / h3**2], -1),
    ], -2)
    dh_dy = jnp.stack([R_iA[:, :, 0], R_iA[:, :, 1], t_iA], -1)
    return -d_pi @ dh_dy


def _safe_depth(z):
    """Keep a depth away from zero (sign kept) so that divisions stay finite."""
    return jnp.where(jnp.abs(z) < 1e-9, jnp.where(z < 0, -1e-9, 1e-9), z)


def _bearing(xy):
    v = jnp.concatenate([xy, jnp.ones(xy.shape[:-1] + (1,))], -1)
    return v / jnp.linalg.norm(v, axis=-1, keepdims=True)


def two_view_point(xy1, xy2, R_12, t_12):
    """Point in camera 1 from two views, eq (21)-(26): ``lam1 r1 - lam2 R_12 r2 = t_12``.

    ``R_12``: camera 2 -> camera 1; ``t_12``: camera 2's origin in camera 1.
    """
    A = jnp.stack([_bearing(xy1), -(R_12 @ _bearing(xy2))], -1)
    AtA = A.T @ A + 1e-12 * jnp.eye(2)
    lam = inv_spd(AtA) @ (A.T @ t_12)
    return lam[0] * _bearing(xy1)


def triangulate(xy, obs, frame, q_nc, p_nc, valid, cfg, max_error=jnp.inf) -> Triangulation:
    """Triangulate one feature seen at ``xy`` (N, 2) in the slots where ``obs`` is True.

    The anchor is the earliest observing clone, the second view of the initial guess the latest.
    ``max_error``: largest accepted reprojection error of one observation (normalized units).
    """
    obs = obs & valid
    order = jnp.where(obs, frame, jnp.iinfo(jnp.int32).max)
    anchor = jnp.argmin(order)
    last = jnp.argmax(jnp.where(obs, frame, -1))
    R_nc = quat_to_rot(q_nc)
    R_iA, t_iA = relative_poses(R_nc, p_nc, anchor)
    # initial point from the first and last view, in the anchor frame
    R_A_last = R_iA[last].T
    t_A_last = -R_A_last @ t_iA[last]
    p_A0 = two_view_point(xy[anchor], xy[last], R_A_last, t_A_last)
    z0 = jnp.where(p_A0[2] > cfg.min_depth, p_A0[2], 10.0 * cfg.min_depth + 1.0)
    y0 = jnp.array([xy[anchor, 0], xy[anchor, 1], 1.0 / z0])
    w = obs.astype(xy.dtype)[:, None, None]

    def step(y):
        J = inverse_depth_jacobian(y, R_iA, t_iA) * w
        e = inverse_depth_residual(y, xy, R_iA, t_iA) * w[:, :, 0]
        JtJ = jnp.einsum("nki,nkj->ij", J, J)
        Jte = jnp.einsum("nki,nk->i", J, e)
        damping = 1e-9 * (jnp.trace(JtJ) + 1e-12)
        return -inv_spd(JtJ + damping * jnp.eye(3)) @ Jte

    y = jax.lax.fori_loop(0, cfg.gn_iterations, lambda _, y: y + step(y), y0)
    converged = jnp.linalg.norm(step(y)) <= CONVERGED_STEP * jnp.linalg.norm(y)
    error = jnp.linalg.norm(inverse_depth_residual(y, xy, R_iA, t_iA), axis=-1)
    fits = jnp.all(jnp.where(obs, error <= max_error, True))
    rho = jnp.where(jnp.abs(y[2]) < 1e-12, 1e-12, y[2])
    p_A = jnp.array([y[0], y[1], 1.0]) / rho
    p_f_n = R_nc[anchor] @ p_A + p_nc[anchor]
    depth = jnp.einsum("iba,ib->ia", R_nc, p_f_n - p_nc)[:, 2]
    depth_ok = jnp.all(jnp.where(obs, (depth > cfg.min_depth) & (depth < cfg.max_depth), True))
    rays = p_f_n - p_nc
    rays = rays / jnp.linalg.norm(rays, axis=-1, keepdims=True)
    cos = jnp.where(obs, rays @ rays[anchor], 1.0)
    parallax_ok = jnp.min(cos) < jnp.cos(jnp.deg2rad(cfg.min_parallax_deg))
    status = jnp.select(
        [jnp.sum(obs) < 3, ~depth_ok | ~jnp.all(jnp.isfinite(y)), ~parallax_ok, ~converged,
         ~fits],
        [TOO_FEW_OBSERVATIONS, BAD_DEPTH, LOW_PARALLAX, NOT_CONVERGED, BAD_REPROJECTION], OK)
    return Triangulation(p_f_n, y, anchor, status)
