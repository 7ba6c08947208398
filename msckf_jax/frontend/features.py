"""Grid bookkeeping for the tracker: FAST detection with per-cell limits (S2, S4) and the
pruning of crowded cells (S5). Pixels are ``(u, v)`` with ``u`` along the image width."""

import cv2
import numpy as np


def cell_index(uv: np.ndarray, cell_px: tuple[float, float], cols: int) -> np.ndarray:
    """Row-major index (N,) of the grid cell of ``cell_px = (width, height)`` holding each pixel."""
    col = np.clip((uv[:, 0] // cell_px[0]).astype(np.int64), 0, cols - 1)
    row = (uv[:, 1] // cell_px[1]).astype(np.int64)
    return row * cols + col


def best_first(cells: np.ndarray, *keys: np.ndarray) -> np.ndarray:
    """Order (N,) of the items by cell, and inside each cell by ``keys`` (first key first),
    largest first; ties in their given order."""
    return np.lexsort(tuple(-k for k in reversed(keys)) + (cells,))


def best_of_each_cell(cells: np.ndarray, score: np.ndarray) -> np.ndarray:
    """Indices (ascending) of the best item of each cell by ``score`` (N,), integer-valued
    in [0, 2^16) as FAST's responses are; of equal ones the first. One stable sort of a
    single key, not `best_first`'s sort of two."""
    order = np.argsort(cells * 65536 - score.astype(np.int64), kind="stable")
    sorted_cells = cells[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = sorted_cells[1:] != sorted_cells[:-1]
    return np.sort(order[first])


def rank_in_cells(cells: np.ndarray, *keys: np.ndarray) -> np.ndarray:
    """Rank (N,) of each item inside its cell by ``keys`` (first key first), largest first."""
    order = best_first(cells, *keys)
    sorted_cells = cells[order]
    first = np.searchsorted(sorted_cells, sorted_cells, side="left")
    rank = np.empty(len(cells), dtype=np.int64)
    rank[order] = np.arange(len(cells)) - first
    return rank


def keep_best_per_cell(cells, limit, *keys) -> np.ndarray:
    """Mask (N,) keeping at most ``limit`` (scalar, or per cell) items of each cell, best first."""
    limit = np.asarray(limit)
    cap = limit[cells] if limit.ndim else limit
    return rank_in_cells(cells, *keys) < cap


def shadowed(uv: np.ndarray, radius_px: float, *keys: np.ndarray) -> np.ndarray:
    """Mask (N,) of points within ``radius_px`` of a better one (by ``keys``, largest first)."""
    rank = rank_in_cells(np.zeros(len(uv), dtype=np.int64), *keys)
    du = uv[:, 0, None] - uv[None, :, 0]
    dv = uv[:, 1, None] - uv[None, :, 1]
    return ((du * du + dv * dv < radius_px**2) & (rank[None, :] < rank[:, None])).any(axis=1)


def fast_keypoints(image: np.ndarray, threshold: int):
    """FAST corners (with non-maximum suppression) over the whole image: (K, 2) px on integer
    pixels, in scan order, and their responses (K,)."""
    detector = cv2.FastFeatureDetector_create(threshold=threshold, nonmaxSuppression=True)
    keypoints = detector.detect(image)
    uv = np.asarray(cv2.KeyPoint_convert(keypoints), dtype=np.float32).reshape(-1, 2)
    response = np.array([k.response for k in keypoints], dtype=np.float32)
    return uv, response


def free_cells(shape_hw, uv_existing, spacing_px: int, blocked_cell) -> np.ndarray:
    """Cells (rows, cols) of ``spacing_px`` over an image of ``shape_hw`` where new features
    may go: neither the cell nor a neighbour holds an existing feature (so new ones are at
    least ``spacing_px`` away), and ``blocked_cell(centers_uv)`` (a function of (M, 2) cell
    centres in px, returning (M,) bool) does not block it."""
    h, w = shape_hw
    rows, cols = -(-h // spacing_px), -(-w // spacing_px)
    taken = np.zeros((rows, cols), dtype=np.uint8)
    ij = np.clip((np.asarray(uv_existing) // spacing_px).astype(np.int64), 0, [cols - 1, rows - 1])
    taken[ij[:, 1], ij[:, 0]] = 1
    near = cv2.dilate(taken, np.ones((3, 3), np.uint8)) > 0
    u_c, v_c = np.meshgrid((np.arange(cols) + 0.5) * spacing_px,
                           (np.arange(rows) + 0.5) * spacing_px)
    blocked = blocked_cell(np.column_stack([u_c.ravel(), v_c.ravel()])).reshape(rows, cols)
    return ~(near | blocked)


def inside_border(uv: np.ndarray, border_px: int, shape_hw) -> np.ndarray:
    """Mask (K,) of the integer pixels ``uv`` (K, 2) at least ``border_px`` inside an image of
    ``shape_hw``."""
    h, w = shape_hw
    u, v = uv[:, 0], uv[:, 1]
    return (u >= border_px) & (u < w - border_px) & (v >= border_px) & (v < h - border_px)
