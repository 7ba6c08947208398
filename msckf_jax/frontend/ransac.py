"""Two-point RANSAC with a known rotation (S3.5), on undistorted normalized coordinates.

With the rotation ``R_cp`` known (from the gyro), the epipolar constraint of a match
``f_p <-> f_c`` (homogeneous normalized coordinates) is linear in the translation direction:
``t . ((R_cp f_p) x f_c) = 0``, so two matches give a hypothesis ``t = n_1 x n_2``. A match's
error is the distance (normalized units) of ``f_c`` from its epipolar line ``t x R_cp f_p``.
When the median rotation-compensated displacement is under the threshold, the motion is taken
as mostly rotation (the translation's direction is not determined by the matches that barely
move, which every hypothesis explains) and each match is judged by its displacement from the
median displacement (which absorbs a small error of ``R_cp`` as a uniform image shift). The
matches that fail that test are then tested for parallax: near points of a slowly translating
camera move by more than the threshold while the median moves less, and they lie on the
epipolar lines of one translation. Two-point RANSAC on those matches alone (their shift
removed) keeps them when one translation explains at least half of them and at least
`MIN_PARALLAX_SUPPORT`; outliers rarely agree on a translation (two of them always define
one, hence the minimum). Without this test, on a rendered 40 s flight (V1_01's path), 46 % of
the new features were rejected at their first frame (against 0.4 % of the older ones), with a
true tracking error of 0.07 px (median).
"""

import numpy as np

from msckf_jax.frontend.prediction import homogeneous, predict_normalized

MIN_PARALLAX_SUPPORT = 8  # matches on one translation's epipolar lines, beyond the median's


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
    rng = np.random.default_rng(seed)
    if np.median(np.linalg.norm(displacement, axis=1)) >= threshold:
        return _on_epipolar_lines(xy_r, xy_c, threshold, iterations, rng)
    shift = np.median(displacement, axis=0)
    inliers = np.linalg.norm(displacement - shift, axis=1) < threshold
    rest = np.flatnonzero(~inliers)
    if len(rest) >= MIN_PARALLAX_SUPPORT:
        on_line = _on_epipolar_lines(xy_r[rest], xy_c[rest] - shift, threshold, iterations, rng)
        if np.count_nonzero(on_line) >= max(MIN_PARALLAX_SUPPORT, 0.5 * len(rest)):
            inliers[rest[on_line]] = True
    return inliers


def _on_epipolar_lines(xy_r, xy_c, threshold, iterations, rng) -> np.ndarray:
    """Inlier mask of the matches ``xy_r -> xy_c`` (rotation-compensated, N >= 2) on the
    epipolar lines of the translation that explains most of them (two-point hypotheses, the
    best refined on its inliers)."""
    n = len(xy_r)
    f_r, f_c = homogeneous(xy_r), homogeneous(xy_c)
    normals = np.cross(f_r, f_c)
    first = rng.integers(n, size=iterations)
    second = (first + rng.integers(1, n, size=iterations)) % n
    t_c = np.cross(normals[first], normals[second])
    t_c /= np.maximum(np.linalg.norm(t_c, axis=1, keepdims=True), 1e-300)
    inliers = epipolar_distance(t_c, f_r, f_c) < threshold
    best = inliers[np.argmax(inliers.sum(axis=1))]
    t_refined = np.linalg.svd(normals[best], full_matrices=False)[2][-1]
    return epipolar_distance(t_refined[None], f_r, f_c)[0] < threshold
