"""``msckf-jax tune``: gradient-based noise tuning on feature-track CSVs, with a train /
held-out split; writes the tuned YAML (which ``run`` and ``replay`` accept) and its loss
curve beside it (``*_loss.png``)."""

from pathlib import Path

from msckf_jax.cli.common import guarded
from msckf_jax.cli.plots import plot_losses
from msckf_jax.config import save_config
from msckf_jax.pipeline.tuning import HELD_OUT_S, LEARNING_RATE, STEPS, tune_tracks


def add_parser(subparsers) -> None:
    """Register ``msckf-jax tune``."""
    p = subparsers.add_parser("tune", help="tune the noise parameters on feature-track CSVs")
    p.add_argument("tracks", nargs="+", help="feature-track CSVs (.csv or .csv.gz)")
    p.add_argument("--gt", nargs="+", default=[],
                   help="ground truth, EuRoC csv, one per track file (segment starts; needed "
                        "by --loss ate and by several files)")
    p.add_argument("--loss", choices=("ate", "nll"), required=True,
                   help="ate: squared position error vs --gt; nll: innovation likelihood")
    p.add_argument("--steps", type=int, default=STEPS, help=f"Adam steps (default {STEPS})")
    p.add_argument("--lr", type=float, default=LEARNING_RATE,
                   help=f"initial learning rate, log units per step (default {LEARNING_RATE})")
    p.add_argument("--held-out-s", type=float, default=HELD_OUT_S,
                   help="with --gt: the last seconds of each file are not tuned on; their ATE "
                        f"is reported before and after (default {HELD_OUT_S:g}; 0: tune on all)")
    p.add_argument("--segment-s", type=float, default=0.0,
                   help="with --gt: cut the rest of each file into segments of this many "
                        "seconds, each started from its ground truth (default 0: as long as "
                        "the shortest file allows, one file whole)")
    p.add_argument("--config", help="starting YAML configuration (default: EuRoC)")
    p.add_argument("--out", default="tuned.yaml", help="tuned configuration (YAML)")
    p.set_defaults(func=run)


def run(args) -> int:
    """Tune, write the YAML and the loss curve, print the loss and the ATE before and after."""
    return guarded(lambda: _tune(args))


def _tune(args) -> int:
    tuned = tune_tracks(args.tracks, args.loss, args.gt, args.config, args.steps, args.lr,
                        args.segment_s, args.held_out_s)
    out = Path(args.out)
    save_config(tuned.config, out)
    label = "mean squared position error (m^2)" if args.loss == "ate" else "NLL per frame"
    plot = plot_losses(out.with_name(out.stem + "_loss.png"), tuned.result.losses, label)
    result = tuned.result
    kept = "Adam's result" if result.adam_kept else "the start (Adam's result was worse)"
    print(f"common factor on the noise: x{result.factors[0]:.3g} before Adam, "
          f"x{result.factors[1]:.3g} after; kept {kept}")
    print(f"loss {float(result.losses[0]):.6g} -> {result.best_loss:.6g}; wrote {out} and "
          f"{plot}")
    if tuned.ate is not None:
        train, held = tuned.segments
        print(f"ATE train ({train} segments) {tuned.ate['train_before']:.4f} -> "
              f"{tuned.ate['train_after']:.4f} m")
        if held:
            print(f"ATE held out ({held} segments) {tuned.ate['held_out_before']:.4f} -> "
                  f"{tuned.ate['held_out_after']:.4f} m")
    return 0
