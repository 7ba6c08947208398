"""Rotation utilities against their definitions and against autodiff."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core import geometry as geo
from tests.helpers import assert_jacobian

RNG = np.random.default_rng(0)
_AXES = RNG.normal(size=(5, 3))
ROTVECS = [a / np.linalg.norm(a) * s for a, s in zip(_AXES, (1e-9, 1e-4, 0.3, 1.5, 3.0))] + [
    np.array([np.pi - 1e-6, 0.0, 0.0])
]


@pytest.mark.parametrize("phi", ROTVECS)
def test_exp_log_roundtrip(phi):
    phi = jnp.asarray(phi)
    assert np.allclose(geo.so3_log(geo.so3_exp(phi)), phi, atol=1e-9)
    assert np.allclose(geo.rotvec_from_quat(geo.quat_from_rotvec(phi)), phi, atol=1e-9)


@pytest.mark.parametrize("phi", ROTVECS)
def test_quaternion_matches_matrix_exponential(phi):
    phi = jnp.asarray(phi)
    R = geo.so3_exp(phi)
    assert np.allclose(geo.quat_to_rot(geo.quat_from_rotvec(phi)), R, atol=1e-12)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(geo.quat_to_rot(geo.rot_to_quat(R)), R, atol=1e-12)


def test_hamilton_product_composes_rotations():
    q_ab = geo.quat_from_rotvec(jnp.array([0.3, -0.2, 0.5]))
    q_bc = geo.quat_from_rotvec(jnp.array([-1.0, 0.4, 0.1]))
    R_ac = geo.quat_to_rot(geo.quat_mul(q_ab, q_bc))
    assert np.allclose(R_ac, geo.quat_to_rot(q_ab) @ geo.quat_to_rot(q_bc), atol=1e-12)
    # Hamilton: i * j = k.
    i, j = jnp.array([0.0, 1, 0, 0]), jnp.array([0.0, 0, 1, 0])
    assert np.allclose(geo.quat_mul(i, j), [0, 0, 0, 1])
    assert np.allclose(geo.quat_mul(q_ab, geo.quat_conj(q_ab)), [1, 0, 0, 0], atol=1e-12)


def test_skew_is_cross_product():
    a, b = RNG.normal(size=3), RNG.normal(size=3)
    assert np.allclose(geo.skew(jnp.asarray(a)) @ b, np.cross(a, b))


@pytest.mark.parametrize("phi", ROTVECS[:5])
def test_left_jacobian_against_autodiff(phi):
    """exp(phi + d) = exp(J_l(phi) d) exp(phi): J_l = d/dd log(exp(phi + d) exp(phi)^T)."""
    phi = jnp.asarray(phi)
    R0 = geo.so3_exp(phi)
    assert_jacobian(geo.so3_left_jacobian(phi),
                    lambda d: geo.so3_log(geo.so3_exp(phi + d) @ R0.T), jnp.zeros(3), atol=1e-9)


def test_gradients_finite_at_zero_angle():
    g = jax.grad(lambda p: jnp.sum(geo.quat_from_rotvec(p)) + jnp.sum(geo.so3_exp(p)))(
        jnp.zeros(3))
    assert np.all(np.isfinite(g))
    g = jax.grad(lambda q: jnp.sum(geo.rotvec_from_quat(q)))(jnp.array([1.0, 0, 0, 0]))
    assert np.all(np.isfinite(g))
