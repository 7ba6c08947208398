"""Readers of recorded inputs: feature-track files, ground truth, EuRoC ASL folders, bags, TUM
trajectories; and the small real EuRoC data shipped with the package (the demo's input)."""

from pathlib import Path

SHIPPED_DATA = Path(__file__).resolve().parent.parent / "data"


def shipped(*parts: str) -> Path:
    """Path of a file in the data shipped with the package (``msckf_jax/data``)."""
    return SHIPPED_DATA.joinpath(*parts)


DEMO_TRACKS = shipped("eqvio_v1_01_30s", "eqvio_processed_30s.csv.gz")  # real V1_01 tracks, 30 s
DEMO_GT = shipped("eqvio_v1_01_30s", "groundtruth_V1_01_easy.csv.gz")  # their ground truth
