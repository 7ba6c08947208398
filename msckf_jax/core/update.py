"""MSCKF measurement update, eq (32)-(36) and DESIGN.md section 2 step 7.

For each feature: residuals ``r = z - z_hat`` and Jacobians ``H_x`` (2x6 per observing clone)
and ``H_f``; projection on the left null space of ``H_f`` (``2M - 3`` rows); a chi-square test
at 95 % that rejects a feature beyond it (``filter.gate: hard``) or down-weights it (``huber``: its
noise inflated by ``sqrt(NIS / c)``, the IRLS weight of Huber's cost on the Mahalanobis norm,
continuous in the noise, so a gradient sees the features an overconfident filter gates). The
features are fused in information form: with ``A = sum H0^T H0 / s^2``
and ``b = sum H0^T r0 / s^2`` the update ``dx = (I + P A)^-1 P b``, ``P+ = (I + P A)^-1 P``
(symmetrized) equals the Kalman update of the stacked projected rows (the QR-compressed one),
needs no inverse of P (empty slots are zero), and never forms the stacked rows; it is solved
in the window's 6N dimensions alone (`_information_update`). Because each ``H_x`` is block
diagonal over clones, ``H0^T H0 = H_x^T H_x - (H_f^T H_x)^T F^-1 (H_f^T H_x)`` with
``F = H_f^T H_f`` (3x3): the diagonal blocks per feature, the rank-3 terms of all features in
one product (`projected_information`). No QR; why: see `linalg`.

A track's pixel error may be correlated over time (``filter.correlated_tracks``, over
``noise.tau_pixel`` frames: observations d frames apart correlate by ``exp(-d / tau_pixel)``,
`TrackCorrelation`): each feature's rows are then whitened before the projection
(`_null_space_terms`), the generalized least squares of that covariance, exactly; a whitened
row has blocks on its clone and on the track's previous observation's, so the information
gains the blocks between them. Off by default (white; the program as without it). Measured:
on the shipped real V1_01 tracks the innovations' likelihood is far higher with a correlation
(-57.2 nats per frame at 50 frames and 1 px against -49.3 white) and the replay at 50 frames
0.0154 m against 0.0169 m white; on ten rendered 40 s flights through this frontend the mean
ATE is 0.0096 m at 50 frames against 0.0073 m white, hence off.
"""

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from msckf_jax.config import GATES
from msckf_jax.core.augment import first_estimates
from msckf_jax.core.geometry import quat_from_rotvec, quat_mul, quat_normalize, quat_to_rot, skew
from msckf_jax.core.linalg import inv_logdet_spd, inv_spd, spd_quadratic_logdet
from msckf_jax.core.state import (
    BA,
    BG,
    CLONE_DIM,
    EXT_POS,
    EXT_ROT,
    IMU_DIM,
    LANDMARK_DIM,
    POS,
    TIME_OFFSET,
    VEL,
    FilterState,
    clone_rows,
    landmark_rows,
)
from msckf_jax.core.triangulate import LOW_PARALLAX, OK, TOO_FEW_OBSERVATIONS, triangulate

LOG_2PI = math.log(2.0 * math.pi)
Z95 = 1.6448536269514722  # standard normal 95 % quantile
Z975 = 1.959963984540054  # standard normal 97.5 % quantile
UPDATE_CHUNK = 8  # update rows per step of `msckf_update`'s loop
MAX_CONDITION = 1e12  # trace(F) trace(F^-1) of a usable feature's F = H_f^T H_f (about
#                        2 / parallax^2 in rad: 1e4 at 1 deg; 1e12 is a singular F)


class FeatureBlocks(NamedTuple):
    """One feature's linearized measurement, per window slot."""

    r: jnp.ndarray  # (N, 2) residual z - z_hat (zero where unobserved)
    H_c: jnp.ndarray  # (N, 2, 6) d z / d [phi_C, dp_C] of each clone
    H_f: jnp.ndarray  # (N, 2, 3) d z / d p_f_n


class PointInit(NamedTuple):
    """What `msckf_update` leaves for initializing landmarks from its rows
    (`msckf_jax.core.slam.initialize`)."""

    p_f_n: jnp.ndarray  # (K, 3) m, the triangulated point shifted by the update's correction
    p_lin: jnp.ndarray  # (K, 3) m, the triangulated point itself: where ``gain`` is taken
    gain: jnp.ndarray  # (K, 3, 6N) d point error / d clone errors, ``F^-1 H_f^T H_x``
    cov: jnp.ndarray  # (K, 3, 3) m^2, the point error's own noise ``s^2 F^-1``
    usable: jnp.ndarray  # (K,) bool, triangulated and accepted by the gate


class UpdateReport(NamedTuple):
    """What one update did, per candidate feature."""

    status: jnp.ndarray  # (K,) triangulation status code
    accepted: jnp.ndarray  # (K,) bool, passed triangulation and the gate
    nis: jnp.ndarray  # (K,) normalized innovation squared of the projected residual
    dof: jnp.ndarray  # (K,) 2M - 3
    nll: jnp.ndarray  # (K,) `robust_nll` of each usable feature (nats; 0 where unusable)


def chi2_quantile(dof, z):
    """Quantile of chi-square with ``dof`` degrees of freedom at the standard normal quantile
    ``z`` (Wilson-Hilferty)."""
    k = jnp.maximum(dof, 1).astype(jnp.float64)
    return k * (1.0 - 2.0 / (9.0 * k) + z * jnp.sqrt(2.0 / (9.0 * k))) ** 3


def chi2_quantile_95(dof):
    """95 % quantile of chi-square with ``dof`` degrees of freedom (Wilson-Hilferty)."""
    return chi2_quantile(dof, Z95)


def robust_weight(nis, threshold, gate: str):
    """Weight (0..1) of a measurement's information given its NIS: ``hard``, 1 below
    ``threshold`` and 0 beyond; ``huber``, 1 below and ``sqrt(threshold / nis)`` beyond (the
    IRLS weight of `huber_cost`; its noise covariance divided by the weight)."""
    if gate == "hard":
        return (nis < threshold).astype(jnp.float64)
    if gate == "huber":
        return jnp.where(nis < threshold, 1.0, jnp.sqrt(threshold / jnp.maximum(nis, threshold)))
    raise ValueError(f"unknown gate {gate!r}: expected one of {GATES}")


def huber_cost(nis, threshold):
    """Huber's cost of a Mahalanobis norm: ``nis`` below ``threshold``, ``2 sqrt(threshold
    nis) - threshold`` beyond (continuous, with a continuous derivative)."""
    return jnp.where(nis < threshold, nis,
                     2.0 * jnp.sqrt(threshold * jnp.maximum(nis, threshold)) - threshold)


def robust_nll(nis, logdet, dof):
    """``0.5 (huber_cost(NIS) + log det S + dof log 2 pi)`` (nats): the negative
    log-likelihood of an innovation with a Huber tail beyond the 95 % chi-square quantile, so
    that an outlier costs in proportion to its norm, not its square."""
    return 0.5 * (huber_cost(nis, chi2_quantile_95(dof)) + logdet + dof * LOG_2PI)


def project(p_c):
    """Normalized image coordinates of camera-frame points (..., 3)."""
    z = p_c[..., 2:3]
    z = jnp.where(jnp.abs(z) < 1e-9, 1e-9, z)
    return p_c[..., :2] / z


def projection_jacobian(p_c):
    """dz/dp_c (..., 2, 3) = (1/Z) [[1, 0, -X/Z], [0, 1, -Y/Z]] (the seed lacks the 1/Z)."""
    x, y, z = p_c[..., 0], p_c[..., 1], p_c[..., 2]
    z = jnp.where(jnp.abs(z) < 1e-9, 1e-9, z)
    zero = jnp.zeros_like(z)
    return jnp.stack([
        jnp.stack([1 / z, zero, -x / z**2], -1),
        jnp.stack([zero, 1 / z, -y / z**2], -1),
    ], -2)


def _in_cameras(p_f_n, q_nc, p_nc):
    """``R_nc`` (N, 3, 3), ``d_n = p_f_n - p_nc`` (N, 3) and the point in each camera (N, 3)."""
    R_nc = quat_to_rot(q_nc)
    d_n = p_f_n - p_nc
    return R_nc, d_n, jnp.einsum("iba,ib->ia", R_nc, d_n)


def feature_residuals(p_f_n, xy, obs, q_nc, p_nc):
    """Residuals ``z - z_hat`` (N, 2) of a point ``p_f_n`` in every slot (zero where unobserved)."""
    return (xy - project(_in_cameras(p_f_n, q_nc, p_nc)[2])) * obs.astype(xy.dtype)[:, None]


def feature_blocks(p_f_n, xy, obs, q_nc, p_nc) -> FeatureBlocks:
    """Residuals and Jacobians eq (32)-(36) for a point ``p_f_n`` in every slot."""
    R_nc, d_n, p_c = _in_cameras(p_f_n, q_nc, p_nc)
    J_pi = projection_jacobian(p_c)
    R_cn = jnp.swapaxes(R_nc, -1, -2)
    H_phi = J_pi @ R_cn @ skew(d_n)
    H_dp = J_pi @ R_cn
    m = obs.astype(xy.dtype)
    r = (xy - project(p_c)) * m[:, None]
    H_c = jnp.concatenate([H_phi, H_dp], -1) * m[:, None, None]
    return FeatureBlocks(r, H_c, H_dp * m[:, None, None])


class TrackCorrelation(NamedTuple):
    """The exponential correlation of one track's pixel error over time: observation ``i`` and
    the track's previous one, in slot ``pred[i]``, correlate by ``a[i]`` (0 for the first)."""

    pred: jnp.ndarray  # (N,) int, slot of the track's previous observation (any where none)
    succ: jnp.ndarray  # (N,) int, slot of its next observation (any where none)
    a: jnp.ndarray  # (N,) ``exp(-frames apart / tau_pixel)``, 0 where no previous observation
    has_succ: jnp.ndarray  # (N,) bool, a next observation exists


def lag_correlation(frames_apart, has, tau_pixel):
    """``exp(-frames_apart / tau_pixel)`` where ``has`` (an earlier observation exists), else 0
    (finite, with a finite gradient, wherever ``frames_apart`` is not meaningful)."""
    lag = jnp.where(has, frames_apart, 1).astype(jnp.float64)
    return jnp.where(has, jnp.exp(-lag / tau_pixel), 0.0)


def track_correlation(obs, frame, tau_pixel) -> TrackCorrelation:
    """`TrackCorrelation` of a track seen in the slots ``obs`` (N,) of clones of frame indices
    ``frame`` (N,), its error correlated as ``exp(-|frames apart| / tau_pixel)`` (frames)."""
    earlier = obs[None, :] & (frame[None, :] < frame[:, None])
    pred = jnp.argmax(jnp.where(earlier, frame[None, :], -1), axis=1)
    later = earlier.T & obs[None, :]  # later[i, j]: j observed after observed i
    succ = jnp.argmin(jnp.where(later, frame[None, :], jnp.iinfo(frame.dtype).max), axis=1)
    has = obs & jnp.any(earlier, axis=1)
    return TrackCorrelation(pred, succ, lag_correlation(frame - frame[pred], has, tau_pixel),
                            jnp.any(later, axis=1))


class NullSpaceTerms(NamedTuple):
    """One feature's null-space-projected measurement, in the pieces its information is
    summed from (`projected_information`)."""

    HtH: jnp.ndarray  # (N, 6, 6) each clone's diagonal block of ``H_x^T H_x``
    cross: jnp.ndarray | None  # (N, 6, 6) the block of ``H_x^T H_x`` between clone i and
    #                            ``pred[i]`` (None: white)
    pred: jnp.ndarray | None  # (N, N) one-hot of `TrackCorrelation.pred` (None: white)
    B: jnp.ndarray  # (3, 6N) ``H_f^T H_x``
    F_inv: jnp.ndarray  # (3, 3) ``(H_f^T H_f)^-1``
    gain: jnp.ndarray  # (3, 6N) ``F^-1 B``: d point error / d clone errors
    vec: jnp.ndarray  # (6N,) projected information vector ``H0^T r0``
    nis: jnp.ndarray  # () NIS of the projected residual
    logdet: jnp.ndarray  # () log det S0, of the track's own (correlated) noise


def _null_space_terms(blocks: FeatureBlocks, P_cc, sigma2, corr: TrackCorrelation | None = None
                      ) -> NullSpaceTerms:
    """`NullSpaceTerms` of one feature: the pieces of its projected information
    ``H0^T H0 = H_x^T H_x - B^T F^-1 B`` (``F = H_f^T H_f``, ``B = H_f^T H_x``), ``H0^T r0``,
    the NIS and log det S0, of its rows whitened for the correlation ``corr`` (None: white,
    the rows as they are).

    Whitening: the track's error ``e_i = a_i e_pred(i) + sqrt(1 - a_i^2) w_i`` (an exponential
    correlation over time, ``w`` white of variance ``s^2``) is white after
    ``(e_i - a_i e_pred(i)) / sqrt(1 - a_i^2)``, applied to ``r``, ``H_f`` and ``H_x`` alike:
    a whitened row has the blocks ``D_i`` on clone i and ``E_i`` on clone ``pred(i)``.
    The projector on the left null space of the whitened
    ``H_f`` is ``Pi = I - U H_f^T = V V^T`` with ``U = H_f F^-1``. The gate uses ``S = Pi H_x P
    H_x^T Pi + s^2 I`` (2N square), whose inverse is ``V S0^-1 V^T + (I - Pi) / s^2``: hence
    ``(Pi r)^T S^-1 (Pi r) = r0^T S0^-1 r0`` and ``log det S = log det S0 + 3 log s^2``.
    ``Pi X Pi`` is formed as the rank-3 corrections of ``X = H_x P H_x^T``, not as two (2N)^3
    products. S0 is (2N - 3) square: the rows of unobserved slots add ``sigma2`` eigenvalues to
    it. The log det returned is the restricted likelihood's, comparable across correlations:
    ``log det S0 + log det F_w - log det F - 2 log det W`` (``W``: the whitening, ``F_w`` of the
    whitened ``H_f``).
    """
    N = blocks.r.shape[0]
    white = corr is None
    if white:
        def whiten(x):
            return x

        G = blocks.H_c  # each row's block on its clone
    else:
        p, a = corr.pred, corr.a
        s = 1.0 / jnp.sqrt(1.0 - a**2)

        def whiten(x):  # the whitening W of rows (N, 2, ...), each slot's by its pred(i)'s
            sa = (s * a).reshape((N,) + (1,) * (x.ndim - 1))
            return s.reshape(sa.shape) * x - sa * x[p]

        # each whitened row's blocks [D_i, E_i] on the clones (i, pred(i))
        G = jnp.concatenate([s[:, None, None] * blocks.H_c,
                             -(s * a)[:, None, None] * blocks.H_c[p]], axis=-1)
    r = whiten(blocks.r).reshape(2 * N)
    H_fw = whiten(blocks.H_f)
    H_f = H_fw.reshape(2 * N, 3)
    F_inv, logdet_f = inv_logdet_spd(H_f.T @ H_f)
    # the blocks' products with themselves, H_f and r in one go
    GtG = jnp.einsum("ika,ikb->iab", G, G)
    GtH = jnp.einsum("ika,ikb->iab", G, jnp.concatenate([H_fw, r.reshape(N, 2, 1)], -1))
    HtH, own, cross, pred = GtG[:, :6, :6], GtH[:, :6], None, None
    if not white:
        def to_pred(x):  # rows' terms (N, ...) on their pred(i) slot: each slot's successor's
            return jnp.where(corr.has_succ.reshape((N,) + (1,) * (x.ndim - 1)), x[corr.succ],
                             0.0)

        HtH, own = HtH + to_pred(GtG[:, 6:, 6:]), own + to_pred(GtH[:, 6:])
        cross, pred = GtG[:, :6, 6:], jax.nn.one_hot(p, N, dtype=blocks.r.dtype)
    # own (N, 6, 4): B^T and H_x^T r per clone; B = H_f^T H_x (3 x 6N)
    B = jnp.transpose(own[:, :, :3], (2, 0, 1)).reshape(3, CLONE_DIM * N)
    Htr = own[:, :, 3].reshape(CLONE_DIM * N)
    gain = F_inv @ B
    vec = Htr - gain.T @ (H_f.T @ r)
    # X = H_x P H_x^T of the whitened rows: W X0 W^T, X0 that of the rows as they are (from
    # their 2x6 blocks), then Pi X Pi = X - U Y^T - Y U^T + U (H_f^T Y) U^T
    P_blocks = P_cc.reshape(N, CLONE_DIM, N, CLONE_DIM)
    X = jnp.einsum("iab,ibjc,jdc->iajd", blocks.H_c, P_blocks, blocks.H_c)
    if not white:
        X = jnp.swapaxes(whiten(jnp.swapaxes(whiten(X), 0, 2)), 0, 2)
    X = X.reshape(2 * N, 2 * N)
    U = H_f @ F_inv
    Y = X @ H_f
    S = X - U @ Y.T - Y @ U.T + U @ (H_f.T @ Y) @ U.T + sigma2 * jnp.eye(2 * N)
    nis, logdet = spd_quadratic_logdet(0.5 * (S + S.T), r - U @ (H_f.T @ r))
    logdet = logdet - 3 * jnp.log(sigma2)
    if not white:
        H_f0 = blocks.H_f.reshape(2 * N, 3)
        logdet = (logdet + logdet_f - inv_logdet_spd(H_f0.T @ H_f0)[1]
                  - 4 * jnp.sum(jnp.log(s)))
    return NullSpaceTerms(HtH, cross, pred, B, F_inv, gain, vec, nis, logdet)


def projected_information(terms: NullSpaceTerms, weight):
    """``sum_k weight_k H0_k^T H0_k`` (6N x 6N) of features ``k`` (`NullSpaceTerms` with a
    leading axis K; ``weight`` (K,)): the clones' diagonal blocks and, for correlated tracks,
    those between each clone and its predecessor in a track, less one (6N x 3K) by (3K x 6N)
    product of the ``B`` and the gains."""
    N = terms.HtH.shape[1]
    n = CLONE_DIM * N
    info = jnp.einsum("k,kiab,ij->iajb", weight, terms.HtH, jnp.eye(N)).reshape(n, n)
    if terms.cross is not None:
        off = jnp.einsum("k,kiab,kij->iajb", weight, terms.cross, terms.pred).reshape(n, n)
        info = info + off + off.T
    return info - jnp.einsum("k,kai,kaj->ij", weight, terms.B, terms.gain)


class _Rows(NamedTuple):
    """What `_feature_rows` finds for a block of update rows, and their summed information."""

    report: UpdateReport  # per row
    p_f_n: jnp.ndarray  # (C, 3) m, the triangulated (or stand-in) points
    gain: jnp.ndarray  # (C, 3, 6N) `NullSpaceTerms.gain`
    F_inv: jnp.ndarray  # (C, 3, 3) `NullSpaceTerms.F_inv`
    A_cc: jnp.ndarray  # (6N, 6N) the rows' weighted projected information
    b_c: jnp.ndarray  # (6N,) and information vector


def _feature_rows(state: FilterState, rows, row_valid, P_cc, poses_lin, sigma2, tau_pixel,
                  fcfg, max_error) -> _Rows:
    """Triangulation, null-space terms, gate and robust weight of the table rows ``rows``
    where ``row_valid``, all against the prior ``P_cc`` (so that blocks of rows are
    independent); ``poses_lin``: the clones' poses the Jacobians are taken at."""
    c, tab = state.clones, state.tracks
    xy, obs = tab.xy[rows], tab.obs[rows] & row_valid[:, None]
    tri = jax.vmap(lambda a, o: triangulate(a, o, c.frame, c.q_nc, c.p_nc, c.valid, fcfg,
                                            max_error))(xy, obs)
    usable = (tri.status == OK) & row_valid
    # unusable features get a finite stand-in point (1 m along the anchor's optical axis)
    axis_n = quat_to_rot(c.q_nc[tri.anchor])[:, :, 2]
    p_f_n = jnp.where(usable[:, None], tri.p_f_n, c.p_nc[tri.anchor] + axis_n)
    obs = obs & usable[:, None]
    blocks = jax.vmap(lambda p, a, o: feature_blocks(p, a, o, *poses_lin))(p_f_n, xy, obs)
    if fcfg.fej:  # Jacobians at the clones' first estimates, residuals at the estimates
        blocks = blocks._replace(r=jax.vmap(
            lambda p, a, o: feature_residuals(p, a, o, c.q_nc, c.p_nc))(p_f_n, xy, obs))
    # an unusable feature has H_f = 0, whose F = H_f^T H_f is singular (NaN, also in gradients):
    # give it a full-rank stand-in; its weight, NIS and log det are masked, so no result changes
    stand_in = jnp.zeros(blocks.H_f.shape[1:]).at[0, :, :2].set(jnp.eye(2)).at[1, 0, 2].set(1.0)
    blocks = blocks._replace(H_f=jnp.where(usable[:, None, None, None], blocks.H_f, stand_in))
    corr = (jax.vmap(lambda o: track_correlation(o, c.frame, tau_pixel))(obs)
            if fcfg.correlated_tracks else None)
    terms = jax.vmap(lambda b, k: _null_space_terms(b, P_cc, sigma2, k))(blocks, corr)
    # a feature with no parallax at the Jacobians' poses (the first estimates, with FEJ) has a
    # singular F: unusable, its terms zeroed (a weight of 0 times NaN reaches every sum); the
    # trace of the rows' F times that of the whitened one's inverse, within (1 + a) / (1 - a)
    # of the whitened F's condition
    trace_F = jnp.sum(blocks.H_f * blocks.H_f, axis=(1, 2, 3))
    posed = (trace_F * jnp.trace(terms.F_inv, axis1=1, axis2=2) < MAX_CONDITION) & jnp.isfinite(
        terms.nis + terms.logdet)
    terms = jax.tree.map(lambda x: jnp.where(posed.reshape((-1,) + (1,) * (x.ndim - 1)), x, 0.0),
                         terms)
    status = jnp.where(usable & ~posed, LOW_PARALLAX, tri.status)
    usable = usable & posed
    nis = terms.nis
    dof = 2 * jnp.sum(obs, axis=1) - 3
    threshold = chi2_quantile_95(dof)
    accepted = usable & (nis < threshold)
    weight = jnp.where(usable, robust_weight(nis, threshold, fcfg.gate), 0.0) / sigma2
    # log det over the 2M - 3 observed dimensions: drop the unobserved slots' sigma2 eigenvalues
    logdet = terms.logdet - (2 * c.valid.shape[0] - 3 - dof) * jnp.log(sigma2)
    nll = jnp.where(usable, robust_nll(nis, logdet, dof), 0.0)
    report = UpdateReport(status, accepted, jnp.where(usable, nis, 0.0), dof, nll)
    return _Rows(report, p_f_n, terms.gain, terms.F_inv, projected_information(terms, weight),
                 jnp.einsum("k,ki->i", weight, terms.vec))


def msckf_update(state: FilterState, rows, row_valid, noise, fcfg, pixel_focal):
    """EKF update with the features in table ``rows`` (K,) where ``row_valid``.

    The rows are taken `UPDATE_CHUNK` at a time (`_feature_rows`, in a loop that skips a block
    without a valid row), their information summed, and the state updated once: one compiled
    program serves any number of features, at the cost of the blocks they fill.
    ``pixel_focal``: focal length (px) converting ``noise.pixel_noise`` to normalized units.
    Returns the corrected state, an `UpdateReport` and the rows' `PointInit`.
    """
    c = state.clones
    K = rows.shape[0]
    size = min(UPDATE_CHUNK, K)
    blocks = -(-K // size)
    rows = jnp.pad(rows, (0, blocks * size - K))
    row_valid = jnp.pad(row_valid, (0, blocks * size - K))
    sigma2 = (noise.pixel_noise / pixel_focal) ** 2
    window = clone_rows(c.valid.shape[0])
    P_cc = state.P[window, window]
    poses_lin = first_estimates(c, state.calib) if fcfg.fej else (c.q_nc, c.p_nc)

    def block(i):
        return _feature_rows(state, jax.lax.dynamic_slice_in_dim(rows, i * size, size),
                             jax.lax.dynamic_slice_in_dim(row_valid, i * size, size), P_cc,
                             poses_lin, sigma2, noise.tau_pixel, fcfg,
                             fcfg.max_reprojection_px / pixel_focal)

    def per_row(found: _Rows):
        return found.report, found.p_f_n, found.gain, found.F_inv

    # a block without a valid row: what its rows would report (no observation: 2 x 0 - 3
    # degrees of freedom), no information
    skipped = jax.tree.map(jnp.zeros_like, jax.eval_shape(block, 0))
    skipped = skipped._replace(report=skipped.report._replace(
        status=jnp.full_like(skipped.report.status, TOO_FEW_OBSERVATIONS),
        dof=jnp.full_like(skipped.report.dof, -3)))

    def body(i, carry):
        rows_found, A_cc, b_c = carry
        found = jax.lax.cond(jnp.any(jax.lax.dynamic_slice_in_dim(row_valid, i * size, size)),
                             block, lambda _: skipped, i)
        rows_found = jax.tree.map(
            lambda buf, x: jax.lax.dynamic_update_slice_in_dim(buf, x, i * size, 0),
            rows_found, per_row(found))
        return rows_found, A_cc + found.A_cc, b_c + found.b_c

    start = jax.tree.map(lambda x: jnp.concatenate([x] * blocks), per_row(skipped))
    (report, p_f_n, gain, F_inv), A_cc, b_c = jax.lax.fori_loop(
        0, blocks, body, (start, skipped.A_cc, skipped.b_c))
    state, dx = _information_update(state, A_cc, b_c)
    points = PointInit(p_f_n - gain @ dx[window], p_f_n, gain, sigma2 * F_inv, report.accepted)
    return state, *jax.tree.map(lambda x: x[:K], (report, points))


def _information_update(state: FilterState, A_cc, b_c):
    """Posterior of the clone-block information ``A_cc``, ``b_c`` and error feedback; returns
    (state, the applied error estimate).

    ``(I + P E A E^T)^-1 P`` (``E``: the window's columns) by the push-through identity:
    with ``M = (I + A P_cc)^-1 A`` (one 6N-square solve, not one of the whole state),
    ``P+ = P - P_xc M P_cx`` and ``dx = P_xc (b - M P_cc b)``."""
    P = state.P
    window = clone_rows(state.clones.valid.shape[0])
    P_xc = P[:, window]
    P_cc = P_xc[window]
    m = P_cc.shape[0]
    # one solve for both right-hand sides: its LAPACK calls stay one chain (see `linalg`)
    X = jnp.linalg.solve(jnp.eye(m) + A_cc @ P_cc,
                         jnp.concatenate([A_cc, (A_cc @ (P_cc @ b_c))[:, None]], axis=1))
    M, Mb = 0.5 * (X[:, :m] + X[:, :m].T), X[:, m]
    P_new = P - P_xc @ M @ P_xc.T
    dx = P_xc @ (b_c - Mb)
    return apply_correction(state._replace(P=0.5 * (P_new + P_new.T)), dx), dx


def apply_correction(state: FilterState, dx) -> FilterState:
    """Feed the estimated error ``dx`` back into the nominal state (estimate minus error)."""
    nav = state.nav
    nav = nav._replace(
        q_nb=quat_normalize(quat_mul(quat_from_rotvec(dx[0:3]), nav.q_nb)),
        v_n=nav.v_n - dx[VEL],
        p_n=nav.p_n - dx[POS],
        bg_b=nav.bg_b + dx[BG],
        ba_b=nav.ba_b + dx[BA],
    )
    cal = state.calib
    calib = cal._replace(
        q_bc=quat_normalize(quat_mul(quat_from_rotvec(dx[EXT_ROT]), cal.q_bc)),
        p_bc=cal.p_bc - dx[EXT_POS],
        time_offset_s=cal.time_offset_s - dx[TIME_OFFSET],
    )
    c, lm = state.clones, state.landmarks
    N = c.valid.shape[0]
    d = dx[clone_rows(N)].reshape(-1, CLONE_DIM) * c.valid[:, None]
    clones = c._replace(
        q_nc=quat_normalize(quat_mul(quat_from_rotvec(d[:, 0:3]), c.q_nc)),
        p_nc=c.p_nc - d[:, 3:6],
    )
    d_lam = dx[landmark_rows(N)].reshape(-1, LANDMARK_DIM) * lm.valid[:, None]
    return state._replace(nav=nav, calib=calib, clones=clones,
                          landmarks=lm._replace(lam=lm.lam - d_lam))


def zero_motion_residual(nav, gyro_mean_b, accel_mean_b, gravity: float):
    """``r`` (6,) of the zero-motion hypothesis: ``[gyro - bg_b, accel - ba_b - R_nb^T g_up]``
    (rad/s, m/s^2), zero at rest up to noise; ``g_up = [0, 0, gravity]``."""
    f_rest_b = quat_to_rot(nav.q_nb).T @ jnp.array([0.0, 0.0, gravity])
    return jnp.concatenate([gyro_mean_b - nav.bg_b, accel_mean_b - nav.ba_b - f_rest_b])


def zero_motion_jacobian(nav, gravity: float):
    """``H`` (6 x 15): d r / d error of `zero_motion_residual` at rest.

    With ``bg_true = bg_est + eps`` the gyro rows are ``I`` on ``eps_b``; with
    ``R_true^T = R_est^T (I - [phi x])`` the accel rows are ``R_nb^T [g_up x]`` on ``phi`` and
    ``I`` on ``nabla_b``.
    """
    R_bn = quat_to_rot(nav.q_nb).T
    H = jnp.zeros((6, IMU_DIM)).at[0:3, BG].set(jnp.eye(3)).at[3:6, BA].set(jnp.eye(3))
    return H.at[3:6, 0:3].set(R_bn @ skew(jnp.array([0.0, 0.0, gravity])))


def zero_motion_test(state: FilterState, gyro_mean_b, accel_mean_b, window_s, noise,
                     gravity: float, multiplier: float):
    """Whether the IMU means over ``window_s`` (s) agree with rest: the chi-square (6 dof, 95 %)
    of `zero_motion_residual` under the state covariance plus white noise of the densities
    times ``multiplier``, averaged over the window. Returns (passed, NIS)."""
    nav = state.nav
    r = zero_motion_residual(nav, gyro_mean_b, accel_mean_b, gravity)
    H = zero_motion_jacobian(nav, gravity)
    T = jnp.maximum(window_s, 1e-9)
    R = (multiplier**2 / T) * jnp.diag(jnp.concatenate([
        jnp.full(3, noise.gyro_noise_density**2), jnp.full(3, noise.accel_noise_density**2)]))
    P_ii = state.P[:IMU_DIM, :IMU_DIM]
    nis, _ = spd_quadratic_logdet(H @ P_ii @ H.T + R, r)
    return (window_s > 0) & (nis < chi2_quantile_95(6)), nis


def try_zero_velocity(state: FilterState, gyro_mean_b, accel_mean_b, window_s, noise,
                      gravity: float, multiplier: float, gate: str = "hard"):
    """`zero_velocity_update` if `zero_motion_test` passes; returns (state, applied, and the
    `robust_nll` of the zero-velocity innovation, whether applied or not)."""
    still, _ = zero_motion_test(state, gyro_mean_b, accel_mean_b, window_s, noise, gravity,
                                multiplier)
    nll = robust_nll(*_zero_velocity_innovation(state, noise)[2:], 3)
    state, applied = jax.lax.cond(still, lambda s: zero_velocity_update(s, noise, gate),
                                  lambda s: (s, jnp.bool_(False)), state)
    return state, applied, nll


def zero_velocity_jacobian(n: int):
    """``H`` (3 x n): d v_true / d error, ``-I`` on the velocity error (``v_true = v_est - dv``)."""
    return jnp.zeros((3, n)).at[:, VEL].set(-jnp.eye(3))


def _zero_velocity_innovation(state: FilterState, noise):
    """``r = -v_n`` (3,), its noise ``R`` (3x3), NIS and log det S of the pseudo-measurement."""
    r = -state.nav.v_n
    R = noise.zupt_sigma_velocity**2 * jnp.eye(3)
    S_inv, logdet = inv_logdet_spd(state.P[VEL, VEL] + R)
    return r, R, r @ S_inv @ r, logdet


def zero_velocity_update(state: FilterState, noise, gate: str = "hard"):
    """Pseudo-measurement ``v_n = 0`` (std ``noise.zupt_sigma_velocity``), tested at the 95 %
    chi-square (3 dof) quantile with `robust_weight` (``gate``: rejected beyond it, or its
    noise inflated). Returns (state, applied).

    ``r = 0 - v_est = -dv + n`` since ``v_true = v_est - dv``, so ``H = -I`` on the velocity
    (`zero_velocity_jacobian`); ``P+ = P - P H^T S^-1 H P``, a rank-3 correction (the Joseph
    form, equal for this optimal gain, costs two dense n x n products of P)."""
    P = state.P
    H = zero_velocity_jacobian(P.shape[0])
    r, R, nis, _ = _zero_velocity_innovation(state, noise)
    weight = robust_weight(nis, chi2_quantile_95(3), gate)
    applied = weight > 0
    PHt = P @ H.T
    S_inv = inv_spd(H @ PHt + R / jnp.maximum(weight, 1e-12))
    P_new = P - PHt @ S_inv @ PHt.T
    updated = apply_correction(state._replace(P=0.5 * (P_new + P_new.T)), PHt @ (S_inv @ r))
    return jax.tree_util.tree_map(lambda a, b: jnp.where(applied, a, b), updated, state), applied
