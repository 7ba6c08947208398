"""The public API and the layering a user relies on."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import msckf_jax

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))
HEAVY = ("cv2", "rosbags", "matplotlib", "evo", "tqdm", "distributed")


def test_every_public_name_resolves():
    assert len(msckf_jax.__all__) > 50
    for name in msckf_jax.__all__:
        assert getattr(msckf_jax, name) is not None, name
    assert msckf_jax.make_filter is msckf_jax.core.filter.make_filter


def test_the_jitted_core_loads_without_opencv_bags_plots_or_evo():
    code = ("import sys; from msckf_jax import make_filter, load_config, default_config_path; "
            "make_filter(load_config(default_config_path())); "
            f"print([m for m in {HEAVY!r} if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_notebooks_use_the_public_api_not_the_command_line_or_pipeline_modules():
    assert len(NOTEBOOKS) == 6
    for path in NOTEBOOKS:
        code = "\n".join("".join(c["source"]) for c in json.loads(path.read_text())["cells"]
                         if c["cell_type"] == "code")
        modules = re.findall(r"^\s*from (msckf_jax[\w.]*) import|^\s*import (msckf_jax[\w.]*)",
                             code, flags=re.M)
        for module in (a or b for a, b in modules):
            assert not module.startswith(("msckf_jax.cli", "msckf_jax.pipeline")), (path, module)


_OPENBLAS_THREADS = """
import os
os.sched_setaffinity(0, range(os.cpu_count()))  # every core (conftest pins xdist workers)
import ctypes, msckf_jax, jax.numpy as jnp
jnp.linalg.cholesky(jnp.eye(64)).block_until_ready()  # XLA's factorization loads scipy's
paths = sorted({l.split()[-1] for l in open("/proc/self/maps") if "openblas" in l})
counts = []
for path in paths:
    lib = ctypes.CDLL(path)
    name = next(n for n in ("scipy_openblas_get_num_threads", "openblas_get_num_threads",
                            "scipy_openblas_get_num_threads64_") if hasattr(lib, n))
    counts.append(getattr(lib, name)())
print(counts)
"""


def _openblas_threads(env_value: str | None) -> list[int]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if env_value is not None:
        env["OPENBLAS_NUM_THREADS"] = env_value
    out = subprocess.run([sys.executable, "-c", _OPENBLAS_THREADS], capture_output=True,
                         text=True, check=True, env=env)
    return json.loads(out.stdout)


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux /proc")
def test_openblas_runs_on_one_thread_unless_the_user_sets_it():
    """Importing msckf_jax puts the OpenBLAS that XLA's factorizations call (scipy's, loaded
    on first use) and numpy's on one thread, whose idle worker would otherwise spin on a core;
    a user's own OPENBLAS_NUM_THREADS is kept. (OpenBLAS takes no more threads than the
    process has cores, so the child is given every core.)"""
    default = _openblas_threads(None)
    assert len(default) >= 1 and default == [1] * len(default)
    if (os.cpu_count() or 1) >= 2:
        assert _openblas_threads("2") == [2] * len(default)
