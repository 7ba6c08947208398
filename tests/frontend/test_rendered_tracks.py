"""The KLT frontend on rendered images of a real flight, against the scene's truth: each track's
point is where its first observation's ray meets the room, and its later observations are
held against that point's projection."""

from typing import NamedTuple

import numpy as np
import pytest

from msckf_jax.config import default_config_path, load_config
from msckf_jax.core.camera import camera_from_config
from msckf_jax.datasets import DEMO_GT
from msckf_jax.frontend.tracker import TrackerConfig, initial_state, track_frame
from msckf_jax.sim.features import camera_poses, project
from msckf_jax.sim.render import make_scene, pixel_rays, ray_hits, render_frame
from msckf_jax.sim.sequence import room_box
from msckf_jax.sim.slide import sideways_slide, step_survival
from msckf_jax.sim.trajectory import evaluate, trajectory_from_file

CAMERA_CONFIG = load_config(default_config_path()).camera
FOCAL_PX = float(np.mean(CAMERA_CONFIG.intrinsics[:2]))


class Tracked(NamedTuple):
    """A tracker's run over rendered frames."""

    errors: np.ndarray  # (M,) px, each observation's distance from its point's projection
    ages: np.ndarray  # (M,) frames its track had been seen, this one included
    first_step: np.ndarray  # (K,) bool, each new feature still tracked one frame later


def track_rendered(config: TrackerConfig, t_offset_s: float, frames: int) -> Tracked:
    """``frames`` frames (20 Hz) of the shipped V1_01 ground truth's flight from ``t_offset_s``
    (s), rendered in a textured room and tracked with the true rotation as the prediction."""
    traj = trajectory_from_file(DEMO_GT, t_offset_s=t_offset_s, duration_s=0.05 * frames + 1)
    scene = make_scene(0, *room_box(traj))
    s = evaluate(traj, 0.05 * np.arange(frames))
    R_nc, p_nc = camera_poses(s.R_nb, s.p_n, CAMERA_CONFIG)
    rays = pixel_rays(CAMERA_CONFIG)
    cam = camera_from_config(CAMERA_CONFIG)
    points, errors, ages, first_step = {}, [], [], []  # points: track id -> p_n (m)
    state = None
    for k in range(frames):
        image = render_frame(scene, R_nc[k], p_nc[k], rays, rng=k)
        if state is None:
            state, out = initial_state(config, cam, image)
        else:
            new = state.ids[state.ages == 1]
            state, out = track_frame(config, cam, state, image, R_nc[k].T @ R_nc[k - 1])
            first_step.extend(np.isin(new, out.ids))
        born = out.ages == 1  # where their first observations' rays meet the room
        rays_c = np.column_stack([out.xy_n[born], np.ones(np.count_nonzero(born))])
        points.update(zip(out.ids[born], ray_hits(scene, R_nc[k], p_nc[k], rays_c[None])[0][0]))
        xy_true, _ = project(R_nc[k], p_nc[k], np.array([points[i] for i in out.ids]))
        errors.append(FOCAL_PX * np.linalg.norm(out.xy_n - xy_true, axis=1))
        ages.append(out.ages)
    return Tracked(np.concatenate(errors), np.concatenate(ages), np.array(first_step))


@pytest.fixture(scope="module")
def tracked():
    """40 frames (2 s) of V1_01's flight from 8 s into the shipped ground truth (0.3 m/s)."""
    return track_rendered(TrackerConfig(), 8.0, 40)


def test_new_features_survive_their_first_step(tracked):
    """With the two-point RANSAC that judged every match by the median's motion when the median
    moved under the threshold (rejecting the near points of a slowly translating camera), 53 %
    of the new features survived their first step here; now 90 % (the rest lost by KLT or by
    the pruning)."""
    survived = np.mean(tracked.first_step)
    print(f"new features surviving their first step: {survived:.3f} of {len(tracked.first_step)}")
    assert survived > 0.8


def test_tracks_stay_on_their_points(tracked):
    """KLT drifts from frame to frame; with a 21 px window (the earlier default) the
    observations 10 frames old or more were 0.60 px (median) and 2.53 px (95th percentile)
    off their points here, with the 15 px window 0.50 and 2.12 px; with each track then
    aligned against the patch it was born with (`alignment`), 0.056 and 0.30 px (with the
    15 px window, and the 11 px one that KLT now uses)."""
    old = tracked.errors[tracked.ages >= 10]
    median, p95 = np.median(old), np.percentile(old, 95)
    print(f"observations 10+ frames old: {len(old)}, error median {median:.3f} px, "
          f"95th percentile {p95:.3f} px")
    assert len(old) > 3000 and median < 0.1 and p95 < 0.6



def test_translation_and_depths_keep_tracks_under_fast_sideways_motion():
    """A camera sliding 0.2 m per frame past a textured wall 2.5 m ahead (no rotation): with
    the rotation alone the tracks' parallax (about 35 px a frame) is left to KLT, and 0.81 of
    them survived each step; with the translation each track's depth from its own rays (a
    new one's from the others' median) predicts it, and 0.93 survived (the first step is the
    same: no track has a depth yet)."""
    slide = sideways_slide(CAMERA_CONFIG, 8, 0.2)
    rotation, translation = (step_survival(CAMERA_CONFIG, slide, t).survival
                             for t in (False, True))
    print(f"steps 2-7 survival: rotation only {rotation:.3f}, with translation {translation:.3f}")
    assert rotation < 0.86 and translation > 0.9


def test_a_translation_wrong_from_frame_to_frame_costs_few_tracks():
    """A filter gone wrong: 20 cm of random error on every frame's translation of a camera
    sliding 5 cm a frame. The depths, triangulated with the earlier errors, do not predict
    this frame's (0.63 of the tracks survived a step without the retry, 0.98 with the
    rotation alone); the tracks lost are tried again from the rotation's prediction (0.94)."""
    slide = sideways_slide(CAMERA_CONFIG, 10, 0.05)
    rotation = step_survival(CAMERA_CONFIG, slide, False).survival
    wrong = step_survival(CAMERA_CONFIG, slide, True, error_m=0.2).survival
    unguarded = step_survival(CAMERA_CONFIG, slide, True, TrackerConfig(retry_lost_fraction=1.0),
                              error_m=0.2).survival
    print(f"survival: rotation only {rotation:.3f}, wrong translation {wrong:.3f}, "
          f"without the retry {unguarded:.3f}")
    assert unguarded < 0.8 and wrong > 0.9 and rotation > 0.95
