"""Simulator: trajectories, IMU synthesis, feature tracks and the CSV writers."""


import cv2
import jax
import numpy as np
import pytest

from msckf_jax.core import ins
from msckf_jax.core.camera import camera_from_config
from msckf_jax.core.geometry import quat_to_rot, rot_to_quat, so3_log
from msckf_jax.core.state import nav_state
from msckf_jax.datasets import shipped
from msckf_jax.datasets.euroc import image_index, read_image, read_imu
from msckf_jax.datasets.groundtruth import load_groundtruth
from msckf_jax.datasets.tracks import load_tracks
from msckf_jax.frontend.lens import project_points_normalized
from msckf_jax.pipeline.planning import imu_chunks
from msckf_jax.sim import features, imu, render, sequence, trajectory, writers

GT_PATH = shipped("eqvio_v1_01_30s", "groundtruth_V1_01_easy.csv.gz")


@pytest.fixture(scope="module")
def figure8(config):
    return trajectory.figure_eight(60.0, R_bc=config.camera.R_bc)


@pytest.fixture(scope="module")
def v101():
    return trajectory.trajectory_from_file(GT_PATH)


def _angle_deg(R_a, R_b):
    """Angle (deg) of the rotation between two attitudes (..., 3, 3)."""
    return np.degrees(np.linalg.norm(np.asarray(so3_log(np.swapaxes(R_a, -1, -2) @ R_b)), axis=-1))


def test_basis_matrix_is_the_uniform_cubic_bspline():
    expected = np.array([[1, 4, 1, 0], [-3, 0, 3, 0], [3, -6, 3, 0], [-1, 3, -3, 1]]) / 6.0
    np.testing.assert_allclose(trajectory._basis_matrix(3), expected, atol=1e-15)
    for degree in (3, 4, 5):
        sums = trajectory._basis_matrix(degree).sum(axis=1)  # partition of unity
        np.testing.assert_allclose(sums, np.eye(degree + 1)[0], atol=1e-14)


@pytest.mark.parametrize("name", ["figure8", "v101"])
def test_derivatives_match_finite_differences(name, request):
    traj = request.getfixturevalue(name)
    t = np.linspace(0.5, 25.0, 400)
    h = 1e-5
    s, plus, minus = (trajectory.evaluate(traj, t + d) for d in (0.0, h, -h))
    np.testing.assert_allclose((plus.p_n - minus.p_n) / (2 * h), s.v_n, atol=1e-7)
    np.testing.assert_allclose((plus.v_n - minus.v_n) / (2 * h), s.a_n, atol=1e-6)
    omega_fd = np.asarray(so3_log(np.swapaxes(minus.R_nb, -1, -2) @ plus.R_nb)) / (2 * h)
    np.testing.assert_allclose(omega_fd, s.omega_b, atol=1e-7)
    np.testing.assert_allclose(s.R_nb @ np.swapaxes(s.R_nb, -1, -2), np.broadcast_to(
        np.eye(3), s.R_nb.shape), atol=1e-12)


def test_fit_follows_the_groundtruth(v101):
    gt = load_groundtruth(GT_PATH)
    s = trajectory.evaluate(v101, gt.t - gt.t[0])
    assert v101.epoch_ns == round(gt.t[0] * 1e9)
    assert np.sqrt(np.mean(np.sum((s.p_n - gt.p_n) ** 2, axis=1))) < 2e-3
    assert np.median(_angle_deg(np.asarray(quat_to_rot(gt.q_nb)), s.R_nb)) < 0.1
    assert np.median(np.linalg.norm(s.v_n - gt.v_n, axis=1)) < 0.02


def _integrate(traj, config, rate_hz, duration_s=10.0):
    """Position (m) and attitude (deg) errors of mechanizing noiseless IMU for ``duration_s``."""
    data = imu.synthesize_imu(traj, config.noise, config.imu.gravity, rate_hz, t0=0.0,
                              t1=duration_s, noiseless=True)
    s = trajectory.evaluate(traj, [0.0, duration_s])
    nav = nav_state(0.0, np.asarray(rot_to_quat(s.R_nb[0])), s.v_n[0], s.p_n[0])
    (chunk,) = imu_chunks(data.t, data.gyro_b, data.accel_b, 0.0, duration_s, len(data.t))

    def step(nav, sample):
        return ins.mechanize(nav, sample.dt, sample.gyro_b, sample.accel_b, config.noise,
                             config.imu.gravity), None

    nav, _ = jax.lax.scan(step, nav, chunk)
    dp_m = np.linalg.norm(np.asarray(nav.p_n) - s.p_n[1])
    return dp_m, _angle_deg(np.asarray(quat_to_rot(nav.q_nb)), s.R_nb[1])


@pytest.mark.parametrize("kind", ["figure8", "circle", "hover"])
def test_noiseless_imu_integrates_to_the_trajectory(kind, config):
    traj = trajectory.GENERATED[kind](12.0, R_bc=config.camera.R_bc)
    dp_m, dtheta_deg = _integrate(traj, config, 200.0)
    assert dp_m < 1e-3 and dtheta_deg < 0.01, (dp_m, dtheta_deg)


def test_integration_error_of_real_dynamics_is_second_order(v101, config):
    """Samples are exact: what remains is the mechanization's O(dt^2) truncation error."""
    errors = np.array([_integrate(v101, config, rate) for rate in (200.0, 400.0)])
    assert errors[0, 0] < 1e-3 and errors[0, 1] < 0.01, errors
    assert 3.0 < errors[0, 0] / errors[1, 0] < 5.0, errors


def test_white_noise_levels(config):
    traj = trajectory.hover(100.0)
    noise = config.noise
    data = imu.synthesize_imu(traj, noise, config.imu.gravity, 200.0, rng=3)
    omega_b, f_b = imu.ideal_imu(traj, data.t, config.imu.gravity)
    gyro_std = np.std(data.gyro_b - omega_b - data.bg_b, axis=0)
    accel_std = np.std(data.accel_b - f_b - data.ba_b, axis=0)
    np.testing.assert_allclose(gyro_std, noise.gyro_noise_density * np.sqrt(200.0), rtol=0.1)
    np.testing.assert_allclose(accel_std, noise.accel_noise_density * np.sqrt(200.0), rtol=0.1)


@pytest.mark.parametrize("tau", [0.1, np.inf])
def test_markov_increments_and_stationary_level(tau):
    dt, sigma, n = 0.005, 2e-3, 200_000
    b = imu.markov_process(np.random.default_rng(4), n, dt, sigma, tau, np.zeros(3))
    increments = b[1:] - np.exp(-dt / tau) * b[:-1]
    expected = sigma * np.sqrt(dt if np.isinf(tau) else 0.5 * tau * (1 - np.exp(-2 * dt / tau)))
    np.testing.assert_allclose(np.std(increments, axis=0), expected, rtol=0.1)
    if np.isfinite(tau):
        np.testing.assert_allclose(np.std(b, axis=0), sigma * np.sqrt(tau / 2), rtol=0.1)


@pytest.fixture(scope="module")
def noiseless_run(figure8, config):
    return sequence.simulate(figure8, config, seed=5, noiseless=True)


def test_features_project_exactly_without_noise(noiseless_run, config):
    sim, camera = noiseless_run, config.camera
    truth, tracks = sim.truth, sim.tracks
    k = tracks.obs_frame
    R_nb = np.asarray(quat_to_rot(truth.q_nb))[k]
    p_l_n = tracks.landmarks_p_n[tracks.track_landmark[tracks.obs_id]]
    p_l_b = np.einsum("oji,oj->oi", R_nb, p_l_n - truth.p_n[k])
    p_l_c = (p_l_b - camera.p_bc) @ camera.R_bc
    np.testing.assert_allclose(tracks.obs_xy, p_l_c[:, :2] / p_l_c[:, 2:], rtol=0, atol=1e-12)
    fu, fv, cu, cv = camera.intrinsics
    u, v = fu * tracks.obs_xy[:, 0] + cu, fv * tracks.obs_xy[:, 1] + cv
    assert np.all(p_l_c[:, 2] > 0.2)
    assert np.all((u >= 0) & (u < camera.resolution[0]) & (v >= 0) & (v < camera.resolution[1]))
    assert np.all(np.isin(tracks.t, sim.imu.t))


def test_track_counts_and_lifetimes(noiseless_run):
    tracks = noiseless_run.tracks
    per_frame = np.bincount(tracks.obs_frame, minlength=len(tracks.t))
    assert 20 <= per_frame.min() and per_frame.max() <= 60
    lengths = np.bincount(tracks.obs_id)
    assert lengths.max() <= 30 and 5 <= np.median(lengths) <= 30
    first = np.full(len(lengths), len(tracks.t))
    np.minimum.at(first, tracks.obs_id, tracks.obs_frame)
    last = np.zeros(len(lengths), dtype=int)
    np.maximum.at(last, tracks.obs_id, tracks.obs_frame)
    np.testing.assert_array_equal(last - first + 1, lengths)  # consecutive frames
    frames = features.frame_observations(tracks)
    assert sum(len(ids) for ids, _ in frames) == len(tracks.obs_id)


def test_pixel_noise_and_outliers(figure8, noiseless_run, config):
    noisy = sequence.simulate(figure8, config, seed=5, pixel_noise_px=1.5, outlier_rate=0.05)
    exact = noiseless_run.tracks
    np.testing.assert_array_equal(noisy.tracks.obs_id, exact.obs_id)
    fu, fv, _, _ = config.camera.intrinsics
    err_px = (noisy.tracks.obs_xy - exact.obs_xy) * [fu, fv]
    inlier = ~noisy.tracks.obs_outlier
    np.testing.assert_allclose(np.std(err_px[inlier], axis=0), 1.5, rtol=0.1)
    assert abs(noisy.tracks.obs_outlier.mean() - 0.05) < 0.01
    assert np.median(np.linalg.norm(err_px[~inlier], axis=1)) > 50.0


def test_csv_round_trip(tmp_path, figure8, config):
    sim = sequence.simulate(figure8, config, seed=6, duration_s=5.0, outlier_rate=0.02)
    sim = sim._replace(epoch_ns=1_403_715_273_262_142_976)
    writers.write_tracks_csv(tmp_path / "tracks.csv", sim, config.camera)
    writers.write_groundtruth_csv(tmp_path / "gt.csv", sim.truth, sim.epoch_ns)
    back = load_tracks(tmp_path / "tracks.csv")
    epoch_s = sim.epoch_ns * 1e-9
    np.testing.assert_allclose(back.imu_t - epoch_s, sim.imu.t, atol=1e-6)
    np.testing.assert_array_equal(back.gyro_b, sim.imu.gyro_b)
    np.testing.assert_array_equal(back.accel_b, sim.imu.accel_b)
    np.testing.assert_allclose(back.frame_t - epoch_s, sim.tracks.t, atol=1e-6)
    np.testing.assert_array_equal(back.obs_frame, sim.tracks.obs_frame)
    np.testing.assert_array_equal(back.obs_id, sim.tracks.obs_id)
    np.testing.assert_array_equal(back.obs_xy, sim.tracks.obs_xy)
    assert float(back.meta["camera_fx"]) == config.camera.intrinsics[0]
    assert float(back.meta["T_ci_tx"]) == config.camera.p_bc[0]
    gt = load_groundtruth(tmp_path / "gt.csv")
    np.testing.assert_allclose(gt.t, epoch_s + sim.truth.t, rtol=0, atol=1e-6)
    for field in ("p_n", "q_nb", "v_n", "bg_b", "ba_b"):
        np.testing.assert_allclose(getattr(gt, field), getattr(sim.truth, field), atol=1e-15)


def test_sixty_seconds_generate_every_sample(figure8, config):
    """Sixty seconds at 200 Hz IMU and 20 Hz camera (its speed is a benchmark's, not a test's)."""
    sim = sequence.simulate(figure8, config, seed=7, outlier_rate=0.01)
    assert len(sim.imu.t) == 12001 and len(sim.tracks.t) == 1201


@pytest.fixture(scope="module")
def rays(config):
    return render.pixel_rays(config.camera)


def _facing_wall(p_nc):
    """Camera at ``p_nc`` looking along +x of n (right = -y, down = -z)."""
    return np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), np.asarray(p_nc)


def test_rendered_rays_hit_the_room_where_pixels_project(config, rays):
    scene = render.make_scene(0, [-4.0, -4.0, 0.0], [4.0, 4.0, 3.0])
    R_nc, p_nc = _facing_wall([0.5, 0.3, 1.4])
    q_tilt = np.array([0.98, 0.1, -0.1, 0.15])
    R_nc = R_nc @ np.asarray(quat_to_rot(q_tilt / np.linalg.norm(q_tilt)))
    hit_n, face = render.ray_hits(scene, R_nc, p_nc, rays)
    on_face = np.where(face % 2 == 1, scene.hi_n[face // 2], scene.lo_n[face // 2])
    np.testing.assert_allclose(np.take_along_axis(hit_n, (face // 2)[..., None], -1)[..., 0],
                               on_face, atol=1e-5)
    p_c = (hit_n.reshape(-1, 3) - p_nc) @ R_nc
    uv = project_points_normalized(camera_from_config(config.camera), p_c[:, :2] / p_c[:, 2:])
    width, height = config.camera.resolution
    grid = np.stack(np.meshgrid(np.arange(width), np.arange(height)), -1).reshape(-1, 2)
    assert np.abs(uv - grid).max() < 0.01


def test_checkerboard_corners_are_found_where_they_project(config, rays):
    """Known scene points (checker corners on the wall x = 4 m) against a corner detector."""
    scene = render.make_scene(0, [-4.0, -4.0, 0.0], [4.0, 4.0, 3.0], texel_m=0.01)
    rows, cols = np.indices(scene.atlas.shape)
    # coordinates (m) in the face x = hi of each texel centre
    s_col = (cols - 0.5) * scene.texel_m
    s_row = (rows - scene.face_row[1] - 0.5) * scene.texel_m
    checker = (np.floor(s_col / 0.2) + np.floor(s_row / 0.2)) % 2
    scene = scene._replace(atlas=(0.2 + 0.6 * checker).astype(np.float32))
    R_nc, p_nc = _facing_wall([1.0, 0.1, 1.5])
    image = render.render_frame(scene, R_nc, p_nc, rays, noise_std=0.0)
    y, z = np.meshgrid(np.arange(-1.6, 1.7, 0.2), np.arange(0.6, 2.5, 0.2))
    corners_n = np.stack([np.full(y.size, 4.0), y.ravel(), z.ravel()], -1)
    p_c = (corners_n - p_nc) @ R_nc
    uv = project_points_normalized(camera_from_config(config.camera), p_c[:, :2] / p_c[:, 2:])
    width, height = config.camera.resolution
    inside = (uv[:, 0] > 20) & (uv[:, 0] < width - 20) & (uv[:, 1] > 20) & (uv[:, 1] < height - 20)
    uv = uv[inside]
    assert len(uv) > 30
    start = (uv + 1.0).astype(np.float32).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    found = cv2.cornerSubPix(image, start, (5, 5), (-1, -1), criteria).reshape(-1, 2)
    assert np.abs(found - uv).max() < 0.5, np.abs(found - uv).max()


def test_asl_folder_is_readable(tmp_path, figure8, config):
    sim = sequence.simulate(figure8, config, seed=8, duration_s=0.5)
    scene = render.make_scene(1, *sequence.room_box(figure8))
    render.write_asl(tmp_path, scene, figure8, sim.imu, sim.tracks.t, config.camera, rng=2)
    index = image_index(tmp_path)
    assert [t for t, _ in index] == np.round(sim.tracks.t * 1e9).astype(int).tolist()
    image = read_image(index[3][1])
    assert image.shape == (480, 752) and image.std() > 30
    t_ns, gyro_b, _ = read_imu(tmp_path)
    np.testing.assert_array_equal(gyro_b, sim.imu.gyro_b)
    gt = load_groundtruth(tmp_path / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    assert len(gt.t) == len(t_ns)
