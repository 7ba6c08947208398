"""Camera models: round trips over the whole image, agreement with OpenCV, Jacobians."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core import camera as C
from tests.helpers import CAMERAS, all_pixels


@pytest.mark.parametrize("model", CAMERAS)
def test_round_trip_over_every_pixel_under_1e6_px(model):
    cam = CAMERAS[model]
    uv = all_pixels(cam)
    round_trip = jax.jit(lambda c, p: C.project_normalized(c, C.undistort(c, p)))
    err = np.abs(np.asarray(round_trip(cam, jnp.asarray(uv))) - uv).max()
    print(f"{model}: max round-trip error {err:.2e} px over {len(uv)} pixels")
    assert err < 1e-6


@pytest.mark.parametrize("model", CAMERAS)
def test_matches_opencv_projection(model):
    cam = CAMERAS[model]
    rng = np.random.default_rng(0)
    p_c = np.column_stack([rng.uniform(-1.0, 1.0, (500, 2)), rng.uniform(1.0, 3.0, 500)])
    K, dist = C.camera_matrix(cam), np.asarray(cam.distortion)
    zero = np.zeros(3)
    if model == "radtan":
        uv_cv = cv2.projectPoints(p_c, zero, zero, K, dist)[0].reshape(-1, 2)
    else:
        uv_cv = cv2.fisheye.projectPoints(p_c.reshape(-1, 1, 3), zero, zero, K, dist)[0]
    uv = np.asarray(C.project(cam, jnp.asarray(p_c)))
    assert np.abs(uv - uv_cv.reshape(-1, 2)).max() < 1e-8


def _points(cam):
    """Random points in front of the camera, plus near-degenerate ones."""
    rng = np.random.default_rng(1)
    random = np.column_stack([rng.uniform(-0.8, 0.8, (50, 2)), np.ones(50)])
    r = C._EQUI_SERIES_R
    special = np.array([
        [0.0, 0.0, 1.0],  # on the optical axis
        [1e-9, -2e-9, 1.0],  # a nanoradian off axis
        [0.999 * r, 0.0, 1.0],  # either side of the series branch of the equidistant model
        [1.001 * r, 0.0, 1.0],
        [0.0, 0.7 * r, 1.0],
        [0.9, 0.6, 1.0],  # towards the image corner
    ])
    depth = np.concatenate([rng.uniform(0.5, 20.0, 50), [2.0, 1.0, 3.0, 3.0, 0.2, 1.5]])
    return jnp.asarray(np.vstack([random, special]) * depth[:, None])


@pytest.mark.parametrize("model", CAMERAS)
def test_analytic_jacobians_match_jacfwd(model):
    cam = CAMERAS[model]
    p_c = _points(cam)
    xy_n = p_c[:, :2] / p_c[:, 2:]
    uv = C.project(cam, p_c)
    per_point = lambda f: jax.vmap(jax.jacfwd(f))  # noqa: E731
    cases = [
        (C.project_jacobian(cam, p_c), per_point(lambda p: C.project(cam, p))(p_c)),
        (C.distort_jacobian(cam, xy_n), per_point(lambda x: C.distort(cam, x))(xy_n)),
        (C.undistort_jacobian(cam, uv), per_point(lambda u: C.undistort(cam, u))(uv)),
        (C.normalize_jacobian(p_c), per_point(lambda p: p[:2] / p[2])(p_c)),
    ]
    for analytic, autodiff in cases:
        assert np.all(np.isfinite(analytic))
        scale = np.abs(np.asarray(autodiff)).max(axis=(-2, -1), keepdims=True)
        np.testing.assert_allclose(analytic / scale, autodiff / scale, rtol=0, atol=1e-11)


def test_camera_is_a_jittable_pytree():
    cam = CAMERAS["radtan"]
    leaves, treedef = jax.tree_util.tree_flatten(cam)
    assert len(leaves) == 2 and jax.tree_util.tree_unflatten(treedef, leaves) == cam
    p_c = jnp.array([0.1, -0.2, 2.0])
    np.testing.assert_allclose(jax.jit(C.project)(cam, p_c), C.project(cam, p_c), rtol=1e-15)
    assert C.project(cam, p_c).dtype == jnp.float64
