"""What the readers share: file checks (a missing file is an `InputError` that names it) and
the one conversion of integer nanosecond stamps to seconds."""

import gzip
from pathlib import Path

import numpy as np

from msckf_jax.errors import InputError


def existing_file(path) -> Path:
    """``path`` as a `Path`; `InputError` naming it when it is not a file."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    return path


def open_text(path: Path):
    """Text stream of ``path``, gunzipped when it ends in ``.gz``."""
    if path.suffix == ".gz":
        return gzip.open(path, "rt", newline="")
    return path.open(newline="")


def seconds(sec, nanosec):
    """``sec + nanosec * 1e-9`` (s) of integer stamps (scalars or arrays): the float nearest
    the stamp, the same whether it came from EuRoC's nanoseconds or a ROS header."""
    return np.asarray(sec, dtype=np.float64) + np.asarray(nanosec, dtype=np.float64) * 1e-9


def ns_to_s(t_ns):
    """Integer nanoseconds (scalar or int64 array) to seconds through `seconds`."""
    sec, nanosec = np.divmod(np.asarray(t_ns, dtype=np.int64), 10**9)
    return seconds(sec, nanosec)
