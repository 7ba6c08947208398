"""Trajectory output and metrics: TUM files, SE(3) and position+yaw alignment, ATE."""

from pathlib import Path
from typing import NamedTuple

import numpy as np


class Alignment(NamedTuple):
    """``p_gt ~= R @ p_est + t`` over the associated samples."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)


TUM_HEADER = "# timestamp tx ty tz qx qy qz qw\n"


def _tum_rows(t, p_n, q_nb) -> str:
    q = np.asarray(q_nb).reshape(-1, 4)
    rows = np.column_stack([np.atleast_1d(t), np.reshape(p_n, (-1, 3)), q[:, 1:], q[:, :1]])
    return "".join(" ".join(f"{v:.9f}" for v in row) + "\n" for row in rows)


def write_tum(path, t, p_n, q_nb) -> None:
    """TUM trajectory ``t x y z qx qy qz qw`` (s, m; Hamilton, body -> nav)."""
    Path(path).write_text(TUM_HEADER + _tum_rows(t, p_n, q_nb))


class TumWriter:
    """A TUM trajectory written pose by pose and flushed each time (kept on error or Ctrl-C)."""

    def __init__(self, path):
        self.file = Path(path).open("w")
        self.file.write(TUM_HEADER)

    def append(self, t: float, p_n, q_nb) -> None:
        self.file.write(_tum_rows(t, p_n, q_nb))
        self.file.flush()

    def close(self) -> None:
        self.file.close()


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


def align_yaw(p_est, p_gt) -> Alignment:
    """Least-squares rotation about the z (gravity) axis and translation taking ``p_est`` to
    ``p_gt`` (m): the 4-DoF alignment of VIO, whose roll and pitch are observable."""
    mu_e, mu_g = p_est.mean(axis=0), p_gt.mean(axis=0)
    e, g = p_est - mu_e, p_gt - mu_g
    yaw = np.arctan2(np.sum(e[:, 0] * g[:, 1] - e[:, 1] * g[:, 0]),
                     np.sum(e[:, 0] * g[:, 0] + e[:, 1] * g[:, 1]))
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Alignment(R, mu_g - R @ mu_e)


def ate_rmse(t_est, p_est, t_gt, p_gt) -> tuple[float, np.ndarray]:
    """ATE RMSE (m) after SE(3) alignment, and the per-sample position errors (m)."""
    p_ref, ok = associate(t_est, t_gt, p_gt)
    if ok.sum() < 3:
        raise ValueError("ATE: fewer than 3 estimate samples overlap the ground truth")
    a = align_se3(np.asarray(p_est)[ok], p_ref[ok])
    err = np.linalg.norm((np.asarray(p_est)[ok] @ a.R.T + a.t) - p_ref[ok], axis=1)
    return float(np.sqrt(np.mean(err**2))), err
