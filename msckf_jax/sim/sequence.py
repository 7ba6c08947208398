"""A whole simulated visual-inertial sequence: trajectory -> IMU -> feature tracks -> truth.

One seed drives independent streams for the landmark map, the IMU and the tracks, so changing
one part's settings leaves the others' random draws unchanged.
"""

from typing import NamedTuple

import numpy as np

from msckf_jax.config import Config
from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.datasets.sequence import interp_rows
from msckf_jax.datasets.tracks import TrackSequence
from msckf_jax.sim.features import FeatureTracks, room_landmarks, simulate_tracks
from msckf_jax.sim.imu import ImuData, sample_times, synthesize_imu
from msckf_jax.sim.trajectory import Trajectory, evaluate, quaternions, time_span


class Simulation(NamedTuple):
    """IMU, feature tracks and the true states at the frame times of one simulated run."""

    imu: ImuData
    tracks: FeatureTracks
    truth: GroundTruth  # at the frame times; body (IMU) in n, true biases
    epoch_ns: int  # absolute time (ns) of t = 0
    settings: dict  # name -> value of the settings that produced the run


def track_sequence(sim: Simulation) -> TrackSequence:
    """The simulated IMU and feature observations as the backend's input."""
    tr = sim.tracks
    return TrackSequence(sim.imu.t, sim.imu.gyro_b, sim.imu.accel_b, tr.t, tr.obs_frame,
                         tr.obs_id, tr.obs_xy, dict(sim.settings))


def truth_at(traj: Trajectory, imu: ImuData, t) -> GroundTruth:
    """True body state at times ``t`` (s): pose and velocity from ``traj``, biases from ``imu``."""
    s = evaluate(traj, t)
    return GroundTruth(
        t=s.t, p_n=s.p_n, q_nb=quaternions(s.R_nb), v_n=s.v_n,
        bg_b=interp_rows(s.t, imu.t, imu.bg_b), ba_b=interp_rows(s.t, imu.t, imu.ba_b),
    )


def room_box(traj: Trajectory, margin_m=3.0) -> tuple[np.ndarray, np.ndarray]:
    """Corners ``lo_n``, ``hi_n`` (m) of a room around the trajectory: walls ``margin_m`` from
    it, the floor at z = 0 or 0.5 m below it, the ceiling 1.5 m above it."""
    t0, t1 = time_span(traj)
    p_n = evaluate(traj, np.linspace(t0, t1, 500)).p_n
    lo, hi = p_n.min(0) - margin_m, p_n.max(0) + margin_m
    lo[2], hi[2] = min(p_n[:, 2].min() - 0.5, 0.0), p_n[:, 2].max() + 1.5
    return lo, hi


def room_around(traj: Trajectory, rng, margin_m=3.0, density_per_m2=6.0) -> np.ndarray:
    """Landmarks on the faces of `room_box` (walls, floor, ceiling), ``density_per_m2`` per m^2."""
    lo, hi = room_box(traj, margin_m)
    size = hi - lo
    area = 2.0 * (size[0] * size[1] + size[1] * size[2] + size[0] * size[2])
    return room_landmarks(rng, int(density_per_m2 * area), size, 0.5 * (lo + hi))


def simulate(
    traj: Trajectory,
    config: Config,
    seed=0,
    duration_s=None,
    camera_rate_hz=20.0,
    landmarks_p_n=None,
    pixel_noise_px=None,
    outlier_rate=0.0,
    noiseless=False,
    prior_biases=False,
    max_features=40,
    track_length=(5, 30),
    vibration=(0.0, 0.0),
    tau_pixel=0.0,
) -> Simulation:
    """Simulate IMU (at ``config.imu.rate_hz``) and feature tracks along ``traj``.

    ``duration_s``: from the trajectory's start (default: all of it); frames at
    ``camera_rate_hz`` fall on IMU sample times when the rates divide. ``landmarks_p_n``: the
    map (default: `room_around` the trajectory). ``pixel_noise_px``: default
    ``config.noise.pixel_noise``. ``noiseless``: no IMU noise, constant zero biases and no pixel
    noise (outliers still as ``outlier_rate``). ``prior_biases``: draw the initial biases from
    the filter's prior (``config.noise.init_sigma_gyro_drift`` / ``init_sigma_accel_bias``),
    else they start at zero. ``vibration``: per-sample std of rotor-like IMU vibration (rad/s,
    m/s^2), see `imu.rotor_vibration`. ``tau_pixel`` (frames): the pixel noise correlated along
    each track (`features.correlated_along_tracks`; 0: white).
    """
    map_seed, imu_seed, track_seed = np.random.SeedSequence(seed).spawn(3)
    t0, t1 = time_span(traj)
    t1 = t1 if duration_s is None else min(t1, t0 + duration_s)
    noise = config.noise
    imu_rng = np.random.default_rng(imu_seed)
    b0 = np.zeros((2, 3))
    if prior_biases and not noiseless:
        sigma = np.array([noise.init_sigma_gyro_drift, noise.init_sigma_accel_bias])
        b0 = imu_rng.normal(size=(2, 3)) * sigma[:, None]
    imu = synthesize_imu(traj, noise, config.imu.gravity, config.imu.rate_hz, imu_rng, t0, t1,
                         b0[0], b0[1], noiseless, vibration)
    if landmarks_p_n is None:
        landmarks_p_n = room_around(traj, np.random.default_rng(map_seed))
    if pixel_noise_px is None:
        pixel_noise_px = 0.0 if noiseless else noise.pixel_noise
    t_frame = sample_times(t0, t1, camera_rate_hz)
    tracks = simulate_tracks(
        traj, t_frame, landmarks_p_n, config.camera, np.random.default_rng(track_seed),
        pixel_noise_px=pixel_noise_px, outlier_rate=outlier_rate, max_features=max_features,
        track_length=track_length, tau_pixel=tau_pixel,
    )
    settings = {
        "seed": seed, "camera_rate_hz": camera_rate_hz, "imu_rate_hz": config.imu.rate_hz,
        "pixel_noise_px": pixel_noise_px, "outlier_rate": outlier_rate, "noiseless": noiseless,
        "prior_biases": prior_biases, "max_features": max_features,
        "track_length": f"{track_length[0]}-{track_length[1]}", "vibration": list(vibration),
        "tau_pixel": tau_pixel,
    }
    return Simulation(imu, tracks, truth_at(traj, imu, t_frame), traj.epoch_ns, settings)
