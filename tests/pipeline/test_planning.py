"""Host-side planning: IMU chunking between frames."""

import numpy as np
import pytest

from msckf_jax.pipeline.planning import imu_chunks


def test_imu_chunks_any_spacing():
    t = np.array([0.0, 0.004, 0.011, 0.013, 0.03])
    gyro = np.outer(t, [1.0, 2.0, 3.0])
    chunks = imu_chunks(t, gyro, gyro, 0.002, 0.02, capacity=3)
    dt = np.concatenate([np.asarray(c.dt) for c in chunks])
    assert np.allclose(dt[dt > 0], [0.002, 0.007, 0.002, 0.007])
    assert np.isclose(dt.sum(), 0.018)
    # interval means of a linear signal are its midpoint values
    g = np.concatenate([np.asarray(c.gyro_b) for c in chunks])[dt > 0]
    mids = np.array([0.003, 0.0075, 0.012, 0.0165])
    assert np.allclose(g, np.outer(mids, [1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match="do not cover"):
        imu_chunks(t, gyro, gyro, 0.0, 0.05, capacity=3)
