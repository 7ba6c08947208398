"""The camera model of `msckf_jax.core.camera` on the host, in OpenCV (no device calls, so the
frontend never waits on the filter's queued work): pixels to undistorted normalized coordinates
and back, (N, 2) float64 numpy. OpenCV's radtan and fisheye models are the core's radtan and
equidistant ones; the tests hold the two implementations together."""

import cv2
import numpy as np

from msckf_jax.core.camera import Camera, camera_matrix

# radtan undistortion iterates until the reprojection error is under 1e-8 px (OpenCV's default
# is 5 iterations without a convergence test); fisheye's Newton iteration on theta (rad)
_RADTAN_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-8)
_FISHEYE_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-14)


def _opencv(cam: Camera):
    """OpenCV's form of ``cam``: the 3x3 matrix K, the coefficients, and whether it is radtan."""
    return camera_matrix(cam), np.asarray(cam.distortion, dtype=np.float64), (
        cam.distortion_model == "radtan")


def undistort_points(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """Undistorted normalized coordinates (N, 2) of pixels ``uv`` (N, 2)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    if len(uv) == 0:
        return np.zeros((0, 2))
    K, dist, radtan = _opencv(cam)
    if radtan:
        xy = cv2.undistortPoints(uv, K, dist, criteria=_RADTAN_CRITERIA)
    else:
        xy = cv2.fisheye.undistortPoints(uv, K, dist, criteria=_FISHEYE_CRITERIA)
    return xy.reshape(-1, 2)


def project_points_normalized(cam: Camera, xy_n: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of undistorted normalized coordinates ``xy_n`` (N, 2)."""
    xy_n = np.asarray(xy_n, dtype=np.float64).reshape(-1, 2)
    if len(xy_n) == 0:
        return np.zeros((0, 2))
    rays = np.column_stack([xy_n, np.ones(len(xy_n))]).reshape(-1, 1, 3)
    (K, dist, radtan), zero = _opencv(cam), np.zeros(3)
    if radtan:
        uv = cv2.projectPoints(rays, zero, zero, K, dist)[0]
    else:
        uv = cv2.fisheye.projectPoints(rays, zero, zero, K, dist)[0]
    return uv.reshape(-1, 2)
