"""Exact views of a real image under known motions: a pure rotation through the lens model, to
measure rotation-aided tracking (S3.3), and an affine map with a change of contrast and
brightness, to measure the alignment of deforming patches."""

import cv2
import numpy as np

from msckf_jax.core.camera import Camera
from msckf_jax.frontend.lens import project_points_normalized, undistort_points


def rotated_view(cam: Camera, image: np.ndarray, R_cp: np.ndarray, window_px: int):
    """The image that camera ``cam``, rotated by ``R_cp`` (previous -> current), would see:
    exact for a pure rotation, through the lens model; and the mask of pixels whose
    ``window_px`` KLT window lies inside the original image."""
    w, h = cam.resolution
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    uv_c = np.stack([u.ravel(), v.ravel()], -1)
    f_p = np.column_stack([undistort_points(cam, uv_c), np.ones(len(uv_c))]) @ R_cp  # R_pc f_c
    maps = project_points_normalized(cam, f_p[:, :2] / f_p[:, 2:]).reshape(h, w, 2)
    maps = maps.astype(np.float32)
    view = cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    seen = cv2.remap(np.full((h, w), 255, np.uint8), maps[..., 0], maps[..., 1],
                     cv2.INTER_NEAREST, borderValue=0)
    window = np.ones((window_px, window_px), np.uint8)
    return view, cv2.erode(seen, window, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0


def in_view(uv: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """Which pixels ``uv`` (N, 2) fall on True pixels of the mask ``seen`` (H, W)."""
    h, w = seen.shape
    ij = np.round(uv).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < w) & (ij[:, 1] < h)
    ok = inside.copy()
    ok[inside] = seen[ij[inside, 1], ij[inside, 0]]
    return ok


def affine_view(image: np.ndarray, linear: np.ndarray, gain: float = 1.0, offset: float = 0.0):
    """``image`` (uint8) mapped by ``x -> linear (x - c) + c`` about its centre ``c`` (bicubic),
    times ``gain`` plus ``offset`` grey levels, and the 2x3 map of its pixels into the view."""
    h, w = image.shape
    centre = np.array([w / 2, h / 2])
    M = np.column_stack([linear, centre - linear @ centre])
    view = cv2.warpAffine(image.astype(np.float32), M, (w, h), flags=cv2.INTER_CUBIC)
    return np.clip(gain * view + offset, 0, 255).round().astype(np.uint8), M
