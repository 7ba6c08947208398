"""The ``msckf-jax`` command: one module per command, and the figures (`plots`)."""

import argparse
import os
import sys

from msckf_jax import __version__
from msckf_jax.cli import bench, evaluate, run, simulate, study, sweep, track, tune
from msckf_jax.pipeline.compilation import cache_dir, enable_compilation_cache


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
    sweep.add_parser(sub)
    track.add_parser(sub)
    simulate.add_parser(sub)
    return parser


def main(argv=None) -> int:
    """Run the command in ``argv`` (default: the process arguments); its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    args.cache = None if args.no_cache else cache_dir()
    if args.cache is not None:
        enable_compilation_cache(args.cache)
    return args.func(args)


def entry() -> None:
    """The ``msckf-jax`` console script (and ``python -m msckf_jax``): `main`, then the process
    ends without the interpreter's teardown, once the output streams are flushed. Every
    command has closed its files and joined its threads by then; the teardown (of JAX and
    its extensions, mostly) took 0.9 s of a ``run`` after its last line. (Callers in Python
    use `main`.)"""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
