"""Pinhole camera with radtan or equidistant lens distortion, in jax.numpy (jittable, float64).

Coordinates: ``p_c`` a point in the camera frame (m); ``xy_n`` undistorted normalized
coordinates ``(X/Z, Y/Z)`` (DESIGN.md eq 20); ``xy_d`` distorted normalized coordinates;
``uv`` pixels (px), ``u = fu x_d + cu``, ``v = fv y_d + cv``.

Distortion models (Kalibr / OpenCV conventions):
- ``radtan`` (k1, k2, p1, p2): ``x_d = x (1 + k1 r^2 + k2 r^4) + 2 p1 x y + p2 (r^2 + 2 x^2)``,
  ``y_d = y (1 + k1 r^2 + k2 r^4) + p1 (r^2 + 2 y^2) + 2 p2 x y``.
- ``equidistant`` (k1..k4): ``theta = atan(r)``,
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
  ``xy_d = (theta_d / r) xy_n``.
Undistortion inverts the distortion by Newton's method with the analytic 2x2 Jacobian.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.config import CameraConfig
from msckf_jax.core.state import float64_array

_EQUI_SERIES_R = 1e-4  # below this radius the equidistant terms use their Taylor series
_NEWTON_ITERATIONS = 12


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["intrinsics", "distortion"],
    meta_fields=["distortion_model", "resolution"],
)
@dataclasses.dataclass(frozen=True)
class Camera:
    """Camera model as a pytree; the model name and resolution are static."""

    intrinsics: jnp.ndarray  # (4,) fu, fv, cu, cv in px
    distortion: jnp.ndarray  # (4,) radtan k1 k2 p1 p2, or equidistant k1 k2 k3 k4
    distortion_model: str  # "radtan" or "equidistant"
    resolution: tuple[int, int]  # width, height in px


def camera_from_config(config: CameraConfig) -> Camera:
    """`Camera` (float64) from the configuration's camera section."""
    return Camera(
        intrinsics=float64_array(config.intrinsics),
        distortion=float64_array(config.distortion_coeffs),
        distortion_model=config.distortion_model,
        resolution=tuple(int(n) for n in config.resolution),
    )


def camera_matrix(cam: Camera) -> np.ndarray:
    """3x3 intrinsic matrix K (px) as numpy."""
    fu, fv, cu, cv = np.asarray(cam.intrinsics)
    return np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])


def _radtan(dist, xy_n):
    """Distorted coordinates and their Jacobian (..., 2), (..., 2, 2) for radtan."""
    k1, k2, p1, p2 = dist
    x, y = xy_n[..., 0], xy_n[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2
    dradial_dr2 = k1 + 2.0 * k2 * r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    dxd_dx = radial + 2.0 * x * x * dradial_dr2 + 2.0 * p1 * y + 6.0 * p2 * x
    dxd_dy = 2.0 * x * y * dradial_dr2 + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dx = 2.0 * x * y * dradial_dr2 + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dy = radial + 2.0 * y * y * dradial_dr2 + 6.0 * p1 * y + 2.0 * p2 * x
    J = jnp.stack([jnp.stack([dxd_dx, dxd_dy], -1), jnp.stack([dyd_dx, dyd_dy], -1)], -2)
    return jnp.stack([xd, yd], -1), J


def _equidistant(dist, xy_n):
    """Distorted coordinates and their Jacobian (..., 2), (..., 2, 2) for equidistant.

    ``xy_d = s(r) xy_n`` with ``s = theta_d / r``; the Jacobian is
    ``s I + (s'(r) / r) xy_n xy_n^T``. Near the optical axis both use the series
    ``s = 1 + a r^2 + b r^4`` (``a = k1 - 1/3``, ``b = 1/5 - k1 + k2``), NaN-free under AD.
    """
    k1, k2, k3, k4 = dist
    r2 = jnp.sum(xy_n * xy_n, axis=-1)
    small = r2 < _EQUI_SERIES_R**2
    r = jnp.sqrt(jnp.where(small, 1.0, r2))
    theta = jnp.arctan(r)
    t2 = theta * theta
    poly = 1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))
    dpoly = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
    theta_d = theta * poly
    a, b = k1 - 1.0 / 3.0, 0.2 - k1 + k2
    s = jnp.where(small, 1.0 + r2 * (a + r2 * b), theta_d / r)
    ds_dr_over_r = jnp.where(
        small, 2.0 * a + 4.0 * b * r2, (dpoly * r / (1.0 + r * r) - theta_d) / (r * r * r)
    )
    eye = jnp.eye(2, dtype=xy_n.dtype)
    J = s[..., None, None] * eye + ds_dr_over_r[..., None, None] * (
        xy_n[..., :, None] * xy_n[..., None, :]
    )
    return s[..., None] * xy_n, J


def _distort_and_jacobian(cam: Camera, xy_n):
    model = {"radtan": _radtan, "equidistant": _equidistant}[cam.distortion_model]
    return model(cam.distortion, xy_n)


def distort(cam: Camera, xy_n):
    """Distorted normalized coordinates (..., 2) of undistorted ones (..., 2)."""
    return _distort_and_jacobian(cam, xy_n)[0]


def distort_jacobian(cam: Camera, xy_n):
    """``d xy_d / d xy_n`` (..., 2, 2)."""
    return _distort_and_jacobian(cam, xy_n)[1]


def project_normalized(cam: Camera, xy_n):
    """Pixels (..., 2) of undistorted normalized coordinates (..., 2)."""
    return cam.intrinsics[:2] * distort(cam, xy_n) + cam.intrinsics[2:]


def project(cam: Camera, p_c):
    """Pixels (..., 2) of points (..., 3) in the camera frame (Z > 0)."""
    return project_normalized(cam, p_c[..., :2] / p_c[..., 2:3])


def normalize_jacobian(p_c):
    """``d xy_n / d p_c = (1/Z) [[1, 0, -X/Z], [0, 1, -Y/Z]]`` (..., 2, 3) (DESIGN errata)."""
    inv_z = 1.0 / p_c[..., 2]
    x, y = p_c[..., 0] * inv_z, p_c[..., 1] * inv_z
    one, zero = jnp.ones_like(x), jnp.zeros_like(x)
    rows = jnp.stack([jnp.stack([one, zero, -x], -1), jnp.stack([zero, one, -y], -1)], -2)
    return inv_z[..., None, None] * rows


def project_jacobian(cam: Camera, p_c):
    """``d uv / d p_c`` (..., 2, 3) in px/m."""
    J_dist = distort_jacobian(cam, p_c[..., :2] / p_c[..., 2:3])
    return cam.intrinsics[:2, None] * (J_dist @ normalize_jacobian(p_c))


def _inverse2(A):
    """Inverses of stacks of 2x2 matrices (..., 2, 2), by the adjugate."""
    det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
    adjugate = jnp.stack(
        [
            jnp.stack([A[..., 1, 1], -A[..., 0, 1]], -1),
            jnp.stack([-A[..., 1, 0], A[..., 0, 0]], -1),
        ],
        -2,
    )
    return adjugate / det[..., None, None]


def undistort(cam: Camera, uv):
    """Undistorted normalized coordinates (..., 2) of pixels (..., 2), by Newton iterations."""
    xy_d = (uv - cam.intrinsics[2:]) / cam.intrinsics[:2]

    def newton_step(_, xy_n):
        xy, J = _distort_and_jacobian(cam, xy_n)
        return xy_n - jnp.einsum("...ij,...j->...i", _inverse2(J), xy - xy_d)

    return jax.lax.fori_loop(0, _NEWTON_ITERATIONS, newton_step, xy_d)


def undistort_jacobian(cam: Camera, uv):
    """``d xy_n / d uv`` (..., 2, 2) in 1/px: the inverse distortion Jacobian over the focal."""
    return _inverse2(distort_jacobian(cam, undistort(cam, uv))) / cam.intrinsics[None, :2]
