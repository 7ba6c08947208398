"""The frontend's OpenCV camera functions against the core's jax camera model."""

import jax.numpy as jnp
import numpy as np
import pytest

from msckf_jax.core import camera as C
from msckf_jax.frontend import lens
from tests.helpers import CAMERAS, all_pixels


@pytest.mark.parametrize("model", CAMERAS)
def test_undistort_and_project_equal_the_jax_model_over_every_pixel(model):
    cam = CAMERAS[model]
    uv = all_pixels(cam)
    xy_n = lens.undistort_points(cam, uv)
    xy_jax = np.asarray(C.undistort(cam, jnp.asarray(uv)))
    assert np.abs(xy_n - xy_jax).max() < 1e-10
    uv_jax = np.asarray(C.project_normalized(cam, jnp.asarray(xy_jax)))
    assert np.abs(lens.project_points_normalized(cam, xy_jax) - uv_jax).max() < 1e-9


def test_empty_input_gives_empty_output():
    cam = CAMERAS["radtan"]
    assert lens.undistort_points(cam, np.zeros((0, 2))).shape == (0, 2)
    assert lens.project_points_normalized(cam, np.zeros((0, 2))).shape == (0, 2)
