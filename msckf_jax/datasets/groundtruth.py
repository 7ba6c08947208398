"""Ground truth in EuRoC csv (``ns, p, qw qx qy qz, v, bg, ba``) or TUM (``t x y z qx qy qz qw``).

Both describe the body (IMU) in a z-up world frame, which we take as the navigation frame.
"""

import gzip
from pathlib import Path
from typing import NamedTuple

import numpy as np

from msckf_jax.datasets.files import existing_file, open_text
from msckf_jax.errors import InputError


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


def poses(t, p_n, q_nb) -> GroundTruth:
    """A pose trajectory (an estimate, say) as a `GroundTruth` without velocity and biases:
    ``t`` (N,) s, ``p_n`` (N, 3) m, ``q_nb`` (N, 4) body -> nav."""
    nan3 = np.full((len(t), 3), np.nan)
    return GroundTruth(np.asarray(t, float), np.asarray(p_n, float), np.asarray(q_nb, float),
                       nan3, nan3, nan3)
