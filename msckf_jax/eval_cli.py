"""``msckf-jax eval``: ATE and RPE of an estimate against ground truth, through ``evo``.

The estimate (a TUM file, as ``run``/``replay`` write) and the ground truth (EuRoC csv or TUM)
are body poses in their own z-up world frames. Ground truth is interpolated at the estimate
times (evo, linear in position, slerp in orientation), then the estimate is aligned to it either
in SE(3) or by position + yaw (4-DoF, the unobservable directions of VIO).
"""

import copy
import sys
from typing import NamedTuple

from evo import EvoException
from evo.core import lie_algebra, metrics, sync
from evo.core.trajectory import PoseTrajectory3D

from msckf_jax.datasets.groundtruth import GroundTruth, load_groundtruth
from msckf_jax.datasets.tracks import InputError
from msckf_jax.evaluation import align_yaw

MAX_TIME_DIFF_S = 0.05  # s, farthest ground-truth sample an estimate pose is associated with
ALIGNMENTS = ("SE(3)", "position+yaw")


class Stats(NamedTuple):
    """Error statistics (m)."""

    rmse: float
    mean: float
    max: float
    count: int  # errors the statistics are over


class Evaluation(NamedTuple):
    """ATE per alignment and the (alignment-independent) RPE, translation parts (m)."""

    ate: dict  # alignment name -> Stats
    rpe: Stats  # over consecutive pairs ``rpe_delta_m`` apart along the ground truth
    rpe_delta_m: float


def to_evo(traj: GroundTruth) -> PoseTrajectory3D:
    """An evo trajectory of the poses (s, m, body -> world quaternion [w, x, y, z])."""
    return PoseTrajectory3D(positions_xyz=traj.p_n, orientations_quat_wxyz=traj.q_nb,
                            timestamps=traj.t)


def aligned(est: PoseTrajectory3D, ref: PoseTrajectory3D, how: str) -> PoseTrajectory3D:
    """A copy of ``est`` aligned to the associated ``ref``: ``"SE(3)"`` or ``"position+yaw"``."""
    out = copy.deepcopy(est)
    if how == "SE(3)":
        out.align(ref, correct_scale=False)
    else:
        a = align_yaw(out.positions_xyz, ref.positions_xyz)
        out.transform(lie_algebra.se3(a.R, a.t))
    return out


def _stats(metric: metrics.PE) -> Stats:
    s = metric.get_all_statistics()
    return Stats(float(s["rmse"]), float(s["mean"]), float(s["max"]), len(metric.error))


def ate(ref: PoseTrajectory3D, est: PoseTrajectory3D) -> Stats:
    """evo APE, translation part (m), of associated, already aligned trajectories."""
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return _stats(ape)


def rpe(ref: PoseTrajectory3D, est: PoseTrajectory3D, delta_m: float = 1.0) -> Stats:
    """evo RPE, translation part (m), over consecutive pose pairs ``delta_m`` (m) apart along
    the ground-truth path; unchanged by any rigid alignment of ``est``."""
    m = metrics.RPE(metrics.PoseRelation.translation_part, delta=delta_m,
                    delta_unit=metrics.Unit.meters, all_pairs=False, pairs_from_reference=True)
    m.process_data((ref, est))
    return _stats(m)


def evaluate(est: GroundTruth, gt: GroundTruth, rpe_delta_m: float = 1.0) -> Evaluation:
    """ATE for each of `ALIGNMENTS` and RPE of ``est`` against ``gt``; raises evo's errors."""
    ref, est_s = sync.associate_trajectories(
        to_evo(gt), to_evo(est), sync_method=sync.SyncMethod.interpolation,
        max_diff=MAX_TIME_DIFF_S)
    ates = {how: ate(ref, aligned(est_s, ref, how)) for how in ALIGNMENTS}
    return Evaluation(ates, rpe(ref, est_s, rpe_delta_m), rpe_delta_m)


def evaluate_files(est_path, gt_path, rpe_delta_m: float = 1.0):
    """`evaluate` of two trajectory files; returns (Evaluation, estimate, ground truth).

    Unreadable files, or trajectories evo cannot compare, raise `InputError` naming the files.
    """
    est, gt = load_groundtruth(est_path), load_groundtruth(gt_path)
    try:
        return evaluate(est, gt, rpe_delta_m), est, gt
    except EvoException as err:
        raise InputError(f"{est_path} vs {gt_path}: {err}") from None


def format_report(ev: Evaluation) -> str:
    """Human-readable table of an `Evaluation`."""
    lines = [f"{'ATE, translation (m)':<26}{'RMSE':>9}{'mean':>9}{'max':>9}  poses"]
    lines += [f"  {how + ' aligned':<24}{s.rmse:9.4f}{s.mean:9.4f}{s.max:9.4f}  {s.count}"
              for how, s in ev.ate.items()]
    r = ev.rpe
    lines.append(f"{'RPE, translation (m)':<26}{r.rmse:9.4f}{r.mean:9.4f}{r.max:9.4f}  "
                 f"{r.count} pairs, {ev.rpe_delta_m:g} m apart along the ground truth "
                 "(any alignment)")
    return "\n".join(lines)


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
    try:
        ev, est, gt = evaluate_files(args.estimate, args.gt, args.rpe_delta)
    except InputError as err:
        print(f"msckf-jax: error: {err}", file=sys.stderr)
        return 2
    print(format_report(ev))
    if args.plot:
        from msckf_jax.plots import plot_run

        plot_run(args.plot, est.t, est.p_n, gt=gt)
        print(f"wrote {args.plot}")
    return 0
