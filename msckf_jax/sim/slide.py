"""A camera sliding sideways past a textured wall, rendered (`render`): parallax without
rotation, the case a rotation-only KLT prediction leaves to the pyramid and the translation
prediction (`msckf_jax.frontend.prediction`) is for. Used by the frontend's test and by
``msckf-jax bench``."""

from typing import NamedTuple

import numpy as np

from msckf_jax.config import CameraConfig
from msckf_jax.core.camera import camera_from_config
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame
from msckf_jax.sim.render import make_scene, pixel_rays, render_frame

R_NC = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looking along x


class Slide(NamedTuple):
    """Rendered frames of the slide and the camera poses."""

    images: list  # (K,) uint8 (H, W)
    p_nc: np.ndarray  # (K, 3) m, camera origins; the attitude is `R_NC` throughout


class Survival(NamedTuple):
    """A tracker's run over a `Slide`."""

    survival: float  # mean fraction of a frame's tracks in the next, after the first step
    track_ms: float  # median ms per frame of the tracker's ``track`` stage (prediction, KLT)


def sideways_slide(camera: CameraConfig, frames: int, step_m: float,
                   wall_m: float = 2.5) -> Slide:
    """``frames`` images of a camera at 1.5 m height looking along x at a wall ``wall_m`` (m)
    ahead, moving ``step_m`` (m) along y from one frame to the next (from y = 0, in a room
    from -4 to 8 m along y)."""
    scene = make_scene(0, np.array([-3.0, -4.0, 0.0]), np.array([wall_m, 8.0, 3.0]))
    p_nc = np.array([[0.0, step_m * k, 1.5] for k in range(frames)])
    rays = pixel_rays(camera)
    return Slide([render_frame(scene, R_NC, p, rays, rng=k) for k, p in enumerate(p_nc)], p_nc)


def step_survival(camera: CameraConfig, slide: Slide, translation: bool,
                  config: TrackerConfig | None = None, error_m: float = 0.0) -> Survival:
    """Track ``slide`` with the true rotation (identity) and, with ``translation``, the true
    ``p_cp`` plus a random error of ``error_m`` (m, std per axis, drawn anew each frame: a
    velocity gone wrong), the tracker's own depths. The first step is left out of the
    survival: no track has a depth before it."""
    config, cam = config or TrackerConfig(), camera_from_config(camera)
    state, _ = initial_state(config, cam, slide.images[0])
    steps, track_s = [], []
    rng = np.random.default_rng(0)
    for k in range(1, len(slide.images)):
        p_cp = (R_NC.T @ (slide.p_nc[k - 1] - slide.p_nc[k]) + rng.normal(scale=error_m, size=3)
                if translation else None)
        ids, timings = state.ids, {}
        state, out = track_frame(config, cam, state, slide.images[k], np.eye(3), p_cp,
                                 timings=timings)
        steps.append(np.mean(np.isin(ids, out.ids)))
        track_s.append(timings["track"])
    return Survival(float(np.mean(steps[1:])), 1e3 * float(np.median(track_s)))
