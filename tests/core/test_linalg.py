"""Closed-form small solves and the projector form of the null-space terms against LAPACK."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core.linalg import inv_logdet_spd, inv_spd, spd_quadratic_logdet
from msckf_jax.core.update import (
    FeatureBlocks,
    _null_space_terms,
    projected_information,
    track_correlation,
)
from tests.helpers import null_space_rows


def conditioned(rng, n, cond):
    """A random n x n matrix with singular values from 1 down to 1/cond."""
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return U @ np.diag(np.logspace(0, -np.log10(cond), n)) @ V.T


@pytest.mark.parametrize("cond", [1.0, 1e3, 1e8])
def test_small_spd_inverses(cond):
    rng = np.random.default_rng(1)
    for n in (2, 3):
        for _ in range(5):
            B = conditioned(rng, n, np.sqrt(cond))
            A = B @ B.T * rng.uniform(0.1, 10.0)
            ref = np.linalg.inv(A)
            err = np.max(np.abs(np.asarray(inv_spd(A)) - ref)) / np.max(np.abs(ref))
            assert err < 1e-15 * cond * 10, (n, cond, err)
            logdet = float(inv_logdet_spd(A)[1])
            assert abs(logdet - np.linalg.slogdet(A)[1]) < 1e-14 * cond * max(1.0, abs(logdet))


@pytest.mark.parametrize("cond", [1.0, 1e6])
def test_spd_quadratic_logdet(cond):
    rng = np.random.default_rng(2)
    B = conditioned(rng, 12, np.sqrt(cond))
    A = B @ B.T
    y = rng.normal(size=12)
    quad, logdet = spd_quadratic_logdet(A, y)
    ref = y @ np.linalg.solve(A, y)
    assert abs(float(quad) - ref) < 1e-15 * cond * 10 * abs(ref)
    ref_logdet = np.linalg.slogdet(A)[1]
    assert abs(float(logdet) - ref_logdet) < 1e-12 * (abs(ref_logdet) + 12)


def qr_terms(blocks, P_cc, sigma2):
    """The null-space terms by an explicit complete QR of H_f (the textbook construction)."""
    H0, r0 = null_space_rows(blocks)
    S0 = H0 @ P_cc @ H0.T + sigma2 * np.eye(len(r0))
    return H0.T @ H0, H0.T @ r0, r0 @ np.linalg.solve(S0, r0), np.linalg.slogdet(S0)[1]


@pytest.mark.parametrize("spread", [1.0, 1e-3])
def test_null_space_terms_equal_the_qr_construction(spread):
    """Random blocks with 3 of 8 slots unobserved; ``spread`` 1e-3 makes H_f nearly rank 2
    (a far feature seen over a short baseline)."""
    rng = np.random.default_rng(3)
    N, seen = 8, np.array([1, 1, 0, 1, 1, 0, 1, 0], bool)
    base = rng.normal(size=(2, 3))
    H_f = base + spread * rng.normal(size=(N, 2, 3))
    m = seen[:, None, None]
    blocks = FeatureBlocks(rng.normal(size=(N, 2)) * 1e-3 * seen[:, None],
                           rng.normal(size=(N, 2, 6)) * m, H_f * m)
    B = rng.normal(size=(6 * N, 6 * N))
    P_cc = 1e-4 * B @ B.T / N
    sigma2 = (1.5 / 458.0) ** 2
    terms = jax.jit(_null_space_terms)(blocks, P_cc, sigma2)
    info = projected_information(jax.tree.map(lambda x: x[None], terms), jnp.ones(1))
    got = info, terms.vec, terms.nis, terms.logdet
    ref = qr_terms(blocks, P_cc, sigma2)
    tol = 1e-14 / spread**2
    for name, a, b in zip(("info", "vec", "nis", "logdet"), got, ref):
        err = np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b))
        print(f"{name} spread {spread:g}: relative error {err:.2e}")
        assert err < tol, (name, err)


def test_correlated_track_terms_equal_generalized_least_squares():
    """A track seen in 6 of 8 slots whose frames are out of slot order (a ring buffer), its
    error exponentially correlated (``exp(-|frames apart| / tau)``): the whitened terms equal
    the generalized least squares of the dense covariance ``s^2 exp(-|f_k - f_l| / tau)``:
    projected information ``s^2 H_x^T Q_e H_x``, ``Q_e = C^-1 - C^-1 H_f (H_f^T C^-1 H_f)^-1
    H_f^T C^-1``, the point's gain, the NIS of the innovation covariance, and the restricted
    likelihood's log det ``log det S + log det (H_f^T S^-1 H_f) - log det (H_f^T H_f)``."""
    rng = np.random.default_rng(4)
    N, tau, sigma2 = 8, 2.5, (1.2 / 458.0) ** 2
    seen = np.array([1, 1, 0, 1, 1, 1, 0, 1], bool)
    frame = jnp.array([5, 2, 11, 0, 7, 3, 1, 4])
    m = seen[:, None, None]
    blocks = FeatureBlocks(rng.normal(size=(N, 2)) * 1e-3 * seen[:, None],
                           rng.normal(size=(N, 2, 6)) * m, rng.normal(size=(N, 2, 3)) * m)
    B = rng.normal(size=(6 * N, 6 * N))
    P_cc = 1e-4 * B @ B.T / N
    corr = track_correlation(jnp.asarray(seen), frame, tau)
    # slot 1 (frame 2) follows slot 3 (frame 0), slot 7 (frame 4) slot 5 (frame 3), 3 none
    assert int(corr.pred[1]) == 3 and int(corr.pred[7]) == 5 and int(corr.pred[4]) == 0
    assert float(corr.a[3]) == 0.0 and abs(float(corr.a[4]) - np.exp(-2 / tau)) < 1e-15
    terms = jax.jit(_null_space_terms)(blocks, P_cc, sigma2, corr)
    info = projected_information(jax.tree.map(lambda x: x[None], terms), jnp.ones(1))
    # dense reference over the observed rows
    idx = np.flatnonzero(seen)
    f = np.asarray(frame)[idx]
    C_e = sigma2 * np.kron(np.exp(-np.abs(f[:, None] - f[None, :]) / tau), np.eye(2))
    H_x = np.zeros((2 * len(idx), 6 * N))
    for k, i in enumerate(idx):
        H_x[2 * k:2 * k + 2, 6 * i:6 * i + 6] = blocks.H_c[i]
    H_f = np.asarray(blocks.H_f)[idx].reshape(-1, 3)
    r = np.asarray(blocks.r)[idx].reshape(-1)

    def projector(C):
        C_inv = np.linalg.inv(C)
        return C_inv - C_inv @ H_f @ np.linalg.solve(H_f.T @ C_inv @ H_f, H_f.T @ C_inv)

    Q_e = projector(C_e)
    S = H_x @ P_cc @ H_x.T + C_e
    F_w = sigma2 * H_f.T @ np.linalg.solve(C_e, H_f)
    ref = {"info": sigma2 * H_x.T @ Q_e @ H_x, "vec": sigma2 * H_x.T @ Q_e @ r,
           "gain": np.linalg.solve(F_w, sigma2 * H_f.T @ np.linalg.solve(C_e, H_x)),
           "nis": r @ projector(S) @ r,
           "logdet": (np.linalg.slogdet(S)[1] - np.linalg.slogdet(H_f.T @ H_f)[1]
                      + np.linalg.slogdet(H_f.T @ np.linalg.solve(S, H_f))[1])}
    got = {"info": info, "vec": terms.vec, "gain": terms.gain, "nis": terms.nis,
           # the unobserved slots' rows add sigma2 eigenvalues to S0
           "logdet": terms.logdet - 2 * (N - len(idx)) * np.log(sigma2)}
    for name in ref:
        err = np.max(np.abs(np.asarray(got[name]) - ref[name])) / np.max(np.abs(ref[name]))
        print(f"{name}: relative error {err:.2e}")
        assert err < 1e-10, (name, err)
    white = jax.jit(_null_space_terms)(blocks, P_cc, sigma2)
    white_info = projected_information(jax.tree.map(lambda x: x[None], white), jnp.ones(1))
    assert np.max(np.abs(white_info - info)) > 0.1 * np.max(np.abs(info))  # the model matters
