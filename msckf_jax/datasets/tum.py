"""TUM trajectory files ``t x y z qx qy qz qw`` (s, m; Hamilton, body -> nav), which evo reads."""

from pathlib import Path

import numpy as np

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
