"""File checks shared by the readers: a missing file is an `InputError` that names it."""

import gzip
from pathlib import Path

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
