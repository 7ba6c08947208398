"""Small dense linear algebra for the filter's per-feature solves.

jaxlib's batched LAPACK kernels on CPU split their batch over XLA's intra-op thread pool and
block a pool thread while they wait for it; two such kernels running at once (independent
operations, or every branch of a vmapped `lax.switch`) can wedge a 2-core machine's pool for
good: the vmapped Monte-Carlo replay hung that way. So the 2x2 and 3x3 solves are written
out, and the LAPACK calls left in a frame (this Cholesky and triangular solve, then the
update's LU) depend on each other, hence never run at once.
"""

import jax
import jax.numpy as jnp


def inv_spd(A):
    """Inverse of a small (2x2, 3x3) symmetric positive-definite matrix: its Cholesky factor
    ``L`` and ``L^-1`` written out entry by entry, ``A^-1 = L^-T L^-1`` (backward stable)."""
    return inv_logdet_spd(A)[0]


def inv_logdet_spd(A):
    """`inv_spd` of ``A`` and ``log det A = 2 sum log diag L``."""
    n = A.shape[-1]
    L = {}
    for j in range(n):
        L[j, j] = jnp.sqrt(A[j, j] - sum(L[j, k] ** 2 for k in range(j)))
        for i in range(j + 1, n):
            L[i, j] = (A[i, j] - sum(L[i, k] * L[j, k] for k in range(j))) / L[j, j]
    W = {}  # L^-1, lower triangular
    for i in range(n):
        W[i, i] = 1.0 / L[i, i]
        for j in range(i - 1, -1, -1):
            W[i, j] = -sum(L[i, k] * W[k, j] for k in range(j, i)) * W[i, i]
    zero = jnp.zeros_like(A[0, 0])
    W = jnp.stack([jnp.stack([W.get((i, j), zero) for j in range(n)]) for i in range(n)])
    return W.T @ W, 2.0 * sum(jnp.log(L[j, j]) for j in range(n))


def spd_quadratic_logdet(A, y):
    """``y^T A^-1 y`` and ``log det A`` of a symmetric positive-definite ``A`` (n x n), from
    its Cholesky factor ``L``: ``|L^-1 y|^2`` and ``2 sum log diag L`` (two dependent LAPACK
    calls)."""
    L = jnp.linalg.cholesky(A)
    w = jax.scipy.linalg.solve_triangular(L, y, lower=True)
    return w @ w, 2.0 * jnp.sum(jnp.log(jnp.diagonal(L)))
