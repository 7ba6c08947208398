"""Ground truth in EuRoC csv (``ns, p, qw qx qy qz, v, bg, ba``) or TUM (``t x y z qx qy qz qw``).

Both describe the body (IMU) in a z-up world frame, which we take as the navigation frame.
"""

import gzip
from pathlib import Path
from typing import NamedTuple

import numpy as np

from msckf_jax.datasets.tracks import InputError, existing_file, open_text
from msckf_jax.state import NavState, nav_state


class GroundTruth(NamedTuple):
    """Body poses over time; velocity and biases are NaN where the format has none."""

    t: np.ndarray  # (M,) s
    p_n: np.ndarray  # (M, 3) m
    q_nb: np.ndarray  # (M, 4) Hamilton [w, x, y, z], body -> nav
    v_n: np.ndarray  # (M, 3) m/s
    bg_b: np.ndarray  # (M, 3) rad/s
    ba_b: np.ndarray  # (M, 3) m/s^2


def _read_rows(path: Path) -> np.ndarray:
    rows = []
    try:
        with open_text(path) as f:
            for line_no, line in enumerate(f, start=1):
                line = line.strip()
                if not line or line.startswith("#") or line[0].isalpha():
                    continue
                try:
                    rows.append([float(v) for v in line.replace(",", " ").split()])
                except ValueError:
                    raise InputError(f"{path}:{line_no}: expected numbers") from None
                if len(rows[-1]) != len(rows[0]):
                    raise InputError(f"{path}:{line_no}: expected {len(rows[0])} columns")
    except (OSError, EOFError, gzip.BadGzipFile) as err:
        raise InputError(f"{path}: cannot read: {err}") from None
    if not rows:
        raise InputError(f"{path}: no ground-truth rows")
    data = np.asarray(rows)
    if not np.all(np.isfinite(data)):
        raise InputError(f"{path}: NaN or infinite value")
    return data


def load_groundtruth(path) -> GroundTruth:
    """Read EuRoC csv (17 columns, ns) or TUM (8 columns, s) ground truth."""
    path = existing_file(path)
    data = _read_rows(path)
    nan3 = np.full((len(data), 3), np.nan)
    if data.shape[1] == 17:
        gt = GroundTruth(data[:, 0] * 1e-9, data[:, 1:4], data[:, 4:8],
                         data[:, 8:11], data[:, 11:14], data[:, 14:17])
    elif data.shape[1] == 8:
        gt = GroundTruth(data[:, 0], data[:, 1:4], data[:, [7, 4, 5, 6]], nan3, nan3, nan3)
    else:
        raise InputError(f"{path}: {data.shape[1]} columns; expected EuRoC (17) or TUM (8)")
    if np.any(np.diff(gt.t) <= 0):
        raise InputError(f"{path}: timestamps not increasing")
    q = gt.q_nb / np.linalg.norm(gt.q_nb, axis=1, keepdims=True)
    return gt._replace(q_nb=np.where(q[:, :1] < 0, -q, q))


def nav_state_at(gt: GroundTruth, t: float, source="ground truth") -> NavState:
    """The ground-truth navigation state (with biases) within 50 ms of ``t`` (s)."""
    i = int(np.argmin(np.abs(gt.t - t)))
    if abs(gt.t[i] - t) > 0.05:
        raise InputError(f"{source}: no ground truth within 50 ms of t = {t:.3f} s")
    if not np.all(np.isfinite(gt.v_n[i])):
        raise InputError(f"{source}: a ground-truth start needs velocity and biases "
                         "(EuRoC csv), not TUM")
    return nav_state(gt.t[i], gt.q_nb[i], gt.v_n[i], gt.p_n[i], gt.bg_b[i], gt.ba_b[i])
