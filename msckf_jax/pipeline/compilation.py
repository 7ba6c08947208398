"""JAX's persistent compilation cache: where compiled programs are kept between processes (a
second run, or every sweep worker, compiles nothing already compiled)."""

import os
from pathlib import Path

import jax


def cache_dir() -> Path:
    """Where compiled programs are kept: ``$MSCKF_JAX_CACHE_DIR``, else ``msckf_jax/jax`` in
    the user's cache directory (``$XDG_CACHE_HOME``, else ``~/.cache``)."""
    if os.environ.get("MSCKF_JAX_CACHE_DIR"):
        return Path(os.environ["MSCKF_JAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "msckf_jax" / "jax"


def enable_compilation_cache(directory) -> None:
    """JAX's persistent compilation cache in ``directory``, for every compiled program."""
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
