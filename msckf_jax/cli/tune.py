"""``msckf-jax tune``: gradient-based noise tuning on a feature-track CSV; writes the tuned YAML
(which ``run`` and ``replay`` accept) and its loss curve beside it (``*_loss.png``)."""

from pathlib import Path

from msckf_jax.cli.common import guarded
from msckf_jax.cli.plots import plot_losses
from msckf_jax.config import save_config
from msckf_jax.pipeline.tuning import tune_tracks


def add_parser(subparsers) -> None:
    """Register ``msckf-jax tune``."""
    p = subparsers.add_parser("tune", help="tune the noise parameters on a feature-track CSV")
    p.add_argument("tracks", help="feature-track CSV (.csv or .csv.gz)")
    p.add_argument("--gt", help="ground truth, EuRoC csv (start state; needed by --loss ate)")
    p.add_argument("--loss", choices=("ate", "nll"), required=True,
                   help="ate: squared position error vs --gt; nll: innovation likelihood")
    p.add_argument("--steps", type=int, default=100, help="Adam steps (default 100)")
    p.add_argument("--lr", type=float, default=0.05,
                   help="initial learning rate, log units per step (default 0.05)")
    p.add_argument("--config", help="starting YAML configuration (default: EuRoC)")
    p.add_argument("--out", default="tuned.yaml", help="tuned configuration (YAML)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Tune, write the YAML and the loss curve, print the loss before and after."""
    return guarded(lambda: _tune(args))


def _tune(args) -> int:
    tuned = tune_tracks(args.tracks, args.loss, args.gt, args.config, args.steps, args.lr)
    out = Path(args.out)
    save_config(tuned.config, out)
    label = "mean squared position error (m^2)" if args.loss == "ate" else "NLL per frame"
    plot = plot_losses(out.with_name(out.stem + "_loss.png"), tuned.result.losses, label)
    print(f"loss {float(tuned.result.losses[0]):.6g} -> {tuned.result.best_loss:.6g}; wrote "
          f"{out} and {plot}")
    return 0
