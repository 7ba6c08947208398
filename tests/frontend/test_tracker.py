"""The KLT frontend on real EuRoC V1_01 frames shipped in msckf_jax/data (static camera)."""

import cv2
import numpy as np
import pytest

from msckf_jax.config import default_config_path, load_config
from msckf_jax.core.camera import camera_from_config
from msckf_jax.core.geometry import quat_normalize, quat_to_rot
from msckf_jax.datasets import shipped
from msckf_jax.datasets.euroc import iter_images
from msckf_jax.frontend import features
from msckf_jax.frontend.prediction import (
    camera_rotation,
    camera_translation,
    gyro_rotation_b,
    homogeneous,
    predict_normalized,
    predict_pixels,
    triangulated_depths,
)
from msckf_jax.frontend.ransac import epipolar_distance, two_point_ransac
from msckf_jax.frontend.tracker import (
    TrackerConfig,
    initial_state,
    klt_forward_backward,
    opencv_threads,
    prepare_image,
    track_frame,
)
from msckf_jax.sim.warp import in_view, rotated_view

DATASET = shipped("euroc_v1_01_micro")
CONFIG = TrackerConfig()
CAMERA_CONFIG = load_config(default_config_path()).camera
CAM = camera_from_config(CAMERA_CONFIG)
FOCAL_PX = float(np.mean(CAMERA_CONFIG.intrinsics[:2]))


@pytest.fixture(scope="module")
def frames():
    return [image for _, image in iter_images(DATASET)]


@pytest.fixture(scope="module")
def first(frames):
    return initial_state(CONFIG, CAM, frames[0])


def _cells(uv):
    cell_px = (CAM.resolution[0] / CONFIG.grid_cols, CAM.resolution[1] / CONFIG.grid_rows)
    n_cells = CONFIG.grid_cols * CONFIG.grid_rows
    return np.bincount(features.cell_index(uv, cell_px, CONFIG.grid_cols), minlength=n_cells)


def test_at_least_150_features_per_frame_spread_over_the_grid(frames):
    for image in frames:
        _, tracks = initial_state(CONFIG, CAM, image)
        per_cell = _cells(tracks.uv)
        assert 150 <= len(tracks.ids) <= CONFIG.max_features
        assert np.count_nonzero(per_cell) >= 36  # of 40 cells
        assert per_cell.max() <= CONFIG.max_per_cell
        assert len(np.unique(tracks.ids)) == len(tracks.ids)


def test_static_tracks_survive_without_drift(frames, first):
    """Twelve frames of a still camera. The tracks are aligned against their first frame's
    patches with an affine warp, which a direct KLT from the first frame to the last does not
    estimate: they differ by 0.060 px (median; 0.011 px for KLT's chained tracks) and by up to
    0.56 px on single features (0.36 px), and a homography through the tracks leaves 0.26 px
    at the 90th percentile (0.24 px)."""
    state, tracks0 = first
    for image in frames[1:]:
        state, tracks = track_frame(CONFIG, CAM, state, image)
    survived, i0, i1 = np.intersect1d(tracks0.ids, tracks.ids, return_indices=True)
    survival = len(survived) / len(tracks0.ids)
    assert np.all(tracks.ages[i1] == len(frames))
    # drift: the chained track against one direct KLT from the first to the last frame
    direct, ok = klt_forward_backward(CONFIG, frames[0], frames[-1], tracks0.uv[i0],
                                      tracks0.uv[i0])
    drift = np.linalg.norm(tracks.uv[i1] - direct, axis=1)[ok]
    # and the residual of one homography (the camera barely moves: 2 mm)
    H = cv2.findHomography(tracks0.uv[i0], tracks.uv[i1], 0)[0]
    mapped = cv2.perspectiveTransform(tracks0.uv[i0].reshape(-1, 1, 2), H).reshape(-1, 2)
    residual = np.linalg.norm(mapped - tracks.uv[i1], axis=1)
    print(f"survival {survival:.3f} over {len(frames)} frames; drift median "
          f"{np.median(drift):.3f} max {drift.max():.3f} px; homography residual p90 "
          f"{np.percentile(residual, 90):.3f} px")
    assert survival >= 0.9
    assert np.median(drift) < 0.1 and np.percentile(residual, 90) < 0.5


def test_gyro_prediction_on_rotated_real_frames(frames, first):
    _, tracks = first
    axis = np.array([0.2, 1.0, 0.1]) / np.linalg.norm([0.2, 1.0, 0.1])
    within = {}
    for degrees in (2, 5, 10, 15):
        R_cp = cv2.Rodrigues(axis * np.deg2rad(degrees))[0]
        view, seen = rotated_view(CAM, frames[0], R_cp, CONFIG.window_px)
        truth = predict_pixels(CAM, tracks.uv, tracks.xy_n, R_cp)
        visible = in_view(truth, seen)
        for name, guess in (("gyro", truth), ("none", tracks.uv)):
            uv, ok = klt_forward_backward(CONFIG, frames[0], view, tracks.uv, guess)
            hit = ok & (np.linalg.norm(uv - truth, axis=1) < 0.5)
            within[degrees, name] = np.count_nonzero(hit & visible) / np.count_nonzero(visible)
        print(f"{degrees:2d} deg: {np.count_nonzero(visible)} visible tracks, within 0.5 px: "
              f"gyro prediction {within[degrees, 'gyro']:.2f}, none {within[degrees, 'none']:.2f}")
    assert within[15, "gyro"] >= 0.9
    assert all(within[d, "gyro"] >= within[d, "none"] for d in (2, 5, 10, 15))
    assert within[15, "gyro"] > within[15, "none"] + 0.2

    # the whole tracker step at 15 degrees (the last view), given the gyro rotation
    state, _ = first
    state, out = track_frame(CONFIG, CAM, state, view, R_cp)
    common, i0, i1 = np.intersect1d(tracks.ids, out.ids, return_indices=True)
    err = np.linalg.norm(out.uv[i1] - truth[i0], axis=1)
    assert len(common) >= 0.9 * np.count_nonzero(visible)
    assert np.mean(err < 0.5) >= 0.9


def _outliers(rng, n, fraction=0.2):
    flags = np.zeros(n, dtype=bool)
    flags[rng.permutation(n)[: int(round(fraction * n))]] = True
    angle, size_px = rng.uniform(0, 2 * np.pi, n), rng.uniform(5.0, 40.0, n)
    offset = (size_px / FOCAL_PX)[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    return flags, flags[:, None] * offset


def _off_their_lines(xy_p, xy_c, R_cp, p_cp, threshold):
    """Whether each match lies over two thresholds off its true epipolar line (the outliers an
    epipolar test can see)."""
    xy_r = predict_normalized(xy_p, R_cp)[0]
    return epipolar_distance(p_cp[None], homogeneous(xy_r), homogeneous(xy_c))[0] > 2 * threshold


def _recall_precision(flagged, truth):
    hits = np.count_nonzero(flagged & truth)
    return hits / np.count_nonzero(truth), hits / max(np.count_nonzero(flagged), 1)


def test_two_point_ransac_flags_injected_outliers_in_real_tracks(frames, first):
    state, tracks0 = first
    _, tracks1 = track_frame(CONFIG, CAM, state, frames[1])
    _, i0, i1 = np.intersect1d(tracks0.ids, tracks1.ids, return_indices=True)
    xy_p, xy_c = tracks0.xy_n[i0], tracks1.xy_n[i1]
    threshold = CONFIG.ransac_threshold_px / FOCAL_PX
    rng = np.random.default_rng(0)
    for trial in range(5):
        truth, offset = _outliers(rng, len(xy_p))
        flagged = ~two_point_ransac(xy_p, xy_c + offset, np.eye(3), threshold, 64, seed=trial)
        recall, precision = _recall_precision(flagged, truth)
        print(f"real static tracks, 20% outliers: recall {recall:.3f} precision {precision:.3f}")
        assert recall >= 0.95 and precision >= 0.95


def test_two_point_ransac_with_translation(first):
    """Real feature bearings moved by a known rotation and translation (points 2-6 m away);
    outliers displaced along their epipolar line cannot be seen by any epipolar test, so the
    recall counts those more than two thresholds off it."""
    xy_p = first[1].xy_n
    n = len(xy_p)
    rng = np.random.default_rng(1)
    R_cp, p_cp = cv2.Rodrigues(np.array([0.01, 0.03, -0.02]))[0], np.array([0.15, 0.03, 0.08])
    threshold = CONFIG.ransac_threshold_px / FOCAL_PX
    for trial in range(5):
        xy_c, _ = predict_normalized(xy_p, R_cp, p_cp, rng.uniform(2.0, 6.0, n))
        truth, offset = _outliers(rng, n)
        xy_c = xy_c + rng.normal(0.0, 0.3 / FOCAL_PX, (n, 2)) + offset
        flagged = ~two_point_ransac(xy_p, xy_c, R_cp, threshold, 64, seed=trial)
        off_line = _off_their_lines(xy_p, xy_c, R_cp, p_cp, threshold)
        recall_off_line = _recall_precision(flagged, truth & off_line)[0]
        recall, precision = _recall_precision(flagged, truth)
        print(f"translation, 20% outliers: recall {recall:.3f} ({recall_off_line:.3f} of those "
              f"off their line), precision {precision:.3f}")
        assert recall_off_line >= 0.95 and precision >= 0.95


def test_two_point_ransac_keeps_near_points_of_a_slow_translation(first):
    """Real feature bearings, most on far walls (20-30 m) and a third on a near one (0.8-1.2 m),
    seen from a camera that translates 2 cm with a gyro error of 0.2 px: the median point
    moves less than the threshold, the near ones several thresholds more. They lie on their
    epipolar lines and are kept; outliers off their lines are flagged (a near point's outlier
    along its line cannot be seen)."""
    xy_p = first[1].xy_n
    n = len(xy_p)
    rng = np.random.default_rng(2)
    R_cp, p_cp = cv2.Rodrigues(np.array([0.004, -0.006, 0.002]))[0], np.array([0.02, 0.005, 0.01])
    R_gyro = cv2.Rodrigues(np.array([0.0, 0.2 / FOCAL_PX, 0.0]))[0] @ R_cp
    threshold = CONFIG.ransac_threshold_px / FOCAL_PX
    for trial in range(5):
        near = rng.random(n) < 1 / 3
        depth = np.where(near, rng.uniform(0.8, 1.2, n), rng.uniform(20.0, 30.0, n))
        xy_c, _ = predict_normalized(xy_p, R_cp, p_cp, depth)
        truth, offset = _outliers(rng, n, fraction=0.1)
        xy_c = xy_c + rng.normal(0.0, 0.3 / FOCAL_PX, (n, 2)) + offset
        moved = np.linalg.norm(xy_c - predict_normalized(xy_p, R_gyro)[0], axis=1)
        assert np.median(moved) < threshold  # the case: the median barely moves
        assert np.median(moved[near & ~truth]) > 3 * threshold  # but the near points do
        kept = two_point_ransac(xy_p, xy_c, R_gyro, threshold, 64, seed=trial)
        off_line = _off_their_lines(xy_p, xy_c, R_cp, p_cp, threshold)
        near_kept = np.mean(kept[near & ~truth])
        recall, precision = _recall_precision(~kept, truth & off_line)[0], _recall_precision(
            ~kept, truth)[1]
        print(f"slow translation, near points kept {near_kept:.3f}, outliers off their line "
              f"flagged {recall:.3f}, precision {precision:.3f}")
        assert near_kept >= 0.95 and recall >= 0.95 and precision >= 0.95


def test_gyro_rotation_integrates_a_constant_rate_and_removes_the_bias():
    t_s = np.arange(0.0, 0.1001, 0.005)
    w_b, bias_b = np.array([0.3, -0.5, 1.2]), np.array([0.01, 0.02, -0.03])
    gyro_b = np.tile(w_b + bias_b, (len(t_s), 1))
    R_b0b1 = gyro_rotation_b(t_s, gyro_b, 0.0123, 0.0623, bias_b)
    np.testing.assert_allclose(R_b0b1, cv2.Rodrigues(w_b * 0.05)[0], atol=1e-12)
    R_bc = CAMERA_CONFIG.R_bc
    R_cp = camera_rotation(R_b0b1, R_bc)
    v_c0 = np.array([0.3, -0.1, 1.0])  # a direction in the previous camera frame
    np.testing.assert_allclose(R_cp @ v_c0, R_bc.T @ R_b0b1.T @ R_bc @ v_c0, atol=1e-15)


def test_prediction_uses_depth_and_translation_when_given():
    xy_p = np.array([[0.1, -0.2], [0.3, 0.4], [0.0, 0.0]])
    depth_p = np.array([2.0, np.nan, 4.0])
    R_cp, p_cp = cv2.Rodrigues(np.array([0.0, 0.1, 0.0]))[0], np.array([0.2, 0.0, -0.1])
    xy_c, in_front = predict_normalized(xy_p, R_cp, p_cp, depth_p)
    X_c = R_cp @ np.array([0.2, -0.4, 2.0]) + p_cp
    np.testing.assert_allclose(xy_c[0], X_c[:2] / X_c[2], atol=1e-15)
    f_c = R_cp @ np.array([0.3, 0.4, 1.0])  # unknown depth: rotation only
    np.testing.assert_allclose(xy_c[1], f_c[:2] / f_c[2], atol=1e-15)
    assert in_front.all()


def test_camera_translation_is_the_previous_camera_origin_in_the_current_camera():
    """Against the two camera poses themselves: ``R_nc1^T (p_nc0 - p_nc1)``, the body at
    ``p_n + v dt`` and the camera at ``p_bc`` (lever arm) in it."""
    rng = np.random.default_rng(3)
    q = np.asarray(quat_normalize(rng.normal(size=4)))
    R_nb0 = quat_to_rot(q, np)  # on the host, as the online frontend takes it
    np.testing.assert_allclose(R_nb0, np.asarray(quat_to_rot(q)), atol=1e-15)
    R_b0b1 = cv2.Rodrigues(np.array([0.2, -0.1, 0.3]))[0]
    v_n, dt, p_n0 = np.array([1.5, -0.4, 0.2]), 0.05, np.array([3.0, 1.0, 1.2])
    R_bc, p_bc = CAMERA_CONFIG.R_bc, CAMERA_CONFIG.p_bc
    R_nb1, p_n1 = R_nb0 @ R_b0b1, p_n0 + v_n * dt
    p_nc0, p_nc1 = p_n0 + R_nb0 @ p_bc, p_n1 + R_nb1 @ p_bc
    expected = (R_nb1 @ R_bc).T @ (p_nc0 - p_nc1)
    np.testing.assert_allclose(camera_translation(R_nb0, R_b0b1, v_n, dt, p_bc, R_bc),
                               expected, atol=1e-15)


def test_depths_are_triangulated_from_a_tracks_first_ray_and_its_baseline():
    """Points seen from two cameras: the depth in the current one exactly; NaN without
    parallax (no baseline, or the origin unknown) and for a point behind."""
    rng = np.random.default_rng(4)
    R_cp, p_cp = cv2.Rodrigues(np.array([0.05, -0.1, 0.02]))[0], np.array([0.3, -0.1, 0.05])
    X_p = np.column_stack([rng.uniform(-1, 1, (6, 2)), rng.uniform(1.0, 8.0, 6)])
    X_c = X_p @ R_cp.T + p_cp
    ray_c = (X_p / X_p[:, 2:]) @ R_cp.T  # the first ray, rotated into the current camera
    base_c = np.tile(p_cp, (6, 1))
    xy_c = X_c[:, :2] / X_c[:, 2:]
    depth = triangulated_depths(ray_c, base_c, xy_c, np.radians(0.5))
    np.testing.assert_allclose(depth, X_c[:, 2], rtol=1e-12)
    none = triangulated_depths(ray_c, np.zeros((6, 3)), xy_c, np.radians(0.5))
    unknown = triangulated_depths(ray_c, np.full((6, 3), np.nan), xy_c, np.radians(0.5))
    behind = triangulated_depths(ray_c, -base_c, xy_c, 0.0)  # the baseline reversed
    assert np.isnan(none).all() and np.isnan(unknown).all() and np.isnan(behind).all()


def test_blank_frames_lose_tracks_and_ids_stay_unique(frames):
    config = TrackerConfig(use_clahe=True)
    blank = np.zeros_like(frames[0])
    state, tracks = initial_state(config, CAM, blank)
    assert len(tracks.ids) == 0
    seen = []
    for image in (frames[0], blank, frames[1]):
        state, tracks = track_frame(config, CAM, state, image)
        seen.append(tracks.ids)
    assert [len(ids) for ids in seen] == [config.max_features, 0, config.max_features]
    assert seen[2].min() == config.max_features  # new ids, never reused


def test_tracks_are_the_same_on_one_opencv_thread(frames, first):
    """`run` tracks with OpenCV on one thread (the filter holds the other core): the tracks are
    the ones the default thread count gives, and the setting is restored after."""
    threads = cv2.getNumThreads()
    R_cp = cv2.Rodrigues(np.array([0.0, 0.02, 0.0]))[0]
    default = track_frame(CONFIG, CAM, first[0], frames[1], R_cp)[1]
    with opencv_threads(1):
        assert cv2.getNumThreads() == 1
        single = track_frame(CONFIG, CAM, first[0], frames[1], R_cp)[1]
    assert cv2.getNumThreads() == threads
    assert len(default.ids) >= 150
    np.testing.assert_array_equal(single.ids, default.ids)
    np.testing.assert_array_equal(single.uv, default.uv)


def test_corners_found_ahead_are_the_best_fast_finds_under_the_detection_mask(frames, first):
    """`prepare_image` runs FAST over the whole image before the tracks are known (online, on
    the reader thread) and keeps the best corner of each cell inside the border; in the
    detection's free cells those are exactly the best of each cell (the first of equal ones)
    of the corners FAST itself returns when given the mask of their pixels inside the border,
    in the same order, and the tracks are the ones a raw image gives."""
    state, d, border, (h, w) = first[0], CONFIG.min_distance_px, CONFIG.border_px, frames[1].shape
    cells = features.free_cells((h, w), state.uv, d, lambda uv: uv[:, 0] > 500)  # a blocked band
    prepared = prepare_image(CONFIG, frames[1])
    keep = cells.ravel()[prepared.corners_cell]
    mask = np.repeat(np.repeat(cells, d, axis=0), d, axis=1)[:h, :w].astype(np.uint8) * 255
    mask[:border], mask[h - border:], mask[:, :border], mask[:, w - border:] = 0, 0, 0, 0
    detector = cv2.FastFeatureDetector_create(threshold=CONFIG.fast_threshold,
                                              nonmaxSuppression=True)
    best = {}  # cell -> (response, uv) of its best corner, the first of equal ones
    for k in detector.detect(frames[1], mask):
        cell = (int(k.pt[1]) // d, int(k.pt[0]) // d)
        if cell not in best or k.response > best[cell][0]:
            best[cell] = (k.response, k.pt)
    reference = sorted(best.values(), key=lambda b: (b[1][1], b[1][0]))  # scan order
    assert 100 < len(reference) < 0.8 * len(prepared.corners_uv)
    np.testing.assert_array_equal(prepared.corners_uv[keep], [b[1] for b in reference])
    np.testing.assert_array_equal(prepared.corners_response[keep], [b[0] for b in reference])
    R_cp = cv2.Rodrigues(np.array([0.0, 0.02, 0.0]))[0]
    raw = track_frame(CONFIG, CAM, state, frames[1], R_cp)[1]
    ahead = track_frame(CONFIG, CAM, state, prepared, R_cp)[1]
    for a, b in zip(raw, ahead):
        np.testing.assert_array_equal(a, b)


def test_best_of_each_cell_keeps_the_first_of_equal_scores():
    """One item per cell, the highest score (the first of equal ones), in index order."""
    cells = np.array([3, 1, 3, 1, 2, 3])
    score = np.array([5.0, 7.0, 9.0, 7.0, 0.0, 9.0])
    assert features.best_of_each_cell(cells, score).tolist() == [1, 2, 4]
