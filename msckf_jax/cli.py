"""The ``msckf-jax`` command."""

import argparse
import sys

from msckf_jax import __version__, bench, eval_cli, run_cli, tuning, tuning_study
from msckf_jax.frontend import track_cli
from msckf_jax.sim import cli as sim_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="msckf-jax",
        description="Differentiable MSCKF visual-inertial odometry in JAX.",
    )
    parser.add_argument("--version", action="version", version=f"msckf-jax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    run_cli.add_parsers(sub)
    bench.add_parser(sub)
    eval_cli.add_parser(sub)
    tuning.add_parser(sub)
    tuning_study.add_parser(sub)
    track_cli.add_parser(sub)
    sim_cli.add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
