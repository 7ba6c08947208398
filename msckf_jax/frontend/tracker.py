"""The KLT feature tracker (seed section 2, DESIGN.md section 3), host-side numpy and OpenCV.

One frame: S1 image preparation (optional CLAHE) for the pyramidal KLT, which builds its image
pyramids inside ``cv2.calcOpticalFlowPyrLK`` (OpenCV's Python binding does not accept the
pyramids of ``cv2.buildOpticalFlowPyramid``), and FAST over the whole image (`prepare_image`:
it needs no tracks, so it can run ahead of them); S3.3 predicted pixels from the
gyro rotation ``R_cp`` and, where the translation ``p_cp`` is known, each track's depth from
its own observations (`prediction.triangulated_depths`); S3.4 pyramidal KLT from the predictions
with a forward-backward check, then each track aligned against the patch it was born with
(`alignment`: an affine warp, so the frame-to-frame drift does not accumulate); S3.5
two-point RANSAC with ``R_cp``; S5 pruning of crowded grid cells (oldest, then strongest,
tracks kept); S2/S4 FAST on a grid, away from existing tracks.
`track_frame` is a pure function of the previous `TrackerState`; ids are stable integers.
"""

import contextlib
import dataclasses
import time
from typing import NamedTuple

import cv2
import numpy as np

from msckf_jax.core.camera import Camera
from msckf_jax.frontend import alignment, features
from msckf_jax.frontend.alignment import Templates
from msckf_jax.frontend.lens import undistort_points
from msckf_jax.frontend.prediction import homogeneous, predict_pixels, triangulated_depths
from msckf_jax.frontend.ransac import two_point_ransac


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Frontend settings; pixels refer to the full-resolution image."""

    max_features: int = 200  # tracks kept per frame (F_max of the backend hand-off)
    grid_cols: int = 8  # grid for detection and pruning, cells across the width
    grid_rows: int = 5  # cells down the height
    max_per_cell: int = 8  # tracks per grid cell
    fast_threshold: int = 10  # FAST intensity threshold (grey levels)
    min_distance_px: int = 10  # new features at least this far from existing ones
    merge_distance_px: float = 3.0  # of two tracks this close, the younger (weaker) is dropped
    border_px: int = 10  # no new features this close to the image border
    pyramid_levels: int = 3  # KLT pyramid levels above the full image
    window_px: int = 11  # KLT window side (OpenVINS: 15); the alignment refines its pixel
    klt_iterations: int = 30  # KLT iterations per level
    klt_epsilon_px: float = 0.01  # KLT convergence threshold
    fb_threshold_px: float = 0.5  # forward-backward disagreement allowed
    fb_pyramid_levels: int = 0  # pyramid levels of the backward KLT (it starts at the answer)
    align_patch_px: int = 15  # template side of the alignment after KLT (0: KLT alone)
    align_iterations: int = 3  # Gauss-Newton steps of the alignment
    align_min_correlation: float = 0.8  # below it, KLT's pixel kept and the template renewed
    align_max_shift_px: float = 2.0  # largest move from KLT's pixel the alignment may make
    align_converged_px: float = 0.1  # the alignment's last step shorter: converged
    align_max_deformation: float = 0.3  # warp's singular values outside 1 +- it: new template
    align_min_texture: float = 0.005  # templates weaker (`alignment.Templates.texture`): KLT alone
    ransac_threshold_px: float = 2.0  # epipolar distance of an inlier (over the mean focal)
    ransac_iterations: int = 64  # two-point hypotheses per frame
    depth_min_parallax_deg: float = 0.5  # a track's rays this far apart give it a depth
    depth_min_m: float = 0.1  # a nearer depth is not believed (the prediction: rotation only)
    retry_lost_fraction: float = 0.1  # more of the tracks lost with the translation's
    #                                   prediction: those tried again with the rotation's
    use_clahe: bool = False  # contrast-limited histogram equalization before the pyramid
    clahe_clip: float = 2.0  # CLAHE clip limit
    clahe_tiles: int = 8  # CLAHE tiles across each dimension


class TrackerState(NamedTuple):
    """Tracks of the last frame, and its prepared image."""

    image: np.ndarray  # (H, W) uint8, the last image after preparation (S1)
    ids: np.ndarray  # (N,) int64, stable feature ids
    uv: np.ndarray  # (N, 2) float32 px
    xy_n: np.ndarray  # (N, 2) float64 undistorted normalized coordinates
    ages: np.ndarray  # (N,) int64, frames each feature has been seen (1 when new)
    response: np.ndarray  # (N,) float32, FAST response at detection
    next_id: int  # id of the next new feature
    templates: Templates  # (N,) patches the tracks are aligned against (`alignment`)
    warp: np.ndarray  # (N, 2, 2) float32, each template's affine map into the last image
    stale: np.ndarray  # (N,) bool, template to be taken anew at ``uv`` (during a frame only:
    #                    `_detect` makes them with the new features' templates, in one call)
    ray_c: np.ndarray  # (N, 3) float64, the ray [x, y, 1] of each track's first observation
    #                    since its translation chain began, rotated into the last camera frame
    base_c: np.ndarray  # (N, 3) float64 m, that camera's origin in the last camera frame


class PreparedImage(NamedTuple):
    """An image ready to track (S1) with its FAST corners (S2): of each cell of the detection's
    finest grid (``min_distance_px``) the best inside the border."""

    image: np.ndarray  # (H, W) uint8, after preparation
    corners_uv: np.ndarray  # (K, 2) float32 px, integer pixels in scan order
    corners_response: np.ndarray  # (K,) float32
    corners_cell: np.ndarray  # (K,) int64, cell of each on the min_distance_px grid


class FrameTracks(NamedTuple):
    """The tracker's output for one frame."""

    ids: np.ndarray  # (N,) int64
    uv: np.ndarray  # (N, 2) px, distorted image
    xy_n: np.ndarray  # (N, 2) undistorted normalized coordinates
    ages: np.ndarray  # (N,) int64


@contextlib.contextmanager
def opencv_threads(n: int):
    """OpenCV's thread count set to ``n`` inside the block, restored after. One thread when
    the filter runs beside the frontend on a small CPU: split over two, KLT waits for the
    half whose core the filter holds."""
    previous = cv2.getNumThreads()
    cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(previous)


@contextlib.contextmanager
def _stage(timings: dict | None, name: str):
    """Add the wall time (s) of the block to ``timings[name]`` when ``timings`` is a dict."""
    start = time.perf_counter()
    yield
    if timings is not None:
        timings[name] = timings.get(name, 0.0) + time.perf_counter() - start


def prepare_image(config: TrackerConfig, image: np.ndarray,
                  timings: dict | None = None) -> PreparedImage:
    """S1 (CLAHE when configured) and FAST over the whole prepared image: the part of a frame's
    work that needs no tracks (the online frontend runs it on its reader thread, ahead of the
    tracking), keeping of each cell of the detection's finest grid (``min_distance_px``) only
    its best corner inside the border (`features.best_of_each_cell`): the one corner the
    detection can take from a free cell, the one FAST keeps given the mask of its pixels."""
    with _stage(timings, "pyramid"):
        if config.use_clahe:
            tiles = (config.clahe_tiles, config.clahe_tiles)
            image = cv2.createCLAHE(config.clahe_clip, tiles).apply(image)
    with _stage(timings, "detect"):
        uv, response = features.fast_keypoints(image, config.fast_threshold)
        inside = features.inside_border(uv, config.border_px, image.shape)
        uv, response = uv[inside], response[inside]
        d = config.min_distance_px
        cells = features.cell_index(uv, (d, d), -(-image.shape[1] // d))
        best = features.best_of_each_cell(cells, response)
        return PreparedImage(image, uv[best], response[best], cells[best])


def _prepared(config, image, timings) -> PreparedImage:
    return image if isinstance(image, PreparedImage) else prepare_image(config, image, timings)


def klt_forward_backward(config: TrackerConfig, image_from, image_to, uv_from, uv_guess):
    """S3.4: pyramidal LK of ``uv_from`` (N, 2) px from ``image_from`` into ``image_to``,
    starting at ``uv_guess``, then back from the result, starting at ``uv_from`` (so the
    backward pass needs few pyramid levels); returns (N, 2) float32 px and ok (N,): both
    directions converged and the round trip lands within ``fb_threshold_px``."""
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, config.klt_iterations,
                config.klt_epsilon_px)
    window = (config.window_px, config.window_px)

    def lk(image_a, image_b, uv_a, uv_b_guess, levels):
        uv_b, status, _ = cv2.calcOpticalFlowPyrLK(
            image_a, image_b, uv_a.reshape(-1, 1, 2), uv_b_guess.reshape(-1, 1, 2).copy(),
            winSize=window, maxLevel=levels, criteria=criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        return uv_b.reshape(-1, 2), status.reshape(-1).astype(bool)

    uv_from = np.ascontiguousarray(uv_from, dtype=np.float32)
    if len(uv_from) == 0:
        return uv_from, np.zeros(0, dtype=bool)
    uv_guess = np.asarray(uv_guess, dtype=np.float32)
    uv_to, ok = lk(image_from, image_to, uv_from, uv_guess, config.pyramid_levels)
    uv_back, ok_back = lk(image_to, image_from, uv_to, uv_from, config.fb_pyramid_levels)
    fb_error = np.linalg.norm(uv_back - uv_from, axis=1)
    return uv_to, ok & ok_back & (fb_error < config.fb_threshold_px)


def _inside(uv: np.ndarray, resolution: tuple[int, int]) -> np.ndarray:
    w, h = resolution
    return (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] <= h - 1)


_PER_TRACK = ("ids", "uv", "xy_n", "ages", "response", "warp", "stale", "ray_c", "base_c")


def _rows(templates: Templates, rows: np.ndarray) -> Templates:
    """The templates of ``rows`` (a mask or indices)."""
    return Templates(*(a[rows] for a in templates))


def _select(state: TrackerState, keep: np.ndarray, **replace) -> TrackerState:
    """State with the per-track arrays restricted to ``keep``."""
    fields = {name: getattr(state, name)[keep] for name in _PER_TRACK}
    fields["templates"] = _rows(state.templates, keep)
    return state._replace(**{**fields, **replace})


def _grid(config: TrackerConfig, cam: Camera):
    w, h = cam.resolution
    return (w / config.grid_cols, h / config.grid_rows), config.grid_cols


def _track(config, cam, state, image, R_cp, p_cp, timings) -> TrackerState:
    """S3.3-S3.5: tracks of ``state`` moved into the new image, outliers removed; each kept
    track's ray and base carried into the new camera (`_carried`). A velocity wrong by the
    same amount every frame scales the depths with it and predicts the same pixels; one that
    changes from frame to frame does not (a camera sliding 5 cm a frame, 20 cm of random
    error added to each translation: 0.63 of the tracks survived a step, 0.98 with the
    rotation alone), hence the retry from the rotation's prediction (0.94)."""
    with _stage(timings, "track"):
        depth_p = None if p_cp is None else _depths(config, state)
        uv_guess = predict_pixels(cam, state.uv, state.xy_n, R_cp, p_cp, depth_p)
        uv_new, ok = klt_forward_backward(config, state.image, image, state.uv, uv_guess)
        lost = np.flatnonzero(~ok)
        if p_cp is not None and len(lost) > config.retry_lost_fraction * len(ok):
            # so many lost that the velocity may be wrong: those again from the rotation's
            uv_new[lost], ok[lost] = klt_forward_backward(
                config, state.image, image, state.uv[lost],
                predict_pixels(cam, state.uv[lost], state.xy_n[lost], R_cp))
        ok &= _inside(uv_new, cam.resolution)
    with _stage(timings, "align"):
        state, uv_new = _align(config, state, image, uv_new, ok)
        ok &= _inside(uv_new, cam.resolution)
    with _stage(timings, "track"):
        tracked = np.flatnonzero(ok)
        xy_new = undistort_points(cam, uv_new[tracked])
    with _stage(timings, "ransac"):
        focal = float(np.mean(np.asarray(cam.intrinsics)[:2]))
        inliers = two_point_ransac(state.xy_n[tracked], xy_new, R_cp,
                                   config.ransac_threshold_px / focal, config.ransac_iterations)
    kept = tracked[inliers]  # one selection of the tracks (their templates copied once)
    ray_c, base_c = _carried(state.ray_c[kept], state.base_c[kept], xy_new[inliers], R_cp, p_cp)
    return _select(state, kept, uv=uv_new[kept], xy_n=xy_new[inliers],
                   ages=state.ages[kept] + 1, ray_c=ray_c, base_c=base_c)


def _depths(config: TrackerConfig, state: TrackerState) -> np.ndarray:
    """Each track's depth (N,) m in the last camera from its own rays
    (`prediction.triangulated_depths`); a track without the parallax for one yet (a new one)
    takes the median of the others' (NaN, rotation only, when none has one); one nearer
    than ``depth_min_m`` (a velocity gone wrong) counts as none. On rendered 5 Hz flights, new
    features surviving their first step: 0.55 (rotation only) -> 0.59 (own depths) -> 0.75
    (the median as the others' prior)."""
    depth = triangulated_depths(state.ray_c, state.base_c, state.xy_n,
                                np.radians(config.depth_min_parallax_deg))
    known = depth > config.depth_min_m  # NaN: False
    return np.where(known, depth, np.median(depth[known]) if known.any() else np.nan)


def _carried(ray_p, base_p, xy_c, R_cp, p_cp):
    """Rays and bases (N, 3) of the previous camera frame in the current one (``R_cp``,
    ``p_cp``); without a translation, each track's chain begins again at its current
    observation ``xy_c`` (N, 2), with no baseline."""
    if p_cp is None:
        return homogeneous(xy_c), np.zeros((len(xy_c), 3))
    return ray_p @ R_cp.T, base_p @ R_cp.T + np.asarray(p_cp, dtype=np.float64)


def _align(config: TrackerConfig, state: TrackerState, image, uv_klt, ok):
    """The tracks ``ok`` moved from KLT's pixels ``uv_klt`` to their templates' patches in
    ``image`` (`alignment.align`), when the patch correlates with its template, moved at most
    ``align_max_shift_px`` and converged (``align_converged_px``); elsewhere KLT's pixels are
    kept and the templates marked stale (taken anew from ``image`` by `_detect`), as they are
    where the warp has deformed too far. Tracks whose template has too little texture
    (``align_min_texture``, a straight edge, a blank wall) keep KLT's pixels and their
    template. Returns the state with the new warps and stale marks, and the pixels (N, 2)."""
    if not config.align_patch_px:
        return state, uv_klt
    textured = ok & (state.templates.texture > config.align_min_texture)
    idx = np.flatnonzero(textured)
    uv, warp, correlation, step = alignment.align(
        image, _rows(state.templates, idx), uv_klt[idx], state.warp[idx],
        config.align_iterations)
    good = ((correlation > config.align_min_correlation) & (step < config.align_converged_px)
            & (np.linalg.norm(uv - uv_klt[idx], axis=1) < config.align_max_shift_px))
    singular = alignment.singular_values_2x2(warp)
    kept = np.zeros(len(ok), dtype=bool)
    kept[idx] = good & (np.abs(singular - 1.0) < config.align_max_deformation).all(axis=1)
    uv_out, warp_out = uv_klt.copy(), state.warp.copy()
    uv_out[idx[good]], warp_out[idx[good]] = uv[good], warp[good]
    stale = textured & ~kept
    warp_out[stale] = np.eye(2, dtype=np.float32)
    return state._replace(warp=warp_out, stale=stale), uv_out


def _templates(config: TrackerConfig, image, uv) -> Templates:
    """Templates of ``image`` at ``uv`` (N, 2) px; empty ones without alignment."""
    if config.align_patch_px:
        return alignment.make_templates(image, uv, config.align_patch_px)
    n = len(uv)
    flat = np.zeros((n, 0), np.float32)
    return Templates(flat, flat, flat, np.zeros((n, 6, 6), np.float32), np.zeros(n, np.float32))


def _replaced(array: np.ndarray, rows: np.ndarray, values: np.ndarray,
              appended: np.ndarray) -> np.ndarray:
    """``array`` with ``array[rows] = values`` and ``appended`` after it (one new array)."""
    out = np.concatenate([array, appended])
    out[rows] = values
    return out


def _prune(config: TrackerConfig, cam: Camera, state: TrackerState) -> TrackerState:
    """S5: drop tracks within ``merge_distance_px`` of a better one, keep at most
    ``max_per_cell`` per grid cell and ``max_features`` overall; older, then stronger, is better."""
    kept = np.flatnonzero(~features.shadowed(state.uv, config.merge_distance_px, state.ages,
                                             state.response))
    cell_px, cols = _grid(config, cam)
    cells = features.cell_index(state.uv[kept], cell_px, cols)
    kept = kept[features.keep_best_per_cell(cells, config.max_per_cell, state.ages[kept],
                                            state.response[kept])]
    everywhere = np.zeros(len(kept), dtype=np.int64)
    kept = kept[features.keep_best_per_cell(everywhere, config.max_features, state.ages[kept],
                                            state.response[kept])]
    return _select(state, kept)  # one selection (the templates copied once)


def _new_corners(config: TrackerConfig, cam: Camera, state: TrackerState,
                 prepared: PreparedImage) -> tuple[np.ndarray, np.ndarray]:
    """S2/S4: FAST corners (M, 2) px and their responses (M,) away from existing tracks,
    filling each cell up to its limit."""
    room = config.max_features - len(state.ids)
    if room <= 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, np.float32)
    cell_px, cols = _grid(config, cam)
    n_cells = cols * config.grid_rows
    taken = np.bincount(features.cell_index(state.uv, cell_px, cols), minlength=n_cells)
    free = np.maximum(config.max_per_cell - taken, 0)
    d = config.min_distance_px
    shape = prepared.image.shape
    cells = features.free_cells(shape, state.uv, d,
                                lambda uv: free[features.cell_index(uv, cell_px, cols)] == 0)
    keep = cells.ravel()[prepared.corners_cell]
    uv, response = prepared.corners_uv[keep], prepared.corners_response[keep]
    keep = features.keep_best_per_cell(features.cell_index(uv, cell_px, cols), free, response)
    uv, response = uv[keep], response[keep]
    keep = ~features.shadowed(uv, config.min_distance_px, response)
    uv, response = uv[keep], response[keep]
    keep = features.keep_best_per_cell(np.zeros(len(uv), dtype=np.int64), room, response)
    return uv[keep], response[keep]


def _detect(config: TrackerConfig, cam: Camera, state: TrackerState,
            prepared: PreparedImage) -> TrackerState:
    """`_new_corners` added as new tracks, their templates and the stale ones made from the
    prepared image in one call."""
    uv, response = _new_corners(config, cam, state, prepared)
    n_new = len(uv)
    xy_new = undistort_points(cam, uv)
    stale = np.flatnonzero(state.stale)
    made = _templates(config, prepared.image, np.concatenate([state.uv[stale], uv]))
    templates = Templates(*(_replaced(a, stale, b[:len(stale)], b[len(stale):])
                            for a, b in zip(state.templates, made)))
    return state._replace(
        ids=np.concatenate([state.ids, state.next_id + np.arange(n_new)]),
        uv=np.concatenate([state.uv, uv]),
        xy_n=np.concatenate([state.xy_n, xy_new]),
        ages=np.concatenate([state.ages, np.ones(n_new, dtype=np.int64)]),
        response=np.concatenate([state.response, response]),
        next_id=state.next_id + n_new,
        templates=templates,
        warp=np.concatenate([state.warp, np.broadcast_to(np.eye(2, dtype=np.float32),
                                                         (n_new, 2, 2))]),
        stale=np.zeros(len(state.ids) + n_new, dtype=bool),
        ray_c=np.concatenate([state.ray_c, homogeneous(xy_new)]),
        base_c=np.concatenate([state.base_c, np.zeros((n_new, 3))]),
    )


def _output(state: TrackerState) -> FrameTracks:
    return FrameTracks(state.ids, state.uv.astype(np.float64), state.xy_n, state.ages)


def initial_state(config: TrackerConfig, cam: Camera, image: np.ndarray | PreparedImage,
                  timings: dict | None = None) -> tuple[TrackerState, FrameTracks]:
    """Tracker state and output for the first image (uint8 grey, or `prepare_image` of it):
    detection only."""
    prepared = _prepared(config, image, timings)
    empty = TrackerState(prepared.image, np.zeros(0, dtype=np.int64),
                         np.zeros((0, 2), np.float32), np.zeros((0, 2)),
                         np.zeros(0, dtype=np.int64), np.zeros(0, np.float32), 0,
                         _templates(config, prepared.image, np.zeros((0, 2))),
                         np.zeros((0, 2, 2), np.float32), np.zeros(0, dtype=bool),
                         np.zeros((0, 3)), np.zeros((0, 3)))
    with _stage(timings, "detect"):
        state = _detect(config, cam, empty, prepared)
    return state, _output(state)


def track_frame(
    config: TrackerConfig,
    cam: Camera,
    state: TrackerState,
    image: np.ndarray | PreparedImage,
    R_cp: np.ndarray | None = None,
    p_cp: np.ndarray | None = None,
    timings: dict | None = None,
) -> tuple[TrackerState, FrameTracks]:
    """Track the previous frame's features into ``image`` (uint8 grey, or `prepare_image` of
    it) and detect new ones.

    ``R_cp`` (3, 3): previous to current camera rotation, for the prediction and the RANSAC
    (identity when None, which suits a camera that barely rotates); ``p_cp`` (3,) m:
    previous camera origin in the current camera frame (from the filter's velocity,
    `prediction.camera_translation`), with which each track whose rays have parallax is
    predicted with its depth too; None: rotation only, and every track's translation chain
    begins again here. ``timings`` (a dict) accumulates seconds per stage: pyramid, track,
    align, ransac, detect.
    """
    R_cp = np.eye(3) if R_cp is None else np.asarray(R_cp, dtype=np.float64)
    prepared = _prepared(config, image, timings)
    state = _track(config, cam, state, prepared.image, R_cp, p_cp, timings)
    with _stage(timings, "detect"):
        state = _detect(config, cam, _prune(config, cam, state._replace(image=prepared.image)),
                        prepared)
    return state, _output(state)
