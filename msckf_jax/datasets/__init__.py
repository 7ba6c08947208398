"""Readers of recorded inputs: feature-track files, ground truth, EuRoC ASL folders, bags."""

from pathlib import Path

SHIPPED_DATA = Path(__file__).resolve().parent.parent / "data"


def shipped(*parts: str) -> Path:
    """Path of a file in the data shipped with the package (``msckf_jax/data``)."""
    return SHIPPED_DATA.joinpath(*parts)
