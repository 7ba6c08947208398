"""Feature-level camera simulation: landmark maps, projection, visibility, tracks, outliers.

Observations are undistorted normalized coordinates ``z = [X/Z, Y/Z]`` of the landmark in the
camera frame (eq 20): lens distortion is not simulated at this level, since the frontend removes
it. Pixel noise (px) is converted with ``fu``, ``fv``. Visibility uses the pinhole image of the
config's intrinsics and resolution. A track follows one landmark over consecutive frames until
it leaves the view or reaches its drawn length; new tracks (new ids) then take free landmarks in
view, up to a target count per frame. An outlier replaces an observation by a uniformly random
point of the image.
"""

from typing import NamedTuple

import numpy as np

from msckf_jax.config import CameraConfig
from msckf_jax.sim.trajectory import Trajectory, evaluate


class FeatureTracks(NamedTuple):
    """Feature observations of a sequence, flat over observations (ordered by frame)."""

    t: np.ndarray  # (F,) s, frame times
    obs_frame: np.ndarray  # (O,) int, frame index of each observation
    obs_id: np.ndarray  # (O,) int, track id
    obs_xy: np.ndarray  # (O, 2) measured undistorted normalized coordinates
    obs_outlier: np.ndarray  # (O,) bool, observation replaced by a random point
    track_landmark: np.ndarray  # (T,) int, landmark index of each track id
    landmarks_p_n: np.ndarray  # (L, 3) m, landmark positions in n


def room_landmarks(rng, n, size_m=(10.0, 10.0, 4.0), center_n=(0.0, 0.0, 1.5)) -> np.ndarray:
    """``n`` landmarks (n, 3) m uniformly on the walls, floor and ceiling of a box room.

    Faces are chosen in proportion to their area; ``center_n`` is the room's center in n.
    """
    rng = np.random.default_rng(rng)
    size = np.asarray(size_m, dtype=np.float64)
    face_axis = np.repeat(np.arange(3), 2)  # the axis normal to each of the six faces
    area = np.prod(size) / size[face_axis]
    face = rng.choice(6, size=n, p=area / area.sum())
    p = (rng.random((n, 3)) - 0.5) * size
    p[np.arange(n), face_axis[face]] = np.where(face % 2 == 0, -0.5, 0.5) * size[face_axis[face]]
    return p + np.asarray(center_n, dtype=np.float64)


def camera_poses(R_nb, p_n, camera: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Camera attitude ``R_nc`` (..., 3, 3) and origin ``p_nc`` (..., 3) m from the body pose."""
    R_nc = R_nb @ camera.R_bc
    p_nc = p_n + np.einsum("...ij,j->...i", R_nb, camera.p_bc)
    return R_nc, p_nc


def project(R_nc, p_nc, landmarks_p_n) -> tuple[np.ndarray, np.ndarray]:
    """Normalized coordinates (L, 2) and depth ``Z`` (L,) m of landmarks (L, 3) in one camera."""
    p_c = (landmarks_p_n - p_nc) @ R_nc
    depth = p_c[:, 2]
    safe = np.where(np.abs(depth) > 1e-12, depth, 1e-12)
    return p_c[:, :2] / safe[:, None], depth


def in_view(xy, depth, camera: CameraConfig, min_depth_m=0.2, margin_px=5.0) -> np.ndarray:
    """Whether each normalized point (L, 2) at ``depth`` (L,) m lies in the image, in front."""
    fu, fv, cu, cv = camera.intrinsics
    width, height = camera.resolution
    u = fu * xy[:, 0] + cu
    v = fv * xy[:, 1] + cv
    inside = (u >= margin_px) & (u <= width - 1 - margin_px)
    inside &= (v >= margin_px) & (v <= height - 1 - margin_px)
    return inside & (depth > min_depth_m)


def random_image_points(rng, n, camera: CameraConfig) -> np.ndarray:
    """``n`` normalized coordinates (n, 2) of pixels drawn uniformly over the image."""
    fu, fv, cu, cv = camera.intrinsics
    uv = rng.random((n, 2)) * np.asarray(camera.resolution, dtype=np.float64)
    return (uv - [cu, cv]) / [fu, fv]


def correlated_along_tracks(w, obs_frame, obs_id, tau_pixel):
    """Unit-variance noise (n, 2) from white ``w`` (n, 2), correlated along each track (the
    observations of one ``obs_id``, in frame order) as ``exp(-frames apart / tau_pixel)``:
    ``e_k = a e_prev + sqrt(1 - a^2) w_k``; ``tau_pixel`` 0: ``w`` itself."""
    if tau_pixel <= 0:
        return w
    e = np.array(w, dtype=np.float64)
    order = np.lexsort((obs_frame, obs_id))
    for prev, k in zip(order[:-1], order[1:]):
        if obs_id[prev] == obs_id[k]:
            a = np.exp(-(obs_frame[k] - obs_frame[prev]) / tau_pixel)
            e[k] = a * e[prev] + np.sqrt(1.0 - a * a) * w[k]
    return e


def simulate_tracks(
    traj: Trajectory,
    t_frame,
    landmarks_p_n,
    camera: CameraConfig,
    rng=None,
    pixel_noise_px=1.0,
    outlier_rate=0.0,
    max_features=40,
    track_length=(5, 30),
    min_depth_m=0.2,
    tau_pixel=0.0,
) -> FeatureTracks:
    """Feature tracks of ``landmarks_p_n`` (L, 3) seen along ``traj`` at frame times ``t_frame``.

    ``max_features``: target number of tracks per frame; ``track_length``: inclusive range
    (frames) from which each track's maximum length is drawn; ``outlier_rate``: probability
    that an observation is replaced by a random image point. ``rng``: Generator or seed.
    ``tau_pixel`` (frames): the pixel noise of a track correlated as ``exp(-frames apart /
    tau_pixel)`` (`correlated_along_tracks`; 0: white).
    """
    rng = np.random.default_rng(rng)
    landmarks_p_n = np.asarray(landmarks_p_n, dtype=np.float64)
    t_frame = np.asarray(t_frame, dtype=np.float64)
    s = evaluate(traj, t_frame)
    R_nc, p_nc = camera_poses(s.R_nb, s.p_n, camera)
    active_lm = np.zeros(0, dtype=np.int64)
    active_id = np.zeros(0, dtype=np.int64)
    active_left = np.zeros(0, dtype=np.int64)
    track_landmark, frames, ids, xys = [], [], [], []
    for k in range(len(t_frame)):
        xy, depth = project(R_nc[k], p_nc[k], landmarks_p_n)
        visible = in_view(xy, depth, camera, min_depth_m)
        free = visible.copy()
        free[active_lm] = False  # a track that ends now is not restarted in the same frame
        keep = visible[active_lm] & (active_left > 0)
        candidates = np.flatnonzero(free)
        n_new = min(max(max_features - int(keep.sum()), 0), len(candidates))
        new_lm = rng.choice(candidates, size=n_new, replace=False)
        active_lm = np.concatenate([active_lm[keep], new_lm])
        active_id = np.concatenate([active_id[keep], len(track_landmark) + np.arange(n_new)])
        active_left = np.concatenate([
            active_left[keep], rng.integers(track_length[0], track_length[1] + 1, size=n_new)
        ]) - 1
        track_landmark.extend(new_lm.tolist())
        frames.append(np.full(len(active_lm), k))
        ids.append(active_id)
        xys.append(xy[active_lm])
    obs_xy = np.concatenate(xys)
    fu, fv, _, _ = camera.intrinsics
    obs_frame, obs_id = np.concatenate(frames), np.concatenate(ids)
    unit = correlated_along_tracks(rng.normal(size=obs_xy.shape), obs_frame, obs_id, tau_pixel)
    obs_xy = obs_xy + unit * pixel_noise_px / np.array([fu, fv])
    outlier = rng.random(len(obs_xy)) < outlier_rate
    obs_xy[outlier] = random_image_points(rng, int(outlier.sum()), camera)
    return FeatureTracks(
        t=t_frame,
        obs_frame=obs_frame,
        obs_id=obs_id,
        obs_xy=obs_xy,
        obs_outlier=outlier,
        track_landmark=np.asarray(track_landmark, dtype=np.int64),
        landmarks_p_n=landmarks_p_n,
    )


def frame_observations(tracks: FeatureTracks) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per frame, the track ids (K,) and normalized coordinates (K, 2) observed."""
    bounds = np.searchsorted(tracks.obs_frame, np.arange(len(tracks.t) + 1))
    return [(tracks.obs_id[a:b], tracks.obs_xy[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]
