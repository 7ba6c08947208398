"""The public API and the layering a user relies on."""

import json
import re
import subprocess
import sys
from pathlib import Path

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
