"""``msckf-jax sweep``: inputs x configurations on Dask distributed (`pipeline.sweep`)."""

import sys
from pathlib import Path

from msckf_jax.cli.common import guarded
from msckf_jax.pipeline.sweep import load_sweep, sweep


def add_parser(subparsers) -> None:
    """Register ``sweep``."""
    p = subparsers.add_parser(
        "sweep", help="every input x configuration of a sweep file, on Dask",
        description="Run every input x configuration (x seed) of SWEEP.yaml as one task on "
        "Dask distributed: a local cluster of --workers processes, or the cluster at "
        "--scheduler. Writes DIR/results.csv and DIR/results.md (one row per task) and each "
        "run's files in DIR/<input>__<config>/; a rerun keeps the finished rows.")
    p.add_argument("sweep_file", metavar="SWEEP.yaml", help="inputs, configs and seeds")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--workers", type=int, default=2,
                   help="local worker processes (default 2; ignored with --scheduler)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (the workers "
                        "must see the inputs and --out)")
    p.set_defaults(func=_run)


def _run(args) -> int:
    return guarded(lambda: _sweep(args))


def _sweep(args) -> int:
    tasks = load_sweep(args.sweep_file)
    where = args.scheduler or f"a local cluster of {args.workers} workers"
    print(f"msckf-jax sweep: {len(tasks)} tasks on {where}", file=sys.stderr)

    def report(row):
        status = f"error: {row['error']}" if row["error"] else f"ATE {row['ate_rmse_m']} m"
        print(f"  {row['task']}: {status} ({row['wall_s']} s)", file=sys.stderr, flush=True)

    rows = sweep(tasks, args.out, args.workers, args.scheduler, args.cache is not None,
                 report)
    print((Path(args.out) / "results.md").read_text(), end="")
    failed = sum(1 for r in rows if r["error"])
    print(f"wrote {Path(args.out) / 'results.csv'} and results.md"
          + (f"; {failed} of {len(rows)} tasks failed" if failed else ""))
    return 1 if failed else 0
