"""The update against textbook forms: zero-velocity and zero-motion Jacobians against autodiff
(their signs), and the information-form MSCKF update against the stacked, QR-compressed Kalman
update with the Joseph form."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core import update
from msckf_jax.core.geometry import quat_from_rotvec, quat_mul, quat_to_rot
from msckf_jax.core.state import (
    BA,
    BG,
    CLONE_DIM,
    CORE_DIM,
    IMU_DIM,
    POS,
    VEL,
    initial_state,
    nav_state,
)
from msckf_jax.core.triangulate import LOW_PARALLAX, OK
from msckf_jax.core.update import (
    UPDATE_CHUNK,
    _information_update,
    _null_space_terms,
    apply_correction,
    chi2_quantile_95,
    feature_blocks,
    msckf_update,
    projected_information,
    zero_motion_jacobian,
    zero_motion_residual,
    zero_velocity_jacobian,
    zero_velocity_update,
)
from tests.helpers import assert_jacobian, null_space_rows, random_nav, window_state

GRAVITY = 9.81


def _truth(nav, dx):
    """The true state for the estimate ``nav`` and error ``dx`` (estimate = truth + error;
    ``R_est = (I - [phi x]) R_true``; biases: true = estimated + error)."""
    return nav._replace(q_nb=quat_mul(quat_from_rotvec(dx[0:3]), nav.q_nb),
                        v_n=nav.v_n - dx[3:6], p_n=nav.p_n - dx[6:9],
                        bg_b=nav.bg_b + dx[9:12], ba_b=nav.ba_b + dx[12:15])


@pytest.mark.parametrize("seed", range(3))
def test_zero_motion_jacobian_matches_autodiff(seed):
    """At rest the IMU means are ``h(truth) = [bg, ba + R_nb^T g_up]``; r = h(truth) - h(est)."""
    nav = random_nav(np.random.default_rng(seed))
    zero = jnp.zeros(3)

    def expected_means(dx):
        return -zero_motion_residual(_truth(nav, dx), zero, zero, GRAVITY)

    H = zero_motion_jacobian(nav, GRAVITY)
    jac = assert_jacobian(H, expected_means, jnp.zeros(IMU_DIM), atol=1e-12)
    assert np.abs(H.at[3:6, 0:3].multiply(-1) - jac).max() > 1.0  # the other sign is caught
    # and the residual of the truth's own means is zero
    means = expected_means(jnp.zeros(IMU_DIM))
    assert np.allclose(zero_motion_residual(nav, means[:3], means[3:], GRAVITY), 0, atol=1e-15)


def test_zero_velocity_jacobian_matches_autodiff():
    nav = random_nav(np.random.default_rng(4))
    H = zero_velocity_jacobian(IMU_DIM)
    jac = assert_jacobian(H, lambda dx: _truth(nav, dx).v_n, jnp.zeros(IMU_DIM), atol=1e-15)
    assert np.array_equal(jac[:, VEL], -np.eye(3)) and not np.any(H[:, BG]) and not np.any(H[:, BA])


def test_zero_velocity_update_is_gated(config):
    state = initial_state(nav_state(0.0, [1.0, 0, 0, 0], [0.0, 0, 0], [0, 0, 0]), config.noise,
                          config.filter.max_clones, config.filter.max_features)
    slow = state._replace(nav=state.nav._replace(v_n=jnp.array([0.02, 0.0, 0.0])))
    out, applied = zero_velocity_update(slow, config.noise)
    assert bool(applied) and np.linalg.norm(out.nav.v_n) < 0.01
    fast = state._replace(nav=state.nav._replace(v_n=jnp.array([0.3, 0.0, 0.0])))
    out, applied = zero_velocity_update(fast, config.noise)  # 6 sigma of the 0.05 m/s prior
    assert not bool(applied) and np.array_equal(out.nav.v_n, fast.nav.v_n)
    # "huber": applied with the noise inflated by sqrt(NIS / quantile), a scalar Kalman update
    out, applied = zero_velocity_update(fast, config.noise, gate="huber")
    s_v, s_z = config.noise.init_sigma_velocity ** 2, config.noise.zupt_sigma_velocity ** 2
    nis = 0.3 ** 2 / (s_v + s_z)
    inflated = s_z * np.sqrt(nis / float(chi2_quantile_95(3)))
    assert bool(applied) and nis > 10
    assert abs(float(out.nav.v_n[0]) - 0.3 * inflated / (s_v + inflated)) < 1e-12


@pytest.mark.parametrize("gate", ["hard", "huber"])
def test_zero_velocity_update_equals_the_joseph_form(config, gate):
    """The rank-3 covariance correction against the Joseph form ``(I - K H) P (I - K H)^T +
    K R K^T`` on a correlated full-state covariance, inside the gate and beyond it (huber)."""
    state = window_state(config, np.random.default_rng(11), 4)
    P = np.asarray(state.P)
    H = np.asarray(zero_velocity_jacobian(P.shape[0]))
    for v in ([0.01, -0.005, 0.002], [0.2, 0.1, 0.0]):
        s = state._replace(nav=state.nav._replace(v_n=jnp.array(v)))
        out, applied = zero_velocity_update(s, config.noise, gate)
        R = config.noise.zupt_sigma_velocity ** 2 * np.eye(3)
        r = -np.asarray(v)
        nis = r @ np.linalg.solve(H @ P @ H.T + R, r)
        threshold = float(chi2_quantile_95(3))
        if nis > threshold and gate == "hard":
            assert not bool(applied) and np.array_equal(out.P, s.P)
            continue
        R = R * max(1.0, np.sqrt(nis / threshold))
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        I_KH = np.eye(P.shape[0]) - K @ H
        joseph = I_KH @ P @ I_KH.T + K @ R @ K.T
        assert bool(applied)
        assert np.abs(np.asarray(out.P) - joseph).max() < 1e-12 * np.abs(P).max()
        assert np.allclose(out.nav.p_n, s.nav.p_n - (K @ r)[POS], rtol=0, atol=1e-14)


def test_information_update_equals_stacked_qr_kalman_joseph(config):
    rng = np.random.default_rng(5)
    N, sigma2 = 6, (1.0 / 458.0) ** 2
    state = window_state(config, rng, N)
    c = state.clones
    blocks = []
    for _ in range(10):
        p_f = jnp.asarray(rng.uniform([-1, -1, 3], [1, 1, 6]))
        p_c = np.einsum("iba,ib->ia", np.asarray(quat_to_rot(c.q_nc)), p_f - c.p_nc)
        xy = p_c[:, :2] / p_c[:, 2:] + rng.normal(size=(N, 2)) * 2e-3
        obs = jnp.asarray(rng.random(N) < 0.8).at[:3].set(True)
        blocks.append(feature_blocks(p_f, jnp.asarray(xy), obs, c.q_nc, c.p_nc))
    P_cc = state.P[CORE_DIM:, CORE_DIM:]
    terms = jax.tree.map(lambda *x: jnp.stack(x), *[_null_space_terms(b, P_cc, sigma2)
                                                    for b in blocks])
    A_cc = projected_information(terms, jnp.full(len(blocks), 1 / sigma2))
    b_c = jnp.sum(terms.vec, axis=0) / sigma2
    got, _ = _information_update(state, A_cc, b_c)
    # textbook: stack the projected rows over the full state, QR-compress, Kalman, Joseph
    rows = [null_space_rows(b) for b in blocks]
    H0 = np.vstack([np.hstack([np.zeros((len(r0), CORE_DIM)), H]) for H, r0 in rows])
    r0 = np.concatenate([r0 for _, r0 in rows])
    Q1, R1 = np.linalg.qr(H0)
    H, r = R1, Q1.T @ r0
    P = np.asarray(state.P)
    R = sigma2 * np.eye(len(r))
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    I_KH = np.eye(len(P)) - K @ H
    P_ref = I_KH @ P @ I_KH.T + K @ R @ K.T
    ref = apply_correction(state._replace(P=jnp.asarray(P_ref)), jnp.asarray(K @ r))
    assert len(r0) > len(r) == len(P)  # the compression did reduce the rows
    assert np.abs(np.asarray(got.P) - P_ref).max() < 1e-10 * np.abs(P_ref).max()
    for a, b in zip((got.nav.q_nb, got.nav.v_n, got.clones.p_nc), (ref.nav.q_nb, ref.nav.v_n,
                                                                  ref.clones.p_nc)):
        assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-10


def test_measurement_jacobians_annihilate_the_unobservable_directions():
    """At one linearization point (the clones' first estimates and the feature), moving every
    clone and the feature by a global translation, or rotating them about gravity, changes no
    predicted measurement: ``H_c N_c = H_f d_f`` per observation (``N_c``: the clone errors of
    the move, estimate minus truth; ``d_f``: the feature's displacement). This is what the
    first-estimate Jacobians keep across updates."""
    rng = np.random.default_rng(6)
    N = 5
    q_nc = jnp.stack([quat_from_rotvec(jnp.asarray(rng.normal(size=3) * 0.2)) for _ in range(N)])
    p_nc = jnp.asarray(rng.normal(size=(N, 3)))
    p_f = jnp.asarray(rng.uniform([-1, -1, 3], [1, 1, 6]))
    b = feature_blocks(p_f, jnp.zeros((N, 2)), jnp.ones(N, bool), q_nc, p_nc)
    e_z = np.array([0.0, 0.0, 1.0])
    for i in range(N):
        # a small rotation about z: R_est = (I + [e_z x]) R, so phi = -e_z (R_est = (I - [phi x]) R)
        yaw = b.H_c[i] @ np.concatenate([-e_z, np.cross(e_z, p_nc[i])])
        assert np.abs(yaw - b.H_f[i] @ np.cross(e_z, p_f)).max() < 1e-12
        shift = rng.normal(size=3)
        assert np.abs(b.H_c[i] @ np.concatenate([np.zeros(3), shift])
                      - b.H_f[i] @ shift).max() < 1e-12


@pytest.mark.parametrize("gate", ["hard", "huber"])
def test_gate_rejects_or_down_weights_an_outlier_and_reports_its_likelihood(config, gate):
    """Two features, one with a 40 px outlier observation: the update equals the stacked
    Kalman update (Joseph form) of their projected rows, the outlier's left out (``hard``)
    or with its noise inflated by ``sqrt(NIS / quantile)`` (``huber``); each feature's NLL is
    the Gaussian one of its projected innovation, with Huber's linear tail for the outlier."""
    rng = np.random.default_rng(11)
    N, focal = 5, 458.0
    # no reprojection check: the outlier reaches the gate
    fcfg = dataclasses.replace(config.filter, fej=False, gate=gate, max_reprojection_px=1e3)
    noise = config.noise._replace(pixel_noise=1.0)
    sigma2 = (1.0 / focal) ** 2
    state = window_state(config, rng, N)
    c = state.clones
    tab = state.tracks
    for k, p_f in enumerate(([0.3, -0.2, 4.0], [-0.5, 0.4, 5.0])):
        p_c = np.einsum("iba,ib->ia", np.asarray(quat_to_rot(c.q_nc)), np.asarray(p_f) - c.p_nc)
        xy = p_c[:, :2] / p_c[:, 2:] + rng.normal(size=(N, 2)) / focal
        if k == 1:
            xy[2] += 40.0 / focal
        tab = tab._replace(xy=tab.xy.at[k].set(jnp.asarray(xy)), obs=tab.obs.at[k].set(True))
    state = state._replace(tracks=tab)
    out, rep, points = msckf_update(state, jnp.array([0, 1], jnp.int32), jnp.array([True, True]),
                                    noise, fcfg, focal)
    assert np.array_equal(np.asarray(rep.accepted), [True, False])
    rows = [null_space_rows(feature_blocks(points.p_lin[k], tab.xy[k], tab.obs[k], c.q_nc,
                                           c.p_nc)) for k in range(2)]
    P = np.asarray(state.P)
    window = slice(CORE_DIM, CORE_DIM + CLONE_DIM * N)
    H, r, R = [], [], []
    for k, (H0, r0) in enumerate(rows):
        S0 = H0 @ P[window, window] @ H0.T + sigma2 * np.eye(len(r0))
        nis = r0 @ np.linalg.solve(S0, r0)
        threshold = float(chi2_quantile_95(len(r0)))
        assert abs(float(rep.nis[k]) - nis) < 1e-9 * nis and (nis > threshold) == (k == 1)
        cost = nis if nis < threshold else 2 * np.sqrt(threshold * nis) - threshold
        nll = 0.5 * (cost + np.linalg.slogdet(S0)[1] + len(r0) * np.log(2 * np.pi))
        assert abs(float(rep.nll[k]) - nll) < 1e-8
        weight = 1.0 if nis < threshold else (0.0 if gate == "hard" else np.sqrt(threshold / nis))
        if weight > 0:
            H.append(np.hstack([np.zeros((len(r0), CORE_DIM)), H0]))
            r.append(r0)
            R.append(np.full(len(r0), sigma2 / weight))
    H, r, R = np.vstack(H), np.concatenate(r), np.diag(np.concatenate(R))
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    I_KH = np.eye(len(P)) - K @ H
    P_ref = I_KH @ P @ I_KH.T + K @ R @ K.T
    assert np.abs(np.asarray(out.P) - P_ref).max() < 1e-10 * np.abs(P_ref).max()
    ref = apply_correction(state._replace(P=jnp.asarray(P_ref)), jnp.asarray(K @ r))
    assert np.abs(np.asarray(out.nav.v_n - ref.nav.v_n)).max() < 1e-10
    assert np.abs(np.asarray(out.clones.p_nc - ref.clones.p_nc)).max() < 1e-10


def test_a_feature_without_parallax_at_the_first_estimates_is_left_out(config):
    """Feature 0 is seen by clones 2-4, whose first estimates share one position: its
    Jacobian has no parallax there (F = H_f^T H_f singular) though the estimates have. It is
    left out as LOW_PARALLAX, and the update is that of feature 1 alone, finite (0 times its
    NaN terms used to reach every sum)."""
    rng = np.random.default_rng(5)
    N, focal = 5, 458.0
    fcfg = dataclasses.replace(config.filter, fej=True)
    state = window_state(config, rng, N)
    c = state.clones
    state = state._replace(clones=c._replace(p_nb_fej=c.p_nb_fej.at[2:].set(c.p_nb_fej[2])))
    tab = state.tracks
    seen = (np.arange(N) >= 2, np.ones(N, bool))
    for k, p_f in enumerate(([0.3, -0.2, 4.0], [-0.5, 0.4, 5.0])):
        p_c = np.einsum("iba,ib->ia", np.asarray(quat_to_rot(c.q_nc)), np.asarray(p_f) - c.p_nc)
        xy = p_c[:, :2] / p_c[:, 2:] + rng.normal(size=(N, 2)) / focal
        tab = tab._replace(xy=tab.xy.at[k].set(jnp.asarray(xy)),
                           obs=tab.obs.at[k].set(jnp.asarray(seen[k])))
    state = state._replace(tracks=tab)
    rows = jnp.array([0, 1], jnp.int32)
    out, rep, _ = msckf_update(state, rows, jnp.array([True, True]), config.noise, fcfg, focal)
    alone, rep1, _ = msckf_update(state, rows, jnp.array([False, True]), config.noise, fcfg,
                                  focal)
    assert int(rep.status[0]) == LOW_PARALLAX and int(rep.status[1]) == OK
    assert np.array_equal(np.asarray(rep.accepted), [False, True])
    assert np.isfinite(np.asarray(out.P)).all() and np.isfinite(float(rep.nll.sum()))
    assert np.abs(np.asarray(out.P - alone.P)).max() < 1e-15
    assert np.abs(np.asarray(out.nav.p_n - alone.nav.p_n)).max() < 1e-15
    assert float(rep.nll[1]) == float(rep1.nll[1]) and float(rep.nll[0]) == 0.0


def test_the_update_of_many_features_in_blocks_equals_one_block(config, monkeypatch):
    """20 features in 32 rows (row 5 and rows 20-31 invalid: a block of the loop with none
    valid is skipped): the same update, report and points as all rows in one block."""
    rng = np.random.default_rng(3)
    N, F, focal = 6, 24, 458.0
    fcfg = dataclasses.replace(config.filter, fej=True)
    state = window_state(config, rng, N, F=F)
    c, tab = state.clones, state.tracks
    for k in range(20):
        p_f = rng.uniform([-1.0, -1.0, 3.0], [1.0, 1.0, 6.0])
        p_c = np.einsum("iba,ib->ia", np.asarray(quat_to_rot(c.q_nc)), p_f - c.p_nc)
        xy = p_c[:, :2] / p_c[:, 2:] + rng.normal(size=(N, 2)) / focal
        tab = tab._replace(xy=tab.xy.at[k].set(jnp.asarray(xy)), obs=tab.obs.at[k].set(True))
    state = state._replace(tracks=tab)
    rows = jnp.asarray(np.where(np.arange(32) < 20, np.arange(32), 0), jnp.int32)
    valid = jnp.asarray((np.arange(32) < 20) & (np.arange(32) != 5))
    blocks = msckf_update(state, rows, valid, config.noise, fcfg, focal)
    assert UPDATE_CHUNK < 20
    monkeypatch.setattr(update, "UPDATE_CHUNK", 32)
    whole = msckf_update(state, rows, valid, config.noise, fcfg, focal)
    (out, rep, points), (ref, rep_ref, points_ref) = blocks, whole
    assert int(rep.accepted.sum()) >= 15 and not bool(rep.accepted[5])
    assert np.abs(np.asarray(out.P - ref.P)).max() < 1e-12 * np.abs(np.asarray(ref.P)).max()
    for a, b in ((out.nav.p_n, ref.nav.p_n), (out.clones.p_nc, ref.clones.p_nc)):
        assert np.abs(np.asarray(a - b)).max() < 1e-12
    for name in ("status", "accepted", "dof"):
        assert np.array_equal(np.asarray(getattr(rep, name)), np.asarray(getattr(rep_ref, name)))
    np.testing.assert_allclose(np.asarray(rep.nis), np.asarray(rep_ref.nis), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(rep.nll), np.asarray(rep_ref.nll), rtol=1e-9)
    for a, b in zip(points, points_ref):  # of the rows asked for (the others are stand-ins)
        np.testing.assert_allclose(np.asarray(a)[valid], np.asarray(b)[valid], rtol=1e-9,
                                   atol=1e-12)
