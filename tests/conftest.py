"""Shared fixtures: the real EuRoC V1_01 data shipped with the package. Commands run inside
the tests keep their compiled programs in a temporary cache, not the user's, and only for the
test that runs them."""

import os
import tempfile

import jax
import pytest
from jax.experimental.compilation_cache import compilation_cache

from msckf_jax.config import default_config_path, load_config
from msckf_jax.datasets import shipped
from msckf_jax.datasets.groundtruth import load_groundtruth
from msckf_jax.datasets.tracks import load_tracks


def _cores_per_worker() -> None:
    """Under pytest-xdist, each worker process, and what it starts (notebook kernels, commands),
    on cores of its own: two processes whose XLA thread pools shared both cores of the CI
    machine each ran a replay ~8x slower than alone; pinned, each ran it as fast as alone.
    Called at import, before JAX's first computation makes its thread pools (sized to the
    cores they may use)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")  # "gw0", "gw1", ...
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if worker is None or count == 0 or not hasattr(os, "sched_setaffinity"):
        return
    mine = sorted(os.sched_getaffinity(0))[int(worker.removeprefix("gw"))::count]
    if mine:  # empty with more workers than cores: left free
        os.sched_setaffinity(0, mine)


_cores_per_worker()
os.environ["MSCKF_JAX_CACHE_DIR"] = tempfile.mkdtemp(prefix="msckf_jax_test_cache_")


def pytest_collection_modifyitems(items):
    """The notebooks first: the slowest test file, it would otherwise run alone at the end
    while the other worker process idles."""
    items.sort(key=lambda item: item.path.name != "test_notebooks.py")


@pytest.fixture(autouse=True)
def _compilation_cache_per_test():
    """A command run in a test turns JAX's persistent compilation cache on for the process;
    it is turned off after that test, so the tests after it compile without it."""
    yield
    if jax.config.jax_compilation_cache_dir is not None:
        jax.config.update("jax_compilation_cache_dir", None)
        compilation_cache.reset_cache()


@pytest.fixture(autouse=True, scope="module")
def _compiled_programs_per_module():
    """Every test module's compiled programs are dropped after it: late in one process holding
    every program of the suite, XLA crashed (SIGSEGV / SIGABRT) compiling or serializing the
    tuning gradient, which compiles and runs alone."""
    yield
    jax.clear_caches()


@pytest.fixture(scope="session")
def config():
    return load_config(default_config_path())


@pytest.fixture(scope="session")
def v101_tracks():
    return load_tracks(shipped("eqvio_v1_01_30s", "eqvio_processed_30s.csv.gz"))


@pytest.fixture(scope="session")
def v101_groundtruth():
    return load_groundtruth(shipped("eqvio_v1_01_30s", "groundtruth_V1_01_easy.csv.gz"))
