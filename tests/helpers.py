"""Test aids shared across the suite: Jacobians against autodiff, compilation counts, estimates
made from ground truth by a known transform."""

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.config import CameraConfig, default_config_path, load_config
from msckf_jax.core import camera as C
from msckf_jax.core.geometry import quat_from_rotvec, quat_mul, so3_exp
from msckf_jax.core.state import CLONE_DIM, CORE_DIM, LANDMARK_DIM, initial_state, nav_state
from msckf_jax.datasets.groundtruth import GroundTruth

EUROC = load_config(default_config_path()).camera
# A fisheye lens: TUM-VI cam0's equidistant coefficients at a focal length that puts the
# image corners at 73 degrees off axis (inside the pinhole half-space).
FISHEYE = CameraConfig(
    model="pinhole",
    distortion_model="equidistant",
    intrinsics=(350.0, 350.0, 376.0, 240.0),
    distortion_coeffs=(0.0034823894022493434, 0.0007150348452162257, -0.0020532361418706202,
                       0.00020293673591811182),
    resolution=(752, 480),
    T_body_cam=tuple(tuple(row) for row in np.eye(4)),
)
CAMERAS = {"radtan": C.camera_from_config(EUROC), "equidistant": C.camera_from_config(FISHEYE)}


def all_pixels(cam) -> np.ndarray:
    """Every pixel (H W, 2) of ``cam``'s image, row by row."""
    w, h = cam.resolution
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    return np.stack([u.ravel(), v.ravel()], axis=-1)


N_POSES = 601  # 30 s at 20 Hz, as a run of the shipped tracks


def assert_jacobian(analytic, fn, x, atol: float, relative: bool = False) -> np.ndarray:
    """Hold ``analytic`` against ``jax.jacfwd(fn)(x)`` (float64): the largest absolute
    difference at most ``atol`` (times ``max(1, max |J|)`` when ``relative``). Returns the
    autodiff Jacobian, so a caller can also show that a wrong variant is caught."""
    autodiff = np.asarray(jax.jacfwd(fn)(x))
    analytic = np.asarray(analytic)
    assert analytic.shape == autodiff.shape, (analytic.shape, autodiff.shape)
    assert autodiff.dtype == np.float64
    scale = max(1.0, float(np.abs(autodiff).max())) if relative else 1.0
    error = float(np.abs(analytic - autodiff).max())
    assert error <= atol * scale, f"Jacobian off by {error:.3g} (tolerance {atol * scale:.3g})"
    return autodiff


def compiled_variants(jitted) -> int:
    """How many programs a `jax.jit` function has compiled so far (one per input signature)."""
    return jitted._cache_size()


def moved(gt: GroundTruth, rotvec, shift, noise_m=0.0, seed=0) -> GroundTruth:
    """The first `N_POSES` ground-truth poses, left-multiplied by (exp(rotvec), shift) (rad, m),
    with zero-mean Gaussian position noise of ``noise_m`` (m) per axis."""
    rotvec = np.asarray(rotvec, float)
    R = np.asarray(so3_exp(rotvec))
    q = np.asarray(quat_mul(np.asarray(quat_from_rotvec(rotvec))[None], gt.q_nb[:N_POSES]))
    noise = np.random.default_rng(seed).normal(0.0, noise_m, (N_POSES, 3))
    p = gt.p_n[:N_POSES] @ R.T + np.asarray(shift) + (noise - noise.mean(axis=0))
    nan3 = np.full((N_POSES, 3), np.nan)
    return GroundTruth(gt.t[:N_POSES], p, q, nan3, nan3, nan3)


def null_space_rows(blocks):
    """Textbook null-space projection of one feature: ``V`` from a complete QR of ``H_f``
    (2N x 3), then ``H0 = V^T H_x`` (2N - 3 x 6N, clone columns) and ``r0 = V^T r``."""
    N = blocks.r.shape[0]
    H_f = np.asarray(blocks.H_f).reshape(2 * N, 3)
    H_x = np.zeros((2 * N, 6 * N))
    for i in range(N):
        H_x[2 * i:2 * i + 2, 6 * i:6 * i + 6] = blocks.H_c[i]
    Q, _ = np.linalg.qr(H_f, mode="complete")
    V = Q[:, 3:]
    return V.T @ H_x, V.T @ np.asarray(blocks.r).reshape(2 * N)


def random_nav(rng):
    """A random IMU state (any attitude, small biases)."""
    return nav_state(0.0, np.asarray(quat_from_rotvec(jnp.asarray(rng.normal(size=3)))),
                     rng.normal(size=3), rng.normal(size=3), rng.normal(size=3) * 0.01,
                     rng.normal(size=3) * 0.1)


def window_state(config, rng, N, L=0, F=4):
    """A filter state with ``N`` valid clones along a 1 m line (each its own first estimate:
    the extrinsic is the identity), ``L`` empty landmark slots, ``F`` empty track rows and a
    random, correlated covariance over the IMU and the clones (landmark rows zero)."""
    state = initial_state(random_nav(rng), config.noise, N, F, L)
    q_nc = jnp.stack([quat_from_rotvec(jnp.asarray(rng.normal(size=3) * 0.1)) for _ in range(N)])
    p_nc = jnp.asarray(np.linspace(0, 1.0, N)[:, None] * [1.0, 0.2, 0.1])
    n = CORE_DIM + CLONE_DIM * N
    B = rng.normal(size=(n, n))
    P = np.zeros((n + LANDMARK_DIM * L,) * 2)
    P[:n, :n] = 1e-4 * B @ B.T / n + 1e-6 * np.eye(n)
    clones = state.clones._replace(q_nc=q_nc, p_nc=p_nc, q_nb_fej=q_nc, p_nb_fej=p_nc,
                                   valid=jnp.ones(N, bool), frame=jnp.arange(N, dtype=jnp.int32))
    return state._replace(clones=clones, P=jnp.asarray(P))
