"""The ``msckf-jax`` command: one module per command, and the figures (`plots`)."""

import argparse
import os
import sys
from pathlib import Path

import jax

from msckf_jax import __version__
from msckf_jax.cli import bench, evaluate, run, simulate, study, track, tune


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command."""
    parser = argparse.ArgumentParser(
        prog="msckf-jax",
        description="Differentiable MSCKF visual-inertial odometry in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"msckf-jax {__version__}")
    parser.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache (by default compiled "
                        "programs are kept in $MSCKF_JAX_CACHE_DIR, else "
                        "~/.cache/msckf_jax/jax, so a second run compiles nothing)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    run.add_parsers(sub)
    bench.add_parser(sub)
    evaluate.add_parser(sub)
    tune.add_parser(sub)
    study.add_parser(sub)
    track.add_parser(sub)
    simulate.add_parser(sub)
    return parser


def cache_dir() -> Path:
    """Where compiled programs are kept: ``$MSCKF_JAX_CACHE_DIR``, else ``msckf_jax/jax`` in
    the user's cache directory (``$XDG_CACHE_HOME``, else ``~/.cache``)."""
    if os.environ.get("MSCKF_JAX_CACHE_DIR"):
        return Path(os.environ["MSCKF_JAX_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "msckf_jax" / "jax"


def enable_compilation_cache(directory: Path) -> None:
    """JAX's persistent compilation cache in ``directory``, for every compiled program."""
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def main(argv=None) -> int:
    """Run the command in ``argv`` (default: the process arguments); its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if not args.no_cache:
        enable_compilation_cache(cache_dir())
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
