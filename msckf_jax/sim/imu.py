"""IMU synthesis along a trajectory with the filter's noise model, in body axes.

``gyro_b = omega_b + bg_b + white``, ``accel_b = R_nb^T (a_n - g_n) + ba_b + white``; the biases
are first-order Markov processes ``b' = -b / tau + w`` (eq 8), sampled exactly
(``b_k+1 = exp(-dt / tau) b_k + N(0, sigma^2 tau / 2 (1 - exp(-2 dt / tau)))``), which is a random
walk ``N(0, sigma^2 dt)`` as ``tau -> inf``. White noise of density ``d`` has std ``d / sqrt(dt)``.
Samples are instantaneous values at ``t_k = t0 + k / rate_hz``.
"""

from typing import NamedTuple

import numpy as np

from msckf_jax.config import NoiseParams
from msckf_jax.sim.trajectory import Trajectory, evaluate, time_span


class ImuData(NamedTuple):
    """Synthesized IMU samples and the true biases at each sample."""

    t: np.ndarray  # (N,) s
    gyro_b: np.ndarray  # (N, 3) rad/s, measured angular rate
    accel_b: np.ndarray  # (N, 3) m/s^2, measured specific force
    bg_b: np.ndarray  # (N, 3) rad/s, true gyro Markov drift
    ba_b: np.ndarray  # (N, 3) m/s^2, true accel Markov bias


def sample_times(t0, t1, rate_hz) -> np.ndarray:
    """Times ``t0 + k / rate_hz`` (s) in ``[t0, t1]``, computed without accumulated rounding."""
    n = int(np.floor((t1 - t0) * rate_hz + 1e-6)) + 1
    return t0 + np.arange(n) / rate_hz


def ideal_imu(traj: Trajectory, t, gravity: float) -> tuple[np.ndarray, np.ndarray]:
    """Noise- and bias-free ``omega_b`` (rad/s) and specific force ``f_b`` (m/s^2) at ``t``."""
    s = evaluate(traj, t)
    g_n = np.array([0.0, 0.0, -gravity])
    f_b = np.einsum("nji,nj->ni", s.R_nb, s.a_n - g_n)
    return s.omega_b, f_b


def markov_process(rng, n, dt, driving_noise, tau, b0) -> np.ndarray:
    """``n`` samples (n, 3) spaced ``dt`` s of ``b' = -b/tau + w``, w of density ``driving_noise``.

    ``tau = inf`` gives the random walk; ``b0`` (3,) is the value at the first sample.
    """
    decay = np.exp(-dt / tau)
    var = driving_noise**2 * (dt if np.isinf(tau) else -0.5 * tau * np.expm1(-2.0 * dt / tau))
    w = rng.normal(scale=np.sqrt(var), size=(n - 1, 3))
    b = np.empty((n, 3))
    b[0] = b0
    for k in range(n - 1):
        b[k + 1] = decay * b[k] + w[k]
    return b


ROTOR_HZ = (31.7, 47.3, 73.1, 88.9)  # rotor harmonics; above 100 Hz they alias at 200 Hz


def rotor_vibration(rng, t, std) -> np.ndarray:
    """Zero-mean rotor-like vibration (2, N, 3) at times ``t`` (s): per axis, sinusoids at
    `ROTOR_HZ` with random phases and amplitudes jittered 20 % slowly, scaled to the per-sample
    std ``std = (gyro rad/s, accel m/s^2)``."""
    out = np.zeros((2, len(t), 3))
    for sensor, sigma in enumerate(std):
        if sigma == 0:
            continue
        phase = rng.uniform(0, 2 * np.pi, (len(ROTOR_HZ), 3))
        drift = rng.uniform(0, 2 * np.pi, (len(ROTOR_HZ), 3))
        for k, f in enumerate(ROTOR_HZ):
            amplitude = 1.0 + 0.2 * np.sin(0.3 * t[:, None] + drift[k])
            out[sensor] += amplitude * np.sin(2 * np.pi * f * t[:, None] + phase[k])
        out[sensor] *= sigma / np.sqrt(0.5 * len(ROTOR_HZ))
    return out


def synthesize_imu(
    traj: Trajectory,
    noise: NoiseParams,
    gravity: float,
    rate_hz: float,
    rng=None,
    t0=None,
    t1=None,
    bg0_b=(0.0, 0.0, 0.0),
    ba0_b=(0.0, 0.0, 0.0),
    noiseless=False,
    vibration=(0.0, 0.0),
) -> ImuData:
    """IMU samples at ``rate_hz`` on ``[t0, t1]`` (default: the whole trajectory).

    ``rng``: a numpy Generator or seed. ``bg0_b``, ``ba0_b``: true biases at ``t0``.
    ``noiseless``: no white noise and constant zero-driving biases (they still decay).
    ``vibration``: per-sample std (rad/s, m/s^2) of rotor-like vibration on the gyro and the
    accelerometer (`rotor_vibration`), added on top of the noise model.
    """
    span = time_span(traj)
    t = sample_times(span[0] if t0 is None else t0, span[1] if t1 is None else t1, rate_hz)
    omega_b, f_b = ideal_imu(traj, t, gravity)
    rng = np.random.default_rng(rng)
    dt = 1.0 / rate_hz
    scale = 0.0 if noiseless else 1.0
    bg_b = markov_process(rng, len(t), dt, scale * noise.gyro_drift_noise, noise.tau_gyro, bg0_b)
    ba_b = markov_process(rng, len(t), dt, scale * noise.accel_bias_noise, noise.tau_accel, ba0_b)
    white = rng.normal(size=(2, len(t), 3)) * scale / np.sqrt(dt)
    shake = rotor_vibration(rng, t, vibration)
    return ImuData(
        t=t,
        gyro_b=omega_b + bg_b + noise.gyro_noise_density * white[0] + shake[0],
        accel_b=f_b + ba_b + noise.accel_noise_density * white[1] + shake[1],
        bg_b=bg_b,
        ba_b=ba_b,
    )
