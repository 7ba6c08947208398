"""Laser (LDS) motion compensation against an exact scan of a rectangular room."""

import jax.numpy as jnp
import numpy as np

from msckf_jax.frontend.laser import scan_to_previous

ROOM_MIN, ROOM_MAX = np.array([-3.0, -2.0]), np.array([5.0, 4.0])  # m, walls in the world x-y


def rot_z(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ray_range(origin_w, direction_w):
    """Distance (m) from ``origin_w`` (in the room) to the walls along unit directions (N, 2)."""
    walls = np.where(direction_w > 0, ROOM_MAX, ROOM_MIN)
    with np.errstate(divide="ignore"):
        t = (walls - origin_w) / direction_w
    return np.min(np.where(direction_w != 0, t, np.inf), axis=1)


def exact_scan(R_wL, p_wL, bearings):
    """Scan points (N, 2) m in the laser frame of a laser at pose (R_wL, p_wL), level."""
    d_L = np.column_stack([np.cos(bearings), np.sin(bearings)])
    d_w = d_L @ R_wL[:2, :2].T
    return ray_range(p_wL[:2], d_w)[:, None] * d_L


R_BL, P_BL = rot_z(0.1), np.array([0.12, -0.05, 0.2])  # laser -> body, laser origin in body
R_WB0, P_WB0 = rot_z(0.4), np.array([0.5, 0.3, 1.0])
R_WB1, P_WB1 = rot_z(0.4 + 0.25), np.array([0.9, 0.1, 1.0])  # yawed 0.25 rad, moved 0.45 m
R_B0B1, P_B0B1 = R_WB0.T @ R_WB1, R_WB0.T @ (P_WB1 - P_WB0)


def laser_pose(R_wb, p_wb):
    return R_wb @ R_BL, p_wb + R_wb @ P_BL


def test_compensated_scan_lies_on_the_walls_seen_from_the_previous_pose():
    bearings = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    points_L1 = exact_scan(*laser_pose(R_WB1, P_WB1), bearings)
    v_L0 = np.asarray(scan_to_previous(*map(jnp.asarray, (points_L1, R_B0B1, P_B0B1, R_BL,
                                                          P_BL))))
    assert np.abs(v_L0[:, 2]).max() < 1e-12
    R_wL0, p_wL0 = laser_pose(R_WB0, P_WB0)
    bearing_L0 = np.arctan2(v_L0[:, 1], v_L0[:, 0])
    expected = exact_scan(R_wL0, p_wL0, bearing_L0)
    np.testing.assert_allclose(v_L0[:, :2], expected, rtol=0, atol=1e-12)
    # and the motion matters: the raw current scan is far from the previous one
    assert np.abs(points_L1 - exact_scan(R_wL0, p_wL0, bearings)).max() > 0.3


def test_equals_the_seed_formula_without_lever_arm():
    rng = np.random.default_rng(0)
    points_L1 = rng.uniform(-4, 4, (50, 2))
    v_L1 = np.column_stack([points_L1, np.zeros(50)])
    t = -R_B0B1.T @ P_B0B1  # previous body origin in the current body frame
    seed = (R_BL.T @ R_B0B1 @ (R_BL @ v_L1.T - t[:, None])).T
    ours = scan_to_previous(*map(jnp.asarray, (points_L1, R_B0B1, P_B0B1, R_BL, np.zeros(3))))
    np.testing.assert_allclose(np.asarray(ours), seed, rtol=0, atol=1e-12)
