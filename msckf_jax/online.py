"""Frontend and backend in step: each image is tracked with the filter's predicted motion."""

import time

import jax
import jax.numpy as jnp
import numpy as np

from msckf_jax.augment import camera_pose
from msckf_jax.config import Config
from msckf_jax.datasets.sequence import Sequence
from msckf_jax.datasets.tracks import InputError
from msckf_jax.frontend.camera import camera_from_config
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame
from msckf_jax.geometry import quat_to_rot
from msckf_jax.state import FilterState


@jax.jit
def camera_rotation_since_last_clone(state: FilterState, R_bc, p_bc):
    """``R_cp``: rotation from the latest clone's camera (p) to the camera at the filter's
    current, propagated pose (c), bias-corrected by the filter; and whether a clone exists."""
    clones = state.clones
    last = jnp.argmax(jnp.where(clones.valid, clones.frame, -1))
    q_nc, _ = camera_pose(state.nav.q_nb, state.nav.p_n, R_bc, p_bc)
    return quat_to_rot(q_nc).T @ quat_to_rot(clones.q_nc[last]), jnp.any(clones.valid)


class OnlineFrontend:
    """``observe(k, state)`` for `msckf_jax.pipeline.run_frames` over a `Sequence`'s images."""

    def __init__(self, sequence: Sequence, config: Config, tracker: TrackerConfig | None = None):
        self.frames = iter(sequence.frames())
        self.tracker = tracker or TrackerConfig(max_features=config.filter.max_features)
        self.cam = camera_from_config(config.camera)
        self.resolution = tuple(config.camera.resolution)
        self.R_bc, self.p_bc = config.camera.R_bc, config.camera.p_bc
        self.frame_t = sequence.frame_times()
        self.track_state = None
        self.seconds = {"read": 0.0, "frontend": 0.0}
        self.featureless_frames = 0

    def _image(self, k: int) -> np.ndarray:
        start = time.perf_counter()
        for frame in self.frames:
            if frame.t >= self.frame_t[k] - 1e-9:
                break
        else:
            raise InputError(f"image stream ended before frame {k}")
        w, h = self.resolution
        if frame.image.shape != (h, w):
            raise InputError(f"{frame.source}: image is {frame.image.shape[1]}x"
                             f"{frame.image.shape[0]}, the camera config says {w}x{h}")
        self.seconds["read"] += time.perf_counter() - start
        return frame.image

    def __call__(self, k: int, state: FilterState):
        image = self._image(k)
        start = time.perf_counter()
        if self.track_state is None:
            self.track_state, tracks = initial_state(self.tracker, self.cam, image)
        else:
            R_cp, has_clone = jax.device_get(
                camera_rotation_since_last_clone(state, self.R_bc, self.p_bc))
            R_cp = R_cp if has_clone else None
            self.track_state, tracks = track_frame(self.tracker, self.cam, self.track_state,
                                                   image, R_cp)
        self.seconds["frontend"] += time.perf_counter() - start
        self.featureless_frames += int(len(tracks.ids) < 10)
        return tracks.ids, tracks.xy_n
