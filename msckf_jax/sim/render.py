"""Photometric rendering: a textured box room seen by the distorted camera, as EuRoC ASL folders.

The scene is the inside of an axis-aligned room (four walls, floor, ceiling) whose faces carry
non-repeating textures of random grey rectangles at several scales (rich in corners), stored
in one atlas of square texels. A frame is rendered by casting, for every pixel centre, the
undistorted ray of the config's camera model (`msckf_jax.core.camera`) from the camera
pose, intersecting the room and sampling the atlas bilinearly; then an exposure gain and
Gaussian sensor noise are applied and the result quantized to 8 bits.
"""

from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from msckf_jax.config import CameraConfig
from msckf_jax.core.camera import camera_from_config
from msckf_jax.frontend.lens import undistort_points
from msckf_jax.sim.features import camera_poses
from msckf_jax.sim.imu import ImuData
from msckf_jax.sim.sequence import truth_at
from msckf_jax.sim.trajectory import Trajectory, evaluate
from msckf_jax.sim.writers import write_groundtruth_csv

_FACE_AXES = ((1, 2), (0, 2), (0, 1))  # texture (column, row) axes of faces normal to x, y, z


class Scene(NamedTuple):
    """Textured box room in the navigation frame n."""

    lo_n: np.ndarray  # (3,) m, room corner with the smallest coordinates
    hi_n: np.ndarray  # (3,) m, opposite corner
    texel_m: float  # m, side of a texel
    atlas: np.ndarray  # (H, W) float32 in [0, 1], the six face textures
    face_row: np.ndarray  # (6,) int, first atlas row of each face (faces start at column 0)
    # Texel (column j, row face_row + i) of a face has its centre at ((j - 0.5), (i - 0.5))
    # texels from the face's corner nearest lo_n, along its _FACE_AXES (one texel of margin).


def _texture(rng, shape, texel_m) -> np.ndarray:
    """Grey texture (rows, cols) float32 of random rectangles from 0.6 m down to 7 cm."""
    tex = np.full(shape, 0.5, dtype=np.float32)
    area_m2 = shape[0] * shape[1] * texel_m**2
    for size_m, coverage in ((0.6, 1.5), (0.3, 0.8), (0.15, 0.4), (0.07, 0.15)):
        n = int(coverage * area_m2 / size_m**2)
        wh = (rng.uniform(0.4, 1.0, (n, 2)) * size_m / texel_m).astype(int) + 1
        xy = (rng.random((n, 2)) * [shape[1], shape[0]]).astype(int)
        grey = rng.uniform(0.05, 0.95, n)
        for (x, y), (w, h), g in zip(xy.tolist(), wh.tolist(), grey.tolist()):
            cv2.rectangle(tex, (x, y), (x + w, y + h), g, thickness=-1)
    return cv2.GaussianBlur(tex, (0, 0), 0.6)


def make_scene(rng, lo_n, hi_n, texel_m=0.01) -> Scene:
    """A room from ``lo_n`` to ``hi_n`` (m) with random textures (one texel = ``texel_m`` m)."""
    rng = np.random.default_rng(rng)
    lo_n, hi_n = np.asarray(lo_n, dtype=np.float64), np.asarray(hi_n, dtype=np.float64)
    size = hi_n - lo_n
    textures = []
    for face in range(6):
        col_axis, row_axis = _FACE_AXES[face // 2]
        rows, cols = (int(np.ceil(size[axis] / texel_m)) + 2 for axis in (row_axis, col_axis))
        textures.append(_texture(rng, (rows, cols), texel_m))
    width = max(t.shape[1] for t in textures)
    rows = np.cumsum([0] + [t.shape[0] for t in textures])
    atlas = np.zeros((rows[-1], width), dtype=np.float32)
    for tex, r in zip(textures, rows[:-1]):
        atlas[r:r + tex.shape[0], :tex.shape[1]] = tex
    return Scene(lo_n, hi_n, float(texel_m), atlas, rows[:-1])


def pixel_rays(camera: CameraConfig) -> np.ndarray:
    """Undistorted normalized rays ``[x, y, 1]`` (H, W, 3) float32 of every pixel centre."""
    width, height = camera.resolution
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    uv = np.stack([u.ravel(), v.ravel()], axis=-1)
    xy = undistort_points(camera_from_config(camera), uv)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=-1).reshape(height, width, 3)
    return rays.astype(np.float32)


def ray_hits(scene: Scene, R_nc, p_nc, rays_c) -> tuple[np.ndarray, np.ndarray]:
    """Point (H, W, 3) m in n where each ray meets the room from inside, and its face (H, W):
    ``2 axis + (hit on the high side)``, axis 0, 1, 2 for the faces normal to x, y, z."""
    dtype = rays_c.dtype
    d_n = rays_c @ R_nc.T.astype(dtype)
    p_nc = np.asarray(p_nc, dtype=dtype)
    with np.errstate(divide="ignore"):  # a zero direction component gives t = inf
        t = [np.abs(np.where(d_n[..., i] > 0, scene.hi_n[i] - p_nc[i], scene.lo_n[i] - p_nc[i])
                    .astype(dtype) / d_n[..., i]) for i in range(3)]
    axis = np.where((t[0] <= t[1]) & (t[0] <= t[2]), 0, np.where(t[1] <= t[2], 1, 2))
    t_hit = np.minimum(np.minimum(t[0], t[1]), t[2])
    hit_n = p_nc + t_hit[..., None] * d_n
    high = np.choose(axis, [d_n[..., 0] > 0, d_n[..., 1] > 0, d_n[..., 2] > 0])
    return hit_n, 2 * axis + high


def render_frame(scene: Scene, R_nc, p_nc, rays_c, rng=None, gain=1.0, noise_std=0.01):
    """uint8 image of the scene from a camera at ``R_nc``, ``p_nc`` (m), with exposure ``gain``
    and Gaussian noise of ``noise_std`` (fraction of full scale); ``rng`` seeds the noise."""
    hit_n, face = ray_hits(scene, R_nc, p_nc, rays_c)
    axis = face // 2
    rel = (hit_n - scene.lo_n.astype(hit_n.dtype)) / np.float32(scene.texel_m)
    col = np.where(axis == 0, rel[..., 1], rel[..., 0]) + np.float32(0.5)
    row = np.where(axis == 2, rel[..., 1], rel[..., 2]) + scene.face_row[face] + 0.5
    image = cv2.remap(scene.atlas, col.astype(np.float32), row.astype(np.float32),
                      cv2.INTER_LINEAR)
    noise = np.random.default_rng(rng).standard_normal(image.shape, dtype=np.float32)
    image = np.float32(255.0 * gain) * image + np.float32(255.0 * noise_std) * noise
    return np.clip(image, 0, 255, out=image).round().astype(np.uint8)


def exposure_gain(t) -> np.ndarray:
    """Slowly varying exposure gain (about 0.8 to 1.2) at times ``t`` (s)."""
    return 1.0 + 0.15 * np.sin(0.3 * np.asarray(t)) + 0.05 * np.sin(1.7 * np.asarray(t) + 1.0)


def write_asl(root, scene: Scene, traj: Trajectory, imu: ImuData, t_frame, camera: CameraConfig,
              epoch_ns=0, rng=None, noise_std=0.01) -> None:
    """Write an EuRoC ASL folder ``root/mav0``: cam0 images and data.csv, imu0/data.csv, and
    state_groundtruth_estimate0/data.csv (true body state at the IMU times)."""
    mav0 = Path(root) / "mav0"
    image_dir = mav0 / "cam0" / "data"
    image_dir.mkdir(parents=True, exist_ok=True)
    (mav0 / "imu0").mkdir(exist_ok=True)
    (mav0 / "state_groundtruth_estimate0").mkdir(exist_ok=True)
    rng = np.random.default_rng(rng)
    rays_c = pixel_rays(camera)
    s = evaluate(traj, t_frame)
    R_nc, p_nc = camera_poses(s.R_nb, s.p_n, camera)
    t_ns = epoch_ns + np.round(np.asarray(t_frame) * 1e9).astype(np.int64)
    for k, gain in enumerate(exposure_gain(t_frame)):
        image = render_frame(scene, R_nc[k], p_nc[k], rays_c, rng, gain, noise_std)
        cv2.imwrite(str(image_dir / f"{t_ns[k]}.png"), image)
    names = "\n".join(f"{t},{t}.png" for t in t_ns.tolist())
    (mav0 / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n" + names + "\n")
    imu_ns = epoch_ns + np.round(imu.t * 1e9).astype(np.int64)
    vals = np.concatenate([imu.gyro_b, imu.accel_b], axis=1).tolist()
    rows = "\n".join(f"{t}," + ",".join(map(str, v)) for t, v in zip(imu_ns.tolist(), vals))
    header = ("#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
              "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]")
    (mav0 / "imu0" / "data.csv").write_text(header + "\n" + rows + "\n")
    write_groundtruth_csv(mav0 / "state_groundtruth_estimate0" / "data.csv",
                          truth_at(traj, imu, imu.t), epoch_ns)
