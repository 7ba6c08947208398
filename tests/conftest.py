"""Shared fixtures: the real EuRoC V1_01 data shipped with the package. Commands run inside
the tests keep their compiled programs in a temporary cache, not the user's."""

import os
import tempfile

import pytest

from msckf_jax.config import default_config_path, load_config
from msckf_jax.datasets import shipped
from msckf_jax.datasets.groundtruth import load_groundtruth
from msckf_jax.datasets.tracks import load_tracks

os.environ["MSCKF_JAX_CACHE_DIR"] = tempfile.mkdtemp(prefix="msckf_jax_test_cache_")


@pytest.fixture(scope="session")
def config():
    return load_config(default_config_path())


@pytest.fixture(scope="session")
def v101_tracks():
    return load_tracks(shipped("eqvio_v1_01_30s", "eqvio_processed_30s.csv.gz"))


@pytest.fixture(scope="session")
def v101_groundtruth():
    return load_groundtruth(shipped("eqvio_v1_01_30s", "groundtruth_V1_01_easy.csv.gz"))
