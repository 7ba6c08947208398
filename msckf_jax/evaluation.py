"""Trajectory output and metrics: TUM files, SE(3) alignment, ATE."""

from pathlib import Path
from typing import NamedTuple

import numpy as np


class Alignment(NamedTuple):
    """``p_gt ~= R @ p_est + t`` over the associated samples."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)


def write_tum(path, t, p_n, q_nb) -> None:
    """TUM trajectory ``t x y z qx qy qz qw`` (s, m; Hamilton, body -> nav)."""
    q = np.asarray(q_nb)
    rows = np.column_stack([t, p_n, q[:, 1], q[:, 2], q[:, 3], q[:, 0]])
    np.savetxt(Path(path), rows, fmt="%.9f", header="timestamp tx ty tz qx qy qz qw")


def associate(t_est, t_gt, p_gt, max_gap: float = 0.1):
    """Ground-truth positions at the estimate times (linear interpolation between samples at most
    ``max_gap`` s apart) and a validity mask."""
    t_est, t_gt = np.asarray(t_est), np.asarray(t_gt)
    inside = (t_est >= t_gt[0]) & (t_est <= t_gt[-1])
    j = np.clip(np.searchsorted(t_gt, t_est), 1, len(t_gt) - 1)
    gap = t_gt[j] - t_gt[j - 1]
    ok = inside & (gap <= max_gap)
    p = np.stack([np.interp(t_est, t_gt, p_gt[:, k]) for k in range(3)], axis=1)
    return p, ok


def align_se3(p_est, p_gt) -> Alignment:
    """Least-squares rotation and translation (Umeyama, no scale) taking ``p_est`` to ``p_gt``."""
    mu_e, mu_g = p_est.mean(axis=0), p_gt.mean(axis=0)
    cov = (p_gt - mu_g).T @ (p_est - mu_e) / len(p_est)
    U, _, Vt = np.linalg.svd(cov)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    return Alignment(R, mu_g - R @ mu_e)


def ate_rmse(t_est, p_est, t_gt, p_gt) -> tuple[float, np.ndarray]:
    """ATE RMSE (m) after SE(3) alignment, and the per-sample position errors (m)."""
    p_ref, ok = associate(t_est, t_gt, p_gt)
    if ok.sum() < 3:
        raise ValueError("ATE: fewer than 3 estimate samples overlap the ground truth")
    a = align_se3(np.asarray(p_est)[ok], p_ref[ok])
    err = np.linalg.norm((np.asarray(p_est)[ok] @ a.R.T + a.t) - p_ref[ok], axis=1)
    return float(np.sqrt(np.mean(err**2))), err
