"""Motion priors for tracking (S3.1, S3.3): the gyro-integrated rotation of the previous to the
current camera, its translation from the filter's velocity, each track's depth from its own
observations, and the predicted pixel of each feature in the current image.

``R_cp`` rotates previous-camera vectors into the current camera frame (``v_c = R_cp v_p``,
DESIGN.md's ``C_p^c``); ``p_cp`` is the previous camera origin in the current camera frame (m),
so a point ``X_p`` (m, previous camera frame) is ``X_c = R_cp X_p + p_cp``.
"""

import cv2
import numpy as np

from msckf_jax.core.camera import Camera
from msckf_jax.frontend.lens import project_points_normalized


def gyro_rotation_b(t_imu_s, gyro_b, t0_s: float, t1_s: float, bias_b=None) -> np.ndarray:
    """``R_{b0 b1}``: rotation of the body at ``t1_s`` into the body at ``t0_s``.

    ``gyro_b`` (M, 3) rad/s at increasing times ``t_imu_s`` (M,) s, linearly interpolated at
    the interval ends (held at the first/last sample outside them) and integrated with the
    midpoint rate of each sub-interval; ``bias_b`` (3,) rad/s is subtracted when given.
    """
    t_imu_s = np.asarray(t_imu_s, dtype=np.float64)
    gyro_b = np.asarray(gyro_b, dtype=np.float64)
    inside = (t_imu_s > t0_s) & (t_imu_s < t1_s)
    t_knots = np.concatenate([[t0_s], t_imu_s[inside], [t1_s]])
    rate = np.stack([np.interp(t_knots, t_imu_s, gyro_b[:, i]) for i in range(3)], axis=-1)
    if bias_b is not None:
        rate = rate - np.asarray(bias_b, dtype=np.float64)
    R_b0_bk = np.eye(3)
    for dt, w_mid in zip(np.diff(t_knots), 0.5 * (rate[1:] + rate[:-1])):
        R_b0_bk = R_b0_bk @ cv2.Rodrigues(w_mid * dt)[0]
    return R_b0_bk


def camera_rotation(R_b0_b1: np.ndarray, R_bc: np.ndarray) -> np.ndarray:
    """``R_cp``: the previous (0) to current (1) camera rotation, ``R_cb R_b1b0 R_bc``."""
    return R_bc.T @ R_b0_b1.T @ R_bc


def camera_translation(R_nb0, R_b0b1, v_n, dt_s: float, p_bc, R_bc) -> np.ndarray:
    """``p_cp`` (3,) m: the previous camera's origin in the current camera frame, for a body at
    attitude ``R_nb0`` at the previous image, rotating by ``R_b0b1`` and moving at a constant
    ``v_n`` (m/s, n) for ``dt_s``; the camera at ``p_bc`` (m, b) with ``R_bc``. With
    ``R_nb1 = R_nb0 R_b0b1``, the camera origin moves by ``v dt + (R_nb1 - R_nb0) p_bc`` (n),
    and ``p_cp = -(R_nb1 R_bc)^T`` of that."""
    R_nb1 = R_nb0 @ R_b0b1
    moved_n = np.asarray(v_n, dtype=np.float64) * dt_s + (R_nb1 - R_nb0) @ p_bc
    return -(R_nb1 @ R_bc).T @ moved_n


def triangulated_depths(ray_c, base_c, xy_c, min_parallax_rad: float) -> np.ndarray:
    """Depth (N,) m along the current camera's z of each track, from the ray ``ray_c`` (N, 3)
    of its first observation and that camera's origin ``base_c`` (N, 3) m, both in the
    current camera frame, and its current coordinates ``xy_c`` (N, 2): the least-squares
    ``d_0 ray + base = d [x_c, 1]``. NaN where the two rays are less than
    ``min_parallax_rad`` apart, a depth is not positive, or the origin is unknown (NaN)."""
    f = homogeneous(xy_c)
    rr, rf, ff = (np.einsum("ij,ij->i", a, b) for a, b in ((ray_c, ray_c), (ray_c, f), (f, f)))
    rb, fb = np.einsum("ij,ij->i", ray_c, base_c), np.einsum("ij,ij->i", f, base_c)
    det = rr * ff - rf * rf  # of the normal equations [[rr, -rf], [-rf, ff]] [d_0, d] = [-rb, fb]
    with np.errstate(divide="ignore", invalid="ignore"):
        d_0, d = (rf * fb - ff * rb) / det, (rr * fb - rf * rb) / det
        parallax = np.arccos(np.clip(rf / np.sqrt(rr * ff), -1.0, 1.0))
    known = (parallax > min_parallax_rad) & (d_0 > 0) & (d > 0)
    return np.where(known, d, np.nan)


def homogeneous(xy: np.ndarray) -> np.ndarray:
    """Homogeneous coordinates (N, 3) ``[x, y, 1]`` of normalized coordinates (N, 2)."""
    return np.concatenate([xy, np.ones((len(xy), 1))], axis=1)


def predict_normalized(xy_p: np.ndarray, R_cp: np.ndarray, p_cp=None, depth_p=None):
    """Predicted undistorted normalized coordinates (N, 2) in the current camera.

    Rotation only, ``x_c ~ R_cp [x_p, 1]`` (eq 1c), for features without a positive finite
    ``depth_p`` (m, along the previous camera's z); with ``p_cp`` and a depth,
    ``X_c = R_cp (depth [x_p, 1]) + p_cp``. Also returns a mask (N,) of predictions in front.
    """
    X_c = homogeneous(xy_p) @ R_cp.T
    if p_cp is not None and depth_p is not None:
        depth_p = np.asarray(depth_p, dtype=np.float64)
        known = np.isfinite(depth_p) & (depth_p > 0)
        with_translation = depth_p[:, None] * X_c + np.asarray(p_cp, dtype=np.float64)
        X_c = np.where(known[:, None], with_translation, X_c)
    in_front = X_c[:, 2] > 1e-6
    z = np.where(in_front, X_c[:, 2], 1.0)
    return X_c[:, :2] / z[:, None], in_front


def predict_pixels(cam: Camera, uv_p, xy_p, R_cp, p_cp=None, depth_p=None) -> np.ndarray:
    """Predicted pixels (N, 2) float32 in the current image; ``uv_p`` where behind the camera."""
    xy_c, in_front = predict_normalized(xy_p, R_cp, p_cp, depth_p)
    uv_c = project_points_normalized(cam, xy_c)
    return np.where(in_front[:, None], uv_c, uv_p).astype(np.float32)
