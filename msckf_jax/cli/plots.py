"""The figures: a run's trajectory (top view, height, position error with 3-sigma bounds) and
a tuning run's loss curve.

Drawn on a bare matplotlib `Figure` (Agg canvas, no pyplot, no display, no global backend
change). Ground truth is aligned in SE(3) onto the estimate (not the other way round), so the
errors are in the estimate's navigation frame, the frame of its covariance.
"""

from pathlib import Path

import numpy as np

from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.pipeline.evaluation import align_se3, associate

FIG_SIZE_IN = (12.0, 8.0)  # inches
DPI = 100  # so the PNG is 1200 x 800 pixels
# fixed margins (fractions of the figure): matplotlib's constrained layout measured every tick
# label, 0.2 s of a 60 s run's 0.49 s figure
MARGINS = {"left": 0.06, "right": 0.985, "bottom": 0.065, "top": 0.955, "wspace": 0.25,
           "hspace": 0.33}
AXES = "xyz"


def _figure(**kwargs):
    """A bare matplotlib `Figure`; matplotlib (27 MiB) is imported here, when a figure is
    drawn after the run, not beside the run's programs."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def gt_in_estimate_frame(t, p_n, gt: GroundTruth):
    """Ground truth moved onto the estimate by the SE(3) fit over their common times.

    Returns (ground-truth times (M,) s and positions (M, 3) m within the estimate's span, those
    at ``t`` (N, 3) m, valid mask (N,)), or None when fewer than 3 estimate times (s) overlap.
    """
    p_ref, ok = associate(t, gt.t, gt.p_n)
    if ok.sum() < 3:
        return None
    a = align_se3(p_ref[ok], p_n[ok])
    span = (gt.t >= t[0]) & (gt.t <= t[-1])
    return gt.t[span], gt.p_n[span] @ a.R.T + a.t, p_ref @ a.R.T + a.t, ok


def _paths(ax_top, ax_h, t_rel, p_n, gt_t_rel=None, gt_p=None) -> None:
    if gt_p is not None:
        ax_top.plot(gt_p[:, 0], gt_p[:, 1], "k-", lw=1, label="ground truth (SE(3)-aligned)")
        ax_h.plot(gt_t_rel, gt_p[:, 2], "k-", lw=1, label="ground truth")
    ax_top.plot(p_n[:, 0], p_n[:, 1], "C0-", lw=1.2, label="estimate")
    ax_h.plot(t_rel, p_n[:, 2], "C0-", lw=1.2, label="estimate")
    ax_top.set(title="top view", xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax_top.set_adjustable("datalim")
    ax_h.set(title="height", xlabel="t (s)", ylabel="z (m)")
    ax_top.legend(loc="best", fontsize="small")


def _errors(axs, t_rel, err=None, sigma=None) -> None:
    """Per-axis error (m) and +-3 sigma (m, sqrt of the covariance diagonal) over time."""
    for k, ax in enumerate(axs):
        if sigma is not None:
            ax.fill_between(t_rel, -3 * sigma[:, k], 3 * sigma[:, k], color="C1", alpha=0.3,
                            lw=0, label="±3σ")
        if err is not None:
            ax.plot(t_rel, err[:, k], "C0-", lw=1, label="estimate − truth")
        ax.set(title=f"{AXES[k]} error", xlabel="t (s)", ylabel="m")
    axs[0].legend(loc="best", fontsize="small")


def plot_run(path, t, p_n, P_pos=None, gt: GroundTruth | None = None) -> Path:
    """Write the PNG (1200 x 800 px) at ``path``; return its path.

    ``t`` (N,) s, ``p_n`` (N, 3) m, ``P_pos`` (N, 3, 3) m^2 position covariance (a run's
    ``P_imu[:, 6:9, 6:9]``), ``gt`` ground truth. The bottom row (per-axis error and its 3-sigma
    bound) is drawn when either is given; error only where ground truth overlaps.
    """
    t, p_n = np.asarray(t, float), np.asarray(p_n, float)
    t_rel = t - t[0]
    on = gt_in_estimate_frame(t, p_n, gt) if gt is not None else None
    sigma = None if P_pos is None else np.sqrt(np.diagonal(np.asarray(P_pos), axis1=1, axis2=2))
    fig = _figure(figsize=FIG_SIZE_IN, dpi=DPI)
    rows = [["top", "height", "height"]]
    if on is not None or sigma is not None:
        rows.append(list(AXES))
    ax = fig.subplot_mosaic(rows, gridspec_kw=MARGINS)
    if on is None:
        _paths(ax["top"], ax["height"], t_rel, p_n)
    else:
        _paths(ax["top"], ax["height"], t_rel, p_n, on[0] - t[0], on[1])
    if len(rows) == 2:
        err = None if on is None else np.where(on[3][:, None], p_n - on[2], np.nan)
        _errors([ax[k] for k in AXES], t_rel, err, sigma)
    path = Path(path)
    fig.savefig(path, dpi=DPI)
    return path


def plot_losses(path, losses, label: str) -> Path:
    """The loss curve of a tuning run as a PNG at ``path``; return its path."""
    fig = _figure(figsize=(8.0, 5.0))
    ax = fig.add_subplot()
    ax.plot(np.arange(len(losses)), losses)
    ax.set_xlabel("step")
    ax.set_ylabel(label)
    ax.set_title("msckf-jax tune")
    ax.grid(True, alpha=0.3)
    path = Path(path)
    fig.savefig(path, dpi=DPI)
    return path
