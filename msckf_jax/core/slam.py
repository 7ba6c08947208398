"""SLAM features: landmarks kept in the state, in anchored inverse depth (OpenVINS's
anchored MSCKF inverse depth).

Landmark ``l`` is ``lam = [x/z, y/z, 1/z]`` (1/z in 1/m) of its point in the camera of its
anchor clone A: ``p_f_n = p_nA + R_nA [lam_0, lam_1, 1] / lam_2``. Its error ``dlam`` is the
estimate minus the truth, like every other error (`msckf_jax.core.state`), so a point in n has
the error ``D_lam dlam + D_A [phi_A, dp_A]`` (`point_error_jacobians`).

The life of a landmark, all on device with fixed slots and masks:
- *delayed initialization* (`initialize`) from an MSCKF update of its track: the feature's
  null-space part updates the state as any feature's does; the rest,
  ``F^-1 H_f^T (r - H_x dx - n)`` with ``F = H_f^T H_f``, is the point's error, so the point
  joins the state with the cross-covariance of that map and the noise ``s^2 F^-1`` (OpenVINS's
  ``StateHelper::initialize``, without a QR), its estimate shifted by the update's correction;
- an EKF update with each frame's observation (`update`), chi-square gated per landmark,
  differenced against the landmark's last fused one where the track's error is correlated
  (``filter.correlated_tracks``);
- *re-anchoring* (`reanchor`) to the newest other clone before its anchor clone leaves the
  window: the parameters and their covariance rows change by the Jacobian of the change;
- marginalization (`drop`) when its track ends: its rows and columns are removed.
With first-estimate Jacobians every Jacobian is taken at the first estimates (the landmark's
``lam_fej``, relative to its anchor's first estimate, and the clones' first estimates).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from msckf_jax.core.augment import first_estimates
from msckf_jax.core.geometry import quat_to_rot, skew
from msckf_jax.core.linalg import inv_spd
from msckf_jax.core.state import (
    CLONE_DIM,
    LANDMARK_DIM,
    FilterState,
    clone_index,
    clone_rows,
    landmark_rows,
)
from msckf_jax.core.update import (
    PointInit,
    apply_correction,
    chi2_quantile_95,
    lag_correlation,
    project,
    projection_jacobian,
)


def _safe_rho(rho):
    return jnp.where(jnp.abs(rho) < 1e-12, 1e-12, rho)


def anchored_to_point(lam, q_nA, p_nA):
    """``p_f_n`` (3,) m of the anchored inverse depth ``lam`` in the camera ``(q_nA, p_nA)``."""
    return p_nA + quat_to_rot(q_nA) @ (jnp.array([lam[0], lam[1], 1.0]) / _safe_rho(lam[2]))


def point_to_anchored(p_f_n, q_nA, p_nA):
    """``lam`` (3,) of the point ``p_f_n`` (m, in n) in the camera ``(q_nA, p_nA)``."""
    p_A = quat_to_rot(q_nA).T @ (p_f_n - p_nA)
    z = jnp.where(jnp.abs(p_A[2]) < 1e-9, 1e-9, p_A[2])
    return jnp.array([p_A[0] / z, p_A[1] / z, 1.0 / z])


def point_error_jacobians(lam, q_nA, p_nA):
    """``D_lam`` (3x3), ``D_A`` (3x6): the error of `anchored_to_point` per landmark error and
    anchor error ``[phi_A, dp_A]``. With ``f = [a, b, 1] / rho``:
    ``D_lam = R_nA df/dlam``, ``D_A = [[(R_nA f) x], I]``."""
    R_nA = quat_to_rot(q_nA)
    rho = _safe_rho(lam[2])
    f = jnp.array([lam[0], lam[1], 1.0]) / rho
    J_f = jnp.array([[1 / rho, 0.0, -lam[0] / rho**2],
                     [0.0, 1 / rho, -lam[1] / rho**2],
                     [0.0, 0.0, -1 / rho**2]])
    return R_nA @ J_f, jnp.concatenate([skew(R_nA @ f), jnp.eye(3)], axis=1)


def anchored_error_jacobians(p_f_n, q_nA, p_nA):
    """``M_f`` (3x3), ``M_A`` (3x6): the error of `point_to_anchored` per point error and anchor
    error. With ``p_A = R_An d``, ``d = p_f_n - p_nA`` and ``J`` the derivative of
    ``[x/z, y/z, 1/z]``: ``M_f = J R_An``, ``M_A = -J R_An [[d x], I]``."""
    R_An = quat_to_rot(q_nA).T
    d = p_f_n - p_nA
    x, y, z = R_An @ d
    z = jnp.where(jnp.abs(z) < 1e-9, 1e-9, z)
    J = jnp.array([[1 / z, 0.0, -x / z**2],
                   [0.0, 1 / z, -y / z**2],
                   [0.0, 0.0, -1 / z**2]])
    M_f = J @ R_An
    return M_f, -M_f @ jnp.concatenate([skew(d), jnp.eye(3)], axis=1)


class LandmarkBlocks(NamedTuple):
    """One landmark observation's linearized measurement."""

    r: jnp.ndarray  # (2,) residual z - z_hat
    H_c: jnp.ndarray  # (2, 6) d z / d error of the observing clone
    H_A: jnp.ndarray  # (2, 6) d z / d error of the anchor clone (add H_c when it observes)
    H_lam: jnp.ndarray  # (2, 3) d z / d landmark error


def landmark_residual(xy, lam, q_nA, p_nA, q_nc, p_nc):
    """``z - z_hat`` (2,) of the landmark seen at ``xy`` by the camera ``(q_nc, p_nc)``."""
    p_f = anchored_to_point(lam, q_nA, p_nA)
    return xy - project(quat_to_rot(q_nc).T @ (p_f - p_nc))


def landmark_blocks(xy, lam, q_nA, p_nA, q_nc, p_nc) -> LandmarkBlocks:
    """Residual and Jacobians of one observation: ``H_c = J R_cn [[d x], I]`` as for an MSCKF
    feature, ``H_A = -J R_cn D_A``, ``H_lam = -J R_cn D_lam`` (`point_error_jacobians`)."""
    p_f = anchored_to_point(lam, q_nA, p_nA)
    R_cn = quat_to_rot(q_nc).T
    d = p_f - p_nc
    J_pi = projection_jacobian(R_cn @ d)
    H_p = J_pi @ R_cn
    D_lam, D_A = point_error_jacobians(lam, q_nA, p_nA)
    return LandmarkBlocks(xy - project(R_cn @ d),
                          jnp.concatenate([H_p @ skew(d), H_p], axis=1), -H_p @ D_A,
                          -H_p @ D_lam)


def replace_rows(P, transformed, mask, Q):
    """``T P T^T + Q``: ``T`` is the identity except the landmark rows where ``mask`` (3L,);
    ``transformed(M)`` gives those rows of ``T M`` (3L x n) for a matrix ``M`` (n x n); ``Q``
    (3L x 3L) is added where both rows are masked. Costs two row transforms, not a dense
    ``T P T^T``."""
    start = P.shape[0] - mask.shape[0]
    m = mask[:, None]
    X = P.at[start:, :].set(jnp.where(m, transformed(P), P[start:, :]))
    Y = X.at[:, start:].set(jnp.where(m.T, transformed(X.T).T, X[:, start:]))
    Y = Y.at[start:, start:].add(jnp.where(m & m.T, Q, 0.0))
    return 0.5 * (Y + Y.T)


def _clone_columns(slots, blocks, N: int):
    """(..., k, 6N): each (k x 6) block of ``blocks`` (..., k, 6) in the columns of its slot."""
    one_hot = jax.nn.one_hot(slots, N, dtype=blocks.dtype)
    return jnp.einsum("...n,...kc->...knc", one_hot, blocks).reshape(
        blocks.shape[:-1] + (CLONE_DIM * N,))


def _clone_state_rows(slots):
    """Covariance rows (..., 6) of the clones in window ``slots`` (...)."""
    return clone_index(jnp.asarray(slots)[..., None]) + jnp.arange(CLONE_DIM)


def _landmark_state_rows(N: int, L: int):
    """Covariance rows (L, 3) of each landmark slot, with ``N`` clone slots."""
    return (landmark_rows(N).start + LANDMARK_DIM * jnp.arange(L)[:, None]
            + jnp.arange(LANDMARK_DIM))


def _newest_clone(clones, excluded):
    """The window slot of the newest valid clone other than ``excluded``, and whether one
    exists."""
    frames = jnp.where(clones.valid & (jnp.arange(clones.valid.shape[0]) != excluded),
                       clones.frame, -1)
    return jnp.argmax(frames).astype(jnp.int32), jnp.max(frames) >= 0


def initialize(state: FilterState, points: PointInit, promote, promote_slot, fej: bool):
    """Delayed initialization of the landmarks ``promote_slot`` (K,) from the update rows where
    ``promote`` (K,) and the row is usable; anchored in the newest clone. Returns the state.
    Each slot first gathers the row it takes (at most one per frame), so the work is per
    landmark slot, not per update row."""
    c, lm = state.clones, state.landmarks
    N, L, K = c.valid.shape[0], lm.valid.shape[0], promote.shape[0]
    anchor, _ = _newest_clone(c, -1)
    q_A, p_A = c.q_nc[anchor], c.p_nc[anchor]
    q_fej, p_fej = first_estimates(c, state.calib)
    q_A_fej, p_A_fej = q_fej[anchor], p_fej[anchor]
    use = promote & points.usable & ~lm.valid[promote_slot]
    row = jnp.full(L, K, jnp.int32).at[jnp.where(use, promote_slot, L)].set(
        jnp.arange(K, dtype=jnp.int32), mode="drop")  # the row each slot takes (K: none)
    taken = row < K
    slot_points = jax.tree.map(lambda x: x[jnp.minimum(row, K - 1)], points)
    ahead = p_A + quat_to_rot(q_A)[:, 2]  # a finite stand-in for the slots not taken
    p_f, p_lin = (jnp.where(taken[:, None], x, ahead) for x in (slot_points.p_f_n,
                                                               slot_points.p_lin))
    lam = jax.vmap(lambda p: point_to_anchored(p, q_A, p_A))(p_f)
    # the first estimate and the Jacobians at the point where ``gain`` was taken, so that the
    # unobservable directions of the clones map onto the landmark's (none) exactly
    lam_fej = jax.vmap(lambda p: point_to_anchored(p, q_A_fej, p_A_fej))(p_lin)
    lin_q, lin_p = (q_A_fej, p_A_fej) if fej else (q_A, p_A)
    M_f, M_A = jax.vmap(lambda p: anchored_error_jacobians(p, lin_q, lin_p))(p_lin)
    # dlam = M_f (gain dx_c + w) + M_A dx_A
    C_l = jnp.einsum("lij,ljc->lic", M_f, slot_points.gain) + _clone_columns(anchor, M_A, N)
    Q_l = jnp.einsum("lij,ljk,lmk->lim", M_f, slot_points.cov, M_f)
    Q_full = jnp.einsum("lij,lm->limj", Q_l, jnp.eye(L)).reshape(LANDMARK_DIM * L, -1)
    C = C_l.reshape(LANDMARK_DIM * L, -1)
    P = jax.lax.cond(jnp.any(taken), lambda P: replace_rows(
        P, lambda M: C @ M[clone_rows(N)], jnp.repeat(taken, LANDMARK_DIM), Q_full),
        lambda P: P, state.P)

    def pick(x, old):
        return jnp.where(taken[:, None], x, old)

    landmarks = lm._replace(lam=pick(lam, lm.lam), lam_fej=pick(lam_fej, lm.lam_fej),
                            anchor=jnp.where(taken, anchor, lm.anchor), valid=lm.valid | taken,
                            last_frame=jnp.where(taken, -1, lm.last_frame))
    return state._replace(P=P, landmarks=landmarks)


def change_anchor(lam, q_old, p_old, q_new, p_new):
    """``lam`` (3,) in the anchor ``(q_old, p_old)`` re-expressed in ``(q_new, p_new)``."""
    return point_to_anchored(anchored_to_point(lam, q_old, p_old), q_new, p_new)


def change_anchor_jacobians(lam, q_old, p_old, q_new, p_new):
    """``G_lam`` (3x3), ``G_old`` (3x6), ``G_new`` (3x6): the error of `change_anchor` per the
    landmark's, the old anchor's and the new anchor's errors (`point_error_jacobians` then
    `anchored_error_jacobians`)."""
    D_lam, D_A = point_error_jacobians(lam, q_old, p_old)
    M_f, M_A = anchored_error_jacobians(anchored_to_point(lam, q_old, p_old), q_new, p_new)
    return M_f @ D_lam, M_f @ D_A, M_A


def reanchor(state: FilterState, slot, fej: bool) -> FilterState:
    """Move every landmark anchored in clone ``slot`` to the newest other clone (before
    ``slot`` is marginalized); one without another clone is dropped."""
    c, lm = state.clones, state.landmarks
    N, L = c.valid.shape[0], lm.valid.shape[0]
    new, exists = _newest_clone(c, slot)
    a = jnp.where(lm.valid, lm.anchor, new)  # empty slots: an identity change, finite
    lam = jax.vmap(change_anchor, (0, 0, 0, None, None))(lm.lam, c.q_nc[a], c.p_nc[a],
                                                          c.q_nc[new], c.p_nc[new])
    q_fej, p_fej = first_estimates(c, state.calib)
    lam_fej = jax.vmap(change_anchor, (0, 0, 0, None, None))(
        lm.lam_fej, q_fej[a], p_fej[a], q_fej[new], p_fej[new])
    q, p, x = (q_fej, p_fej, lm.lam_fej) if fej else (c.q_nc, c.p_nc, lm.lam)
    G_lam, G_old, G_new = jax.vmap(change_anchor_jacobians, (0, 0, 0, None, None))(
        x, q[a], p[a], q[new], p[new])
    move = lm.valid & (a == slot)
    keep = move & exists
    # the rows that change are those of the landmarks anchored in ``slot``: each is G_lam on
    # its own rows, G_old on the rows of ``slot`` and G_new on those of ``new``
    rows_l, rows_old, rows_new = (_landmark_state_rows(N, L), _clone_state_rows(slot),
                                  _clone_state_rows(new))

    def transformed(M):
        return (jnp.einsum("lij,ljn->lin", G_lam, M[rows_l])
                + jnp.einsum("lij,jn->lin", G_old, M[rows_old])
                + jnp.einsum("lij,jn->lin", G_new, M[rows_new])).reshape(LANDMARK_DIM * L, -1)

    P = jax.lax.cond(jnp.any(keep), lambda P: replace_rows(
        P, transformed, jnp.repeat(keep, LANDMARK_DIM), jnp.zeros((LANDMARK_DIM * L,) * 2)),
        lambda P: P, state.P)
    landmarks = lm._replace(lam=jnp.where(keep[:, None], lam, lm.lam),
                            lam_fej=jnp.where(keep[:, None], lam_fej, lm.lam_fej),
                            anchor=jnp.where(keep, new, lm.anchor))
    return drop(state._replace(P=P, landmarks=landmarks), move & ~exists)


@jax.jit
def landmark_positions(state: FilterState):
    """(L, 3) m: each landmark's point in n, NaN in empty slots."""
    c, lm = state.clones, state.landmarks
    a = lm.anchor
    p = jax.vmap(anchored_to_point)(lm.lam, c.q_nc[a], c.p_nc[a])
    return jnp.where(lm.valid[:, None], p, jnp.nan)


def drop(state: FilterState, mask) -> FilterState:
    """Marginalize the landmarks where ``mask`` (L,): zero their rows and columns."""
    start = landmark_rows(state.clones.valid.shape[0]).start
    keep = jnp.repeat(~mask, LANDMARK_DIM)

    def zeroed(P):
        P = P.at[start:, :].multiply(keep[:, None])
        return P.at[:, start:].multiply(keep[None, :])

    P = jax.lax.cond(jnp.any(mask), zeroed, lambda P: P, state.P)
    lm = state.landmarks
    return state._replace(P=P, landmarks=lm._replace(valid=lm.valid & ~mask))


def update(state: FilterState, slot, xy, seen, sigma2, fej: bool, tau_pixel=None):
    """EKF update with this frame's observations ``xy`` (L, 2) (normalized image units) of the
    landmarks where ``seen`` (L,), by the clone in window ``slot``; each observation gated at
    the 95 % chi-square (2 dof) quantile alone, always hard: a landmark stays in the state, so
    a down-weighted outlier (``filter.gate: huber``) would pull at it frame after frame (on
    the real V1_01 tracks the replay diverged).

    With ``tau_pixel`` (frames; None: white) a track's pixel error is correlated over time
    (`update.track_correlation`): ``e = a e_last + sqrt(1 - a^2) w`` with ``a = exp(-frames
    since the last fused observation / tau_pixel)``, so each observation is fused differenced
    against the landmark's last one, ``(z - a z_last) / sqrt(1 - a^2)``, whose error is white
    and independent of every earlier one (its Jacobian has a fourth block, on the last
    observation's clone). ``a = 0`` (none since the landmark's initialization, or its clone
    gone): the observation as it is. Returns (state, used (L,) bool, the NIS of the fused
    observations together)."""
    c, lm = state.clones, state.landmarks
    N, L = c.valid.shape[0], lm.valid.shape[0]
    active = lm.valid & seen
    # empty slots get a finite stand-in: 1 m ahead of the observing camera, anchored in it
    lam = jnp.where(lm.valid[:, None], lm.lam, jnp.array([0.0, 0.0, 1.0]))
    lam_fej = jnp.where(lm.valid[:, None], lm.lam_fej, jnp.array([0.0, 0.0, 1.0]))
    lm = lm._replace(anchor=jnp.where(lm.valid, lm.anchor, slot))
    q_lin, p_lin = first_estimates(c, state.calib) if fej else (c.q_nc, c.p_nc)
    x_lin = lam_fej if fej else lam

    def blocks_at(z, s):  # each landmark's blocks seen at ``z`` by the clones ``s`` (L,)
        blocks = jax.vmap(lambda z, x, a, s: landmark_blocks(
            z, x, q_lin[a], p_lin[a], q_lin[s], p_lin[s]))(z, x_lin, lm.anchor, s)
        if fej:
            blocks = blocks._replace(r=jax.vmap(lambda z, x, a, s: landmark_residual(
                z, x, c.q_nc[a], c.p_nc[a], c.q_nc[s], c.p_nc[s]))(z, lam, lm.anchor, s))
        return blocks

    b = blocks_at(xy, jnp.full(L, slot))
    r, H_c, H_A, H_lam = b.r, b.H_c, b.H_A, b.H_lam
    # each observation's Jacobian has three blocks (the observing clone, the anchor, the
    # landmark) and, differenced, a fourth (the last observation's clone); H P and H P H^T
    # are gathered from those rows and columns of P
    P = state.P
    n = P.shape[0]
    rows_c = _clone_state_rows(slot)  # (6,)
    per_landmark = [(H_A, _clone_state_rows(lm.anchor)), (H_lam, _landmark_state_rows(N, L))]
    if tau_pixel is not None:
        last = jnp.where(lm.last_frame >= 0, lm.last_slot, slot)
        has_last = ((lm.last_frame >= 0) & c.valid[last] & (c.frame[last] == lm.last_frame)
                    & (last != slot))
        a = lag_correlation(c.frame[slot] - lm.last_frame, has_last, tau_pixel)[:, None, None]
        scale = 1.0 / jnp.sqrt(1.0 - a**2)
        then = blocks_at(lm.last_xy, last)
        r = (scale * (r[:, :, None] - a * then.r[:, :, None]))[:, :, 0]
        H_c = scale * H_c
        per_landmark = [(scale * (H - a * H_then), rows) for (H, rows), H_then in
                        zip(per_landmark, (then.H_A, then.H_lam))]
        per_landmark.append((-scale * a * then.H_c, _clone_state_rows(last)))
    HP = jnp.einsum("lkc,cn->lkn", H_c, P[rows_c]) + sum(
        jnp.einsum("lkc,lcn->lkn", H, P[rows]) for H, rows in per_landmark)  # (L, 2, n)
    S = jnp.einsum("lkc,mjc->lkmj", HP[:, :, rows_c], H_c) + sum(
        jnp.einsum("lkmc,mjc->lkmj", HP[:, :, rows], H) for H, rows in per_landmark)
    S_own = jnp.einsum("lklj->lkj", S) + sigma2 * jnp.eye(2)
    S_own_inv = jax.vmap(inv_spd)(S_own)
    nis = jnp.einsum("lk,lkj,lj->l", r, S_own_inv, r)
    threshold = chi2_quantile_95(2)
    used = active & (nis < threshold)

    def fuse(state):
        w = used.astype(P.dtype)
        HP_w = (HP * w[:, None, None]).reshape(2 * L, n)
        S_w = (S * w[:, None, None, None] * w[None, None, :, None]).reshape(2 * L, 2 * L)
        r_w = (r * w[:, None]).reshape(2 * L)
        # S = C C^T; with W = C^-1 H P and u = C^-1 r: K H P = W^T W, K r = W^T u
        C = jnp.linalg.cholesky(S_w + sigma2 * jnp.eye(2 * L))
        Wu = jax.scipy.linalg.solve_triangular(C, jnp.concatenate([HP_w, r_w[:, None]], axis=1),
                                               lower=True)
        W, u = Wu[:, :n], Wu[:, n]
        P_new = P - W.T @ W
        state = apply_correction(state._replace(P=0.5 * (P_new + P_new.T)), W.T @ u)
        return state, u @ u

    state, nis_joint = jax.lax.cond(jnp.any(used), fuse,
                                    lambda s: (s, jnp.zeros((), P.dtype)), state)
    if tau_pixel is not None:
        kept = state.landmarks
        state = state._replace(landmarks=kept._replace(
            last_xy=jnp.where(used[:, None], xy, kept.last_xy),
            last_slot=jnp.where(used, slot, kept.last_slot),
            last_frame=jnp.where(used, c.frame[slot], kept.last_frame)))
    return state, used, nis_joint
