"""SLAM landmarks: every Jacobian of the anchored inverse depth against `jax.jacfwd` (random,
far and low-parallax geometry), and the state-level steps against textbook forms: delayed
initialization equals a joint Kalman update with the point in the state, re-anchoring keeps the
point and its covariance, the per-frame update equals the Kalman update with the dense
Jacobian and gates an outlier."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core import slam
from msckf_jax.core.augment import first_estimates
from msckf_jax.core.geometry import quat_from_rotvec, quat_mul, quat_to_rot
from msckf_jax.core.state import CLONE_DIM, CORE_DIM, clone_index
from msckf_jax.core.triangulate import OK, triangulate
from msckf_jax.core.update import feature_blocks, msckf_update
from tests.helpers import assert_jacobian, window_state

FOCAL = 458.0


def _pose(rng, spread=1.0):
    return quat_from_rotvec(jnp.asarray(rng.normal(size=3))), jnp.asarray(rng.normal(size=3)
                                                                          * spread)


def _true_pose(q, p, e):
    """The true camera pose for the estimate ``(q, p)`` and error ``e = [phi, dp]``
    (``R_est = (I - [phi x]) R_true``, estimate = truth + error)."""
    return quat_mul(quat_from_rotvec(e[0:3]), q), p - e[3:6]


# inverse depths: a near point, a typical one, a far one (1 km) and one off the optical axis
LAMBDAS = [(0.1, -0.2, 2.0), (0.3, 0.1, 0.2), (0.05, 0.02, 1e-3), (1.5, -1.2, 0.5)]


def test_anchored_round_trip():
    rng = np.random.default_rng(0)
    q, p = _pose(rng)
    for lam in LAMBDAS:
        p_f = slam.anchored_to_point(jnp.asarray(lam), q, p)
        assert np.allclose(slam.point_to_anchored(p_f, q, p), lam, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("lam", LAMBDAS)
def test_point_error_jacobians(lam):
    q, p = _pose(np.random.default_rng(1))
    lam = jnp.asarray(lam)

    def point_error(e):  # e = [dlam, phi_A, dp_A]
        q_t, p_t = _true_pose(q, p, e[3:9])
        return slam.anchored_to_point(lam, q, p) - slam.anchored_to_point(lam - e[0:3], q_t, p_t)

    D_lam, D_A = slam.point_error_jacobians(lam, q, p)
    jac = assert_jacobian(jnp.concatenate([D_lam, D_A], 1), point_error, jnp.zeros(9),
                          atol=1e-9, relative=True)
    assert np.abs(jac[:, 3:6] + np.asarray(D_A[:, 0:3])).max() > 1e-3  # a sign flip is caught


@pytest.mark.parametrize("lam", LAMBDAS)
def test_anchored_error_jacobians(lam):
    q, p = _pose(np.random.default_rng(2))
    p_f = slam.anchored_to_point(jnp.asarray(lam), q, p)

    def anchored_error(e):  # e = [dp_f, phi_A, dp_A]
        q_t, p_t = _true_pose(q, p, e[3:9])
        return slam.point_to_anchored(p_f, q, p) - slam.point_to_anchored(p_f - e[0:3], q_t, p_t)

    M_f, M_A = slam.anchored_error_jacobians(p_f, q, p)
    assert_jacobian(jnp.concatenate([M_f, M_A], 1), anchored_error, jnp.zeros(9), atol=1e-9,
                    relative=True)


@pytest.mark.parametrize("lam", LAMBDAS)
@pytest.mark.parametrize("baseline", [0.5, 1e-4])  # 1e-4 m: no parallax at all
def test_landmark_measurement_jacobians(lam, baseline):
    rng = np.random.default_rng(3)
    q_A, p_A = _pose(rng)
    q_c = quat_mul(quat_from_rotvec(jnp.asarray(rng.normal(size=3) * 0.05)), q_A)
    p_c = p_A + jnp.asarray(rng.normal(size=3)) * baseline
    lam = jnp.asarray(lam)
    xy = jnp.zeros(2)

    def residual(e):  # e = [clone c error (6), anchor error (6), dlam (3)]; r = h(true) - h(est)
        q_ct, p_ct = _true_pose(q_c, p_c, e[0:6])
        q_At, p_At = _true_pose(q_A, p_A, e[6:12])
        return (slam.landmark_residual(xy, lam, q_A, p_A, q_c, p_c)
                - slam.landmark_residual(xy, lam - e[12:15], q_At, p_At, q_ct, p_ct))

    b = slam.landmark_blocks(xy, lam, q_A, p_A, q_c, p_c)
    assert np.allclose(b.r, slam.landmark_residual(xy, lam, q_A, p_A, q_c, p_c))
    assert_jacobian(jnp.concatenate([b.H_c, b.H_A, b.H_lam], 1), residual, jnp.zeros(15),
                    atol=1e-8, relative=True)


def test_anchor_observing_itself_depends_on_the_landmark_alone():
    """Seen from its own anchor a landmark projects to ``[lam_0, lam_1]`` whatever the pose:
    ``H_c + H_A = 0`` and ``H_lam = -[I, 0]``."""
    q, p = _pose(np.random.default_rng(4))
    b = slam.landmark_blocks(jnp.zeros(2), jnp.asarray(LAMBDAS[1]), q, p, q, p)
    assert np.abs(np.asarray(b.H_c + b.H_A)).max() < 1e-12
    assert np.allclose(b.H_lam, [[-1, 0, 0], [0, -1, 0]], atol=1e-12)


@pytest.mark.parametrize("lam", LAMBDAS)
def test_change_anchor_jacobians(lam):
    rng = np.random.default_rng(5)
    (q_o, p_o), (q_n, p_n) = _pose(rng), _pose(rng, 0.3)
    lam = jnp.asarray(lam)

    def changed_error(e):  # e = [dlam, old anchor error, new anchor error]
        q_ot, p_ot = _true_pose(q_o, p_o, e[3:9])
        q_nt, p_nt = _true_pose(q_n, p_n, e[9:15])
        return (slam.change_anchor(lam, q_o, p_o, q_n, p_n)
                - slam.change_anchor(lam - e[0:3], q_ot, p_ot, q_nt, p_nt))

    G = jnp.concatenate(slam.change_anchor_jacobians(lam, q_o, p_o, q_n, p_n), 1)
    assert_jacobian(G, changed_error, jnp.zeros(15), atol=1e-8, relative=True)


def _point_map(state, slot):
    """(3 x n) error of landmark ``slot``'s point in n over the whole error state."""
    lm, c = state.landmarks, state.clones
    a = int(lm.anchor[slot])
    D_lam, D_A = slam.point_error_jacobians(lm.lam[slot], c.q_nc[a], c.p_nc[a])
    D = np.zeros((3, state.P.shape[0]))
    D[:, clone_index(a):clone_index(a) + CLONE_DIM] = D_A
    start = state.P.shape[0] - 3 * lm.valid.shape[0] + 3 * slot
    D[:, start:start + 3] = D_lam
    return D


def _with_landmark(config, rng, N, L, slot, anchor, lam):
    state = window_state(config, rng, N, L)
    n = state.P.shape[0]
    B = rng.normal(size=(n, n))
    P = 1e-4 * B @ B.T / n + 1e-6 * np.eye(n)
    lm = state.landmarks
    state = state._replace(P=jnp.asarray(P), landmarks=lm._replace(
        lam=lm.lam.at[slot].set(lam), lam_fej=lm.lam_fej.at[slot].set(lam),
        anchor=lm.anchor.at[slot].set(anchor), valid=lm.valid.at[slot].set(True)))
    return state


def test_reanchor_keeps_the_point_and_its_covariance(config):
    """Re-anchoring changes the parameters, not the point: its position in n and the
    covariance of its error with every other error are unchanged."""
    rng = np.random.default_rng(6)
    N, L = 5, 3
    state = _with_landmark(config, rng, N, L, slot=1, anchor=2, lam=jnp.array([0.1, -0.2, 0.25]))
    out = slam.reanchor(state, 2, fej=False)
    assert int(out.landmarks.anchor[1]) == N - 1 and bool(out.landmarks.valid[1])
    c = state.clones
    before = slam.anchored_to_point(state.landmarks.lam[1], c.q_nc[2], c.p_nc[2])
    after = slam.anchored_to_point(out.landmarks.lam[1], c.q_nc[N - 1], c.p_nc[N - 1])
    assert np.abs(np.asarray(before - after)).max() < 1e-12
    D0, D1 = _point_map(state, 1), _point_map(out, 1)
    P0, P1 = np.asarray(state.P), np.asarray(out.P)
    cov0, cov1 = D0 @ P0 @ D0.T, D1 @ P1 @ D1.T
    assert np.abs(cov0 - cov1).max() < 1e-9 * np.abs(cov0).max()
    cross0, cross1 = D0 @ P0[:, :CORE_DIM + CLONE_DIM * N], D1 @ P1[:, :CORE_DIM + CLONE_DIM * N]
    assert np.abs(cross0 - cross1).max() < 1e-9 * np.abs(cross0).max()
    window = slice(0, CORE_DIM + CLONE_DIM * N)
    assert np.abs(P1[window, window] - P0[window, window]).max() < 1e-18
    # a landmark anchored elsewhere is untouched; one whose anchor is the last clone is dropped
    assert np.abs(np.asarray(slam.reanchor(state, 3, fej=False).P) - P0).max() < 1e-18
    lone = state._replace(clones=state.clones._replace(
        valid=jnp.zeros(N, bool).at[2].set(True)))
    dropped = slam.reanchor(lone, 2, fej=False)
    assert not bool(dropped.landmarks.valid[1])
    start = CORE_DIM + CLONE_DIM * N + 3  # slot 1
    assert not np.any(np.asarray(dropped.P[start:start + 3]))


def test_delayed_initialization_equals_joint_kalman_update(config):
    """The MSCKF update of a track then `slam.initialize` equals the joint update of all its
    observations with the point in the state under a flat prior (information form): the
    posterior of the IMU, the clones and the point, mean and covariance."""
    rng = np.random.default_rng(7)
    N, L = 6, 2
    fcfg = dataclasses.replace(config.filter, fej=False)
    noise = config.noise._replace(pixel_noise=1.0)
    state = window_state(config, rng, N, L)
    c = state.clones
    p_true = jnp.asarray([0.4, -0.3, 4.0])
    R_nc = np.asarray(quat_to_rot(c.q_nc))
    p_c = np.einsum("iba,ib->ia", R_nc, p_true - c.p_nc)
    xy = jnp.asarray(p_c[:, :2] / p_c[:, 2:] + rng.normal(size=(N, 2)) / FOCAL)
    obs = jnp.ones(N, bool)
    tab = state.tracks
    state = state._replace(tracks=tab._replace(xy=tab.xy.at[0].set(xy), obs=tab.obs.at[0].set(obs)))
    rows, valid = jnp.array([0], jnp.int32), jnp.array([True])
    updated, rep, points = msckf_update(state, rows, valid, noise, fcfg, FOCAL)
    assert bool(rep.accepted[0])
    out = slam.initialize(updated, points, valid, jnp.array([1], jnp.int32), fej=False)
    assert np.array_equal(np.asarray(out.landmarks.valid), [False, True])
    assert int(out.landmarks.anchor[1]) == N - 1
    # textbook: the point (error df = estimate - truth) joins the state with a flat prior
    tri = triangulate(xy, obs, c.frame, c.q_nc, c.p_nc, c.valid, fcfg, 10.0 / FOCAL)
    assert int(tri.status) == OK
    b = feature_blocks(tri.p_f_n, xy, obs, c.q_nc, c.p_nc)
    n0 = CORE_DIM + CLONE_DIM * N
    H = np.zeros((2 * N, n0 + 3))
    for i in range(N):
        H[2 * i:2 * i + 2, clone_index(i):clone_index(i) + CLONE_DIM] = b.H_c[i]
        H[2 * i:2 * i + 2, n0:] = -np.asarray(b.H_f[i])
    # information form: the flat prior on the point is zero information, exactly
    R_inv = np.eye(2 * N) / (noise.pixel_noise / FOCAL) ** 2
    prior = np.zeros((n0 + 3, n0 + 3))
    prior[:n0, :n0] = np.linalg.inv(np.asarray(state.P[:n0, :n0]))
    P_ref = np.linalg.inv(prior + H.T @ R_inv @ H)
    dx = P_ref @ H.T @ R_inv @ np.asarray(b.r).reshape(-1)
    # the point's mean, then its covariance mapped to anchored inverse depth
    oc = out.clones
    p_post = slam.anchored_to_point(out.landmarks.lam[1], oc.q_nc[N - 1], oc.p_nc[N - 1])
    assert np.abs(np.asarray(p_post) - (np.asarray(tri.p_f_n) - dx[n0:])).max() < 1e-6
    # mapped at the point the update linearized about (the triangulated one)
    M_f, M_A = slam.anchored_error_jacobians(tri.p_f_n, oc.q_nc[N - 1], oc.p_nc[N - 1])
    T = np.eye(n0 + 3)
    T[n0:, n0:] = M_f
    T[n0:, clone_index(N - 1):clone_index(N - 1) + CLONE_DIM] = M_A
    expected = T @ P_ref @ T.T
    rows_out = np.r_[0:n0, n0 + 3:n0 + 6]  # landmark slot 1
    got = np.asarray(out.P)[np.ix_(rows_out, rows_out)]
    assert np.abs(got - expected).max() < 1e-8 * np.abs(expected).max()
    assert not np.any(np.asarray(out.P)[n0:n0 + 3])  # slot 0 stays empty


def _landmark_kalman(state, b, slot, sigma2):
    """The textbook Kalman update of one landmark observation (blocks ``b``, landmark slot 0,
    anchored in clone 1): ``H``, ``S``, ``K`` and ``P+``."""
    n, L = state.P.shape[0], state.landmarks.valid.shape[0]
    H = np.zeros((2, n))
    H[:, clone_index(slot):clone_index(slot) + CLONE_DIM] += b.H_c
    H[:, clone_index(1):clone_index(1) + CLONE_DIM] += b.H_A
    H[:, n - 3 * L:n - 3 * L + 3] = b.H_lam
    P = np.asarray(state.P)
    S = H @ P @ H.T + sigma2 * np.eye(2)
    K = P @ H.T @ np.linalg.inv(S)
    return H, S, K, P - K @ S @ K.T


def test_landmark_update_equals_kalman_and_gates_an_outlier(config):
    rng = np.random.default_rng(8)
    N, L, slot = 5, 2, 3
    lam = jnp.array([0.1, 0.05, 0.3])
    state = _with_landmark(config, rng, N, L, slot=0, anchor=1, lam=lam)
    c = state.clones
    p_f = slam.anchored_to_point(lam, c.q_nc[1], c.p_nc[1])
    p_c = quat_to_rot(c.q_nc[slot]).T @ (p_f - c.p_nc[slot])
    z = p_c[:2] / p_c[2] + 0.5 / FOCAL
    sigma2 = (1.0 / FOCAL) ** 2
    xy, seen = jnp.zeros((L, 2)).at[0].set(z), jnp.array([True, True])  # slot 1 is empty
    out, used, nis = slam.update(state, slot, xy, seen, sigma2, fej=False)
    assert np.array_equal(np.asarray(used), [True, False]) and float(nis) > 0
    b = slam.landmark_blocks(z, lam, c.q_nc[1], c.p_nc[1], c.q_nc[slot], c.p_nc[slot])
    n = state.P.shape[0]
    P = np.asarray(state.P)
    H, S, K, P_ref = _landmark_kalman(state, b, slot, sigma2)
    assert np.abs(np.asarray(out.P) - P_ref).max() < 1e-10 * np.abs(P_ref).max()
    r = np.asarray(b.r)
    assert abs(float(nis) - r @ np.linalg.solve(S, r)) < 1e-9
    lam_ref = np.asarray(lam) - (K @ r)[n - 3 * L:n - 3 * L + 3]
    assert np.abs(np.asarray(out.landmarks.lam[0]) - lam_ref).max() < 1e-12
    # 50 px off: gated, nothing changes
    far = xy.at[0].add(50.0 / FOCAL)
    out, used, nis = slam.update(state, slot, far, seen, sigma2, fej=False)
    assert not np.any(np.asarray(used)) and float(nis) == 0.0
    assert np.abs(np.asarray(out.P) - P).max() < 1e-18 and np.array_equal(out.landmarks.lam,
                                                                          state.landmarks.lam)


def test_a_re_observation_is_fused_differenced_against_the_last(config):
    """The landmark was last fused from clone 2 (frame 2); clone 3 (frame 3) sees it, its
    error correlated with the last one by ``a = exp(-1 / tau)``: the update equals the Kalman
    update of ``(z - a z_last) / sqrt(1 - a^2)`` (Jacobian ``(H - a H_last) / sqrt(1 - a^2)``,
    white noise), and the last observation becomes this one."""
    rng = np.random.default_rng(8)
    N, L, slot, tau = 5, 2, 3, 4.0
    lam = jnp.array([0.1, 0.05, 0.3])
    state = _with_landmark(config, rng, N, L, slot=0, anchor=1, lam=lam)
    c = state.clones
    assert [int(c.frame[k]) for k in (2, 3)] == [2, 3]
    p_f = slam.anchored_to_point(lam, c.q_nc[1], c.p_nc[1])

    def seen_by(k, offset_px):
        p_c = quat_to_rot(c.q_nc[k]).T @ (p_f - c.p_nc[k])
        return p_c[:2] / p_c[2] + offset_px / FOCAL

    z_last, z = seen_by(2, 0.4), seen_by(slot, 0.5)
    lm = state.landmarks
    state = state._replace(landmarks=lm._replace(last_xy=lm.last_xy.at[0].set(z_last),
                                                 last_slot=lm.last_slot.at[0].set(2),
                                                 last_frame=lm.last_frame.at[0].set(2)))
    sigma2 = (1.0 / FOCAL) ** 2
    xy, seen = jnp.zeros((L, 2)).at[0].set(z), jnp.array([True, False])
    out, used, nis = slam.update(state, slot, xy, seen, sigma2, fej=False, tau_pixel=tau)
    a = np.exp(-1.0 / tau)
    scale = 1.0 / np.sqrt(1.0 - a * a)
    b_now = slam.landmark_blocks(z, lam, c.q_nc[1], c.p_nc[1], c.q_nc[slot], c.p_nc[slot])
    b_then = slam.landmark_blocks(z_last, lam, c.q_nc[1], c.p_nc[1], c.q_nc[2], c.p_nc[2])
    H_now, _, _, _ = _landmark_kalman(state, b_now, slot, sigma2)
    H_then, _, _, _ = _landmark_kalman(state, b_then, 2, sigma2)
    H = scale * (H_now - a * H_then)
    r = scale * (np.asarray(b_now.r) - a * np.asarray(b_then.r))
    P = np.asarray(state.P)
    S = H @ P @ H.T + sigma2 * np.eye(2)
    K = P @ H.T @ np.linalg.inv(S)
    P_ref = P - K @ S @ K.T
    assert bool(used[0])
    assert np.abs(np.asarray(out.P) - P_ref).max() < 1e-10 * np.abs(P_ref).max()
    assert abs(float(nis) - r @ np.linalg.solve(S, r)) < 1e-9 * float(nis)
    n = P.shape[0]
    lam_ref = np.asarray(lam) - (K @ r)[n - 3 * L:n - 3 * L + 3]
    assert np.abs(np.asarray(out.landmarks.lam[0]) - lam_ref).max() < 1e-12
    new = out.landmarks
    assert np.array_equal(np.asarray(new.last_xy[0]), np.asarray(z))
    assert (int(new.last_slot[0]), int(new.last_frame[0])) == (slot, 3)
    assert int(new.last_frame[1]) == int(lm.last_frame[1])  # not seen: kept


def test_drop_removes_the_rows(config):
    state = _with_landmark(config, np.random.default_rng(9), 4, 2, slot=1, anchor=0,
                           lam=jnp.array([0.0, 0.0, 0.5]))
    out = slam.drop(state, jnp.array([False, True]))
    assert not bool(out.landmarks.valid[1])
    assert not np.any(np.asarray(out.P[-3:])) and not np.any(np.asarray(out.P[:, -3:]))
    assert np.array_equal(out.P[:-3, :-3], state.P[:-3, :-3])
    none = slam.drop(state, jnp.array([False, False]))
    assert np.array_equal(none.P, state.P) and np.array_equal(none.landmarks.valid,
                                                              state.landmarks.valid)


def test_landmark_jacobians_annihilate_the_unobservable_directions():
    """A global translation, or a rotation about gravity, of every clone and the point leaves
    the anchored inverse depth unchanged and no measurement changes: at one linearization
    point (what first-estimate Jacobians keep), ``H_c N_c + H_A N_A = 0`` for the clone errors
    ``N`` of the move (estimate minus truth) and no landmark error."""
    rng = np.random.default_rng(10)
    (q_A, p_A), (q_c, p_c) = _pose(rng), _pose(rng)
    b = slam.landmark_blocks(jnp.zeros(2), jnp.asarray(LAMBDAS[1]), q_A, p_A, q_c, p_c)
    e_z, shift = np.array([0.0, 0.0, 1.0]), rng.normal(size=3)
    translation = [np.concatenate([np.zeros(3), shift])] * 2
    yaw = [np.concatenate([-e_z, np.cross(e_z, p)]) for p in (p_c, p_A)]  # phi = -e_z
    for N_c, N_A in (translation, yaw):
        assert np.abs(b.H_c @ N_c + b.H_A @ N_A).max() < 1e-12
    # a Jacobian at another anchor estimate than the observer's breaks it
    other = slam.landmark_blocks(jnp.zeros(2), jnp.asarray(LAMBDAS[1]), q_A, p_A + 0.1, q_c, p_c)
    assert np.abs(b.H_c @ np.concatenate([-e_z, np.cross(e_z, p_c)])
                  + other.H_A @ np.concatenate([-e_z, np.cross(e_z, p_A)])).max() > 1e-6


def _yaw_direction(state):
    """The error-state direction of a small rotation of everything about gravity (IMU, clones;
    estimate minus truth: ``phi = -e_z``, ``dp = e_z x p``, ``dv = e_z x v``)."""
    e_z = np.array([0.0, 0.0, 1.0])
    N = np.zeros(state.P.shape[0])
    N[0:3], N[3:6] = -e_z, np.cross(e_z, state.nav.v_n)
    N[6:9] = np.cross(e_z, state.nav.p_n)
    for i, p in enumerate(np.asarray(first_estimates(state.clones, state.calib)[1])):
        N[clone_index(i):clone_index(i) + 3] = -e_z
        N[clone_index(i) + 3:clone_index(i) + 6] = np.cross(e_z, p)
    return N


@pytest.mark.parametrize("fej", [True, False])
def test_initialization_keeps_yaw_unobservable(config, fej):
    """With first-estimate Jacobians a new landmark takes no yaw information: a prior with any
    variance along the yaw direction gives the landmark the same covariance (its anchored
    inverse depth does not move under a rotation about gravity). Without them it does not
    hold (the check can fail)."""
    rng = np.random.default_rng(11)
    N, L = 6, 1
    fcfg = dataclasses.replace(config.filter, fej=fej)
    base = window_state(config, rng, N, L)
    c = base.clones
    # the estimates moved away from the first estimates, as after a few updates
    c = c._replace(p_nc=c.p_nc + rng.normal(size=(N, 3)) * 0.01)
    base = base._replace(clones=c)
    p_true = jnp.asarray([0.4, -0.3, 4.0])
    p_c = np.einsum("iba,ib->ia", np.asarray(quat_to_rot(c.q_nc)), p_true - c.p_nc)
    xy = jnp.asarray(p_c[:, :2] / p_c[:, 2:] + rng.normal(size=(N, 2)) / FOCAL)
    tab = base.tracks
    base = base._replace(tracks=tab._replace(xy=tab.xy.at[0].set(xy),
                                             obs=tab.obs.at[0].set(jnp.ones(N, bool))))
    yaw = _yaw_direction(base)
    n0 = CORE_DIM + CLONE_DIM * N

    def landmark_covariance(sigma_yaw):
        P = 1e-5 * np.eye(n0 + 3)
        P[:n0, :n0] += sigma_yaw**2 * np.outer(yaw[:n0], yaw[:n0])
        P[n0:, :] = P[:, n0:] = 0.0
        state = base._replace(P=jnp.asarray(P))
        rows, valid = jnp.array([0], jnp.int32), jnp.array([True])
        state, rep, points = msckf_update(state, rows, valid, config.noise, fcfg, FOCAL)
        assert bool(rep.accepted[0])
        out = slam.initialize(state, points, valid, jnp.array([0], jnp.int32), fej)
        return np.asarray(out.P[n0:, n0:])

    small, large = landmark_covariance(1e-3), landmark_covariance(1.0)
    change = np.abs(large - small).max() / np.abs(small).max()
    assert (change < 1e-6) if fej else (change > 1e-3)
