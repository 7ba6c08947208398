"""Two-point RANSAC with a known rotation (S3.5), on undistorted normalized coordinates.

With the rotation ``R_cp`` known (from the gyro), the epipolar constraint of a match
``f_p <-> f_c`` (homogeneous normalized coordinates) is linear in the translation direction:
``t . ((R_cp f_p) x f_c) = 0``, so two matches give a hypothesis ``t = n_1 x n_2``. A match's
error is the distance (normalized units) of ``f_c`` from its epipolar line ``t x R_cp f_p``.
When the median rotation-compensated displacement is under the threshold, the motion is taken
as rotation only (translation unobservable) and each match is judged by its displacement from
the median displacement (which absorbs a small error of ``R_cp`` as a uniform image shift).
"""

import numpy as np

from msckf_jax.frontend.prediction import homogeneous, predict_normalized


def epipolar_distance(t_c: np.ndarray, f_r: np.ndarray, f_c: np.ndarray) -> np.ndarray:
    """Distance (M, N) of each ``f_c`` (N, 3) from the line ``t_c x f_r`` for hypotheses (M, 3):
    ``|(t x f_r) . f_c| = |t . (f_r x f_c)|`` over the norm of the line's first two
    components, ``(t_1 f_2 - t_2 f_1, t_2 f_0 - t_0 f_2)``."""
    numerator = np.abs(t_c @ np.cross(f_r, f_c).T)
    t0, t1, t2 = (t_c[:, i, None] for i in range(3))
    f0, f1, f2 = f_r.T
    return numerator / np.maximum(np.hypot(t1 * f2 - t2 * f1, t2 * f0 - t0 * f2), 1e-12)


def two_point_ransac(
    xy_p: np.ndarray,
    xy_c: np.ndarray,
    R_cp: np.ndarray,
    threshold: float,
    iterations: int,
    seed: int = 0,
) -> np.ndarray:
    """Inlier mask (N,) of matches ``xy_p -> xy_c`` (N, 2), threshold in normalized units."""
    xy_r = predict_normalized(xy_p, R_cp)[0]
    displacement = xy_c - xy_r
    n = len(xy_p)
    if n < 3:
        return np.ones(n, dtype=bool)
    if np.median(np.linalg.norm(displacement, axis=1)) < threshold:
        shift = np.median(displacement, axis=0)
        return np.linalg.norm(displacement - shift, axis=1) < threshold
    f_r, f_c = homogeneous(xy_r), homogeneous(xy_c)
    normals = np.cross(f_r, f_c)
    rng = np.random.default_rng(seed)
    first = rng.integers(n, size=iterations)
    second = (first + rng.integers(1, n, size=iterations)) % n
    t_c = np.cross(normals[first], normals[second])
    t_c /= np.maximum(np.linalg.norm(t_c, axis=1, keepdims=True), 1e-300)
    inliers = epipolar_distance(t_c, f_r, f_c) < threshold
    best = inliers[np.argmax(inliers.sum(axis=1))]
    t_refined = np.linalg.svd(normals[best], full_matrices=False)[2][-1]
    return epipolar_distance(t_refined[None], f_r, f_c)[0] < threshold
