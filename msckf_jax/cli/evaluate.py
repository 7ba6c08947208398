"""``msckf-jax eval``: ATE and RPE of an estimate against ground truth, through ``evo``
(`msckf_jax.pipeline.evaluation`)."""

from msckf_jax.cli.common import guarded
from msckf_jax.cli.plots import plot_run
from msckf_jax.pipeline.evaluation import evaluate_files, format_report


def add_parser(subparsers) -> None:
    """Register ``eval``."""
    p = subparsers.add_parser("eval", help="ATE and RPE of a trajectory against ground truth")
    p.add_argument("estimate", help="estimated trajectory, TUM (t x y z qx qy qz qw)")
    p.add_argument("gt", help="ground truth, EuRoC csv or TUM")
    p.add_argument("--rpe-delta", type=float, default=1.0, metavar="M",
                   help="RPE pair distance along the ground truth, m (default 1)")
    p.add_argument("--plot", metavar="FILE", help="also write a PNG of the trajectories")
    p.set_defaults(func=run)


def run(args) -> int:
    """``msckf-jax eval``: print the table (and write the plot); 2 on bad input."""
    return guarded(lambda: _evaluate(args))


def _evaluate(args) -> int:
    ev, est, gt = evaluate_files(args.estimate, args.gt, args.rpe_delta)
    print(format_report(ev))
    if args.plot:
        plot_run(args.plot, est.t, est.p_n, gt=gt)
        print(f"wrote {args.plot}")
    return 0
