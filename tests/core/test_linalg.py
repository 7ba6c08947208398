"""Closed-form small solves and the projector form of the null-space terms against LAPACK."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core.linalg import inv_logdet_spd, inv_spd, spd_quadratic_logdet
from msckf_jax.core.update import FeatureBlocks, _null_space_terms, projected_information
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
