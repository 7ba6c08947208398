"""Motion priors for tracking (S3.1, S3.3): the gyro-integrated rotation of the previous to the
current camera, and the predicted pixel of each feature in the current image.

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
