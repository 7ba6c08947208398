"""The affine patch alignment (`alignment`) on a real EuRoC V1_01 frame warped by a known
affine map, brightness and contrast: found where KLT's translation-only window is not, refused
where the patch was replaced, and its texture measure low on a straight edge."""

import dataclasses

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.config import default_config_path, load_config
from msckf_jax.core.camera import camera_from_config
from msckf_jax.datasets import shipped
from msckf_jax.datasets.euroc import iter_images
from msckf_jax.frontend import alignment
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame
from msckf_jax.sim.warp import affine_view

CONFIG = TrackerConfig()
CAM = camera_from_config(load_config(default_config_path()).camera)
SIDE = CONFIG.align_patch_px
# 8 % larger along u, 3 % smaller along v, a 4 degree rotation and a shear: about what a
# wall seen 2 s apart does to a patch on the rendered flights
M_LINEAR = (np.array([[np.cos(0.07), -np.sin(0.07)], [np.sin(0.07), np.cos(0.07)]])
            @ np.array([[1.08, 0.05], [0.0, 0.97]]))


def _warp(image: np.ndarray, fraction: float):
    """``image`` warped about its centre by ``fraction`` of ``M_LINEAR`` (I at 0), its
    contrast raised by 30 % and its brightness lowered by 25 grey levels as much; and the 2x3
    map of its pixels."""
    linear = np.eye(2) + fraction * (M_LINEAR - np.eye(2))
    return affine_view(image, linear, 1 + 0.3 * fraction, -25 * fraction)


@pytest.fixture(scope="module")
def image():
    """The first shipped frame."""
    return next(iter(iter_images(shipped("euroc_v1_01_micro"))))[1]


@pytest.fixture(scope="module")
def image_and_corners(image):
    """The first shipped frame and its corners away from the border."""
    _, tracks = initial_state(CONFIG, CAM, image)
    h, w = image.shape
    inside = np.all((tracks.uv > 3 * SIDE) & (tracks.uv < np.array([w, h]) - 3 * SIDE), axis=1)
    return image, tracks.uv[inside].astype(np.float32)


def test_tracks_follow_a_growing_deformation_that_klt_drifts_on(image):
    """Ten frames over which the warp grows to ``M_LINEAR``, tracked by the tracker with and
    without the alignment (``align_patch_px`` 0): the first frame's corners against their
    true pixels. Measured: median 0.049 / 0.426 px, 90th percentile 0.28 / 2.06 px."""
    errors, warps = {}, None
    for side in (SIDE, 0):
        config = dataclasses.replace(CONFIG, align_patch_px=side)
        state, first = initial_state(config, CAM, image)
        for k in range(1, 11):
            moved, M = _warp(image, k / 10)
            state, tracks = track_frame(config, CAM, state, moved)
        seen, i0, i1 = np.intersect1d(first.ids, tracks.ids, return_indices=True)
        truth = first.uv[i0] @ M[:, :2].T + M[:, 2]
        errors[side] = np.linalg.norm(tracks.uv[i1] - truth, axis=1)
        print(f"patch {side}: {len(seen)} of {len(first.ids)} tracked, error median "
              f"{np.median(errors[side]):.3f} p90 {np.percentile(errors[side], 90):.3f} px")
        if side:
            warps = state.warp[i1][state.templates.texture[i1] > CONFIG.align_min_texture]
    assert len(errors[SIDE]) > 0.8 * len(first.ids)
    assert np.median(errors[SIDE]) < 0.1 and np.percentile(errors[SIDE], 90) < 0.5
    assert np.median(errors[0]) > 4 * np.median(errors[SIDE])
    assert np.percentile(errors[0], 90) > 4 * np.percentile(errors[SIDE], 90)
    assert np.median(np.abs(warps - M_LINEAR).max(axis=(1, 2))) < 0.03  # measured 0.019


def test_alignment_refuses_a_replaced_patch(image_and_corners):
    """An occluder: the left half of the frame replaced by another part of it (flipped upside
    down). The corners there correlate with their templates below the tracker's threshold;
    those on the right, clear of the seam, above it."""
    image, uv = image_and_corners
    w = image.shape[1]
    covered = image.copy()
    covered[:, :w // 2] = np.flipud(image)[:, :w // 2]
    templates = alignment.make_templates(image, uv, SIDE)
    identity = np.broadcast_to(np.eye(2, dtype=np.float32), (len(uv), 2, 2))
    _, _, correlation, _ = alignment.align(covered, templates, uv, identity,
                                           CONFIG.align_iterations)
    hidden = uv[:, 0] < w // 2 - SIDE
    clear = (uv[:, 0] > w // 2 + SIDE) & (templates.texture > CONFIG.align_min_texture)
    print(f"correlation of the replaced patches: max {correlation[hidden].max():.3f}; of the "
          f"others: min {correlation[clear].min():.3f}")
    assert np.count_nonzero(hidden) > 30 and np.count_nonzero(clear) > 30
    assert np.all(correlation[hidden] < CONFIG.align_min_correlation)
    assert np.all(correlation[clear] > 0.99)


def test_texture_is_low_on_a_straight_edge():
    """Along a straight edge the patch slides without changing (the aperture problem): its
    template's texture is under the threshold, so the tracker leaves it to KLT; a corner's is
    far above."""
    edge = np.zeros((60, 60), np.uint8)
    edge[:, 30:] = 200
    corner = edge.copy()
    corner[:30] = 0
    blur = [cv2.GaussianBlur(im, (0, 0), 1.0) for im in (edge, corner)]
    texture = [alignment.make_templates(im, np.array([[29.5, 29.5]]), SIDE).texture[0]
               for im in blur]
    print(f"texture: edge {texture[0]:.2e}, corner {texture[1]:.2e}")
    assert texture[0] < 0.1 * CONFIG.align_min_texture < texture[1]


@pytest.mark.parametrize("edge", [False, True])
def test_gradient_and_hessian_are_the_warps_jacobian_against_autodiff(edge):
    """`alignment._gradient` (``J^T e``) and `alignment._hessian` (``J^T J``), both through
    the patch moments, against ``J`` from `jax.jacfwd` of the warp ``x -> uv + (I + dA) x + d``
    times the image gradient, for random gradients and for a straight edge's (``gv`` zero: the
    near-degenerate case, a singular ``J^T J``)."""
    rng = np.random.default_rng(1)
    n, k = 4, SIDE * SIDE
    grad_u, grad_v, error = rng.normal(size=(3, n, k))
    if edge:
        grad_v[:] = 0.0
    offsets = jnp.asarray(alignment._offsets(SIDE), dtype=jnp.float64)

    def warp(params):  # (6,) -> (K, 2) pixels, params (du, dv, A00, A01, A10, A11)
        A = jnp.eye(2) + params[2:].reshape(2, 2)
        return offsets @ A.T + params[:2]

    dwarp = np.asarray(jax.jacfwd(warp)(jnp.zeros(6)))  # (K, 2, 6)
    J = grad_u[..., None] * dwarp[None, :, 0] + grad_v[..., None] * dwarp[None, :, 1]
    expected = np.einsum("nki,nk->ni", J, error)
    np.testing.assert_allclose(alignment._gradient(grad_u, grad_v, error, SIDE), expected,
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(alignment._hessian(grad_u, grad_v, SIDE),
                               np.einsum("nki,nkj->nij", J, J), rtol=1e-10, atol=1e-9)


def test_closed_form_2x2_inverse_and_singular_values():
    rng = np.random.default_rng(2)
    M = np.eye(2) + 0.3 * rng.normal(size=(50, 2, 2))
    M[0] = np.diag([1.0, 1.0])  # repeated singular values
    np.testing.assert_allclose(alignment._inverse_2x2(M), np.linalg.inv(M), rtol=1e-10)
    np.testing.assert_allclose(alignment.singular_values_2x2(M),
                               np.linalg.svd(M, compute_uv=False), rtol=1e-7, atol=1e-7)
