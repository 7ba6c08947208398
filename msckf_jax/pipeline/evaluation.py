"""Trajectory metrics through ``evo``: ATE (SE(3) and position + yaw alignment) and RPE.

Estimates and ground truth are body poses (`GroundTruth` tuples: s, m, body -> world
quaternion) in their own z-up world frames. Ground truth is interpolated at the estimate times
(evo: linear in position, slerp in orientation), then the estimate is aligned to it either in
SE(3) (Umeyama, evo) or by position + yaw (4-DoF, the unobservable directions of VIO,
`align_yaw`). `associate` gives the ground-truth positions at fixed frame times with a validity
mask, for the tuning losses and the plots.
"""

import copy
from typing import NamedTuple

import numpy as np
from evo import EvoException
from evo.core import geometry, lie_algebra, metrics, sync
from evo.core.trajectory import PoseTrajectory3D

from msckf_jax.datasets.groundtruth import GroundTruth, load_groundtruth
from msckf_jax.datasets.sequence import interp_rows, spacing_around
from msckf_jax.errors import InputError

MAX_TIME_DIFF_S = 0.05  # s, farthest ground-truth sample an estimate pose is associated with
ALIGNMENTS = ("SE(3)", "position+yaw")


class Alignment(NamedTuple):
    """``p_ref ~= R @ p + t`` over the associated samples."""

    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)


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


def associate(t_est, t_gt, p_gt, max_gap: float = 0.1):
    """Ground-truth positions at the estimate times (linear interpolation between samples at most
    ``max_gap`` s apart) and a validity mask."""
    t_est, t_gt = np.asarray(t_est), np.asarray(t_gt)
    inside = (t_est >= t_gt[0]) & (t_est <= t_gt[-1])
    ok = inside & (spacing_around(t_gt, t_est) <= max_gap)
    return interp_rows(t_est, t_gt, p_gt), ok


def align_se3(p, p_ref) -> Alignment:
    """Least-squares rotation and translation (evo's Umeyama, no scale) taking ``p`` (N, 3) m
    onto ``p_ref`` (N, 3) m."""
    R, t, _ = geometry.umeyama_alignment(np.asarray(p).T, np.asarray(p_ref).T, False)
    return Alignment(R, t)


def align_yaw(p, p_ref) -> Alignment:
    """Least-squares rotation about the z (gravity) axis and translation taking ``p`` onto
    ``p_ref`` (m): the 4-DoF alignment of VIO, whose roll and pitch are observable."""
    mu_e, mu_g = p.mean(axis=0), p_ref.mean(axis=0)
    e, g = p - mu_e, p_ref - mu_g
    yaw = np.arctan2(np.sum(e[:, 0] * g[:, 1] - e[:, 1] * g[:, 0]),
                     np.sum(e[:, 0] * g[:, 0] + e[:, 1] * g[:, 1]))
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Alignment(R, mu_g - R @ mu_e)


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


def _associated(est: GroundTruth, gt: GroundTruth):
    return sync.associate_trajectories(to_evo(gt), to_evo(est),
                                       sync_method=sync.SyncMethod.interpolation,
                                       max_diff=MAX_TIME_DIFF_S)


def evaluate(est: GroundTruth, gt: GroundTruth, rpe_delta_m: float = 1.0) -> Evaluation:
    """ATE for each of `ALIGNMENTS` and RPE of ``est`` against ``gt``; raises evo's errors."""
    ref, est_s = _associated(est, gt)
    ates = {how: ate(ref, aligned(est_s, ref, how)) for how in ALIGNMENTS}
    return Evaluation(ates, rpe(ref, est_s, rpe_delta_m), rpe_delta_m)


def ate_rmse(est: GroundTruth, gt: GroundTruth) -> float:
    """SE(3)-aligned ATE RMSE (m) of ``est`` against ``gt`` (evo); `InputError` when evo cannot
    associate them (no overlap in time)."""
    try:
        ref, est_s = _associated(est, gt)
        return ate(ref, aligned(est_s, ref, "SE(3)")).rmse
    except EvoException as err:
        raise InputError(f"ATE: {err}") from None


def rpe_rmse(est: GroundTruth, gt: GroundTruth, delta_m: float = 1.0) -> float | None:
    """RPE RMSE, translation part (m), of ``est`` against ``gt`` over pose pairs ``delta_m``
    apart along the ground truth; None when the path is too short for one pair (or evo cannot
    associate the trajectories)."""
    try:
        ref, est_s = _associated(est, gt)
        return rpe(ref, est_s, delta_m).rmse
    except EvoException:
        return None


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
