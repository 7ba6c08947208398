"""Writers of a simulated run: the feature-track CSV (`msckf_jax.datasets.tracks`) and ground
truth in EuRoC csv format, both read back by `msckf_jax.datasets`.

Track CSV: ``meta`` rows (the camera intrinsics ``camera_fx .. camera_cy`` in px and the camera
-> body extrinsic ``T_ci_t* / T_ci_q*``, as in the EqVIO file, plus the simulation settings as
``sim.*``), then ``vision_feature`` and ``imu`` rows in time order, a frame before the IMU sample
of the same time; ``seq`` counts these events. The bias columns of ``imu`` rows are zero, as in
the EqVIO file: the true biases are in the ground truth. Floats are written to round-trip.
"""

from pathlib import Path

import numpy as np

from msckf_jax.config import CameraConfig
from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.datasets.tracks import HEADER
from msckf_jax.sim.sequence import Simulation
from msckf_jax.sim.trajectory import quaternions

GROUNDTRUTH_HEADER = "#time(ns),px,py,pz,qw,qx,qy,qz,vx,vy,vz,bwx,bwy,bwz,bax,bay,baz"


def _meta_rows(pairs) -> list[str]:
    blank = "," * (len(HEADER) - 3)
    return [f"meta{blank},{key},{value}" for key, value in pairs]


def _meta_pairs(sim: Simulation, camera: CameraConfig, t0_abs: float) -> list[tuple]:
    fu, fv, cu, cv = camera.intrinsics
    q_bc = quaternions(camera.R_bc).tolist()
    pairs = [
        ("format_version", 1), ("measurement_space", "normalized"), ("source_mode", "sim"),
        ("duration_sec", float(sim.tracks.t[-1] - sim.tracks.t[0])), ("t0_abs", t0_abs),
        ("camera_fx", fu), ("camera_fy", fv), ("camera_cx", cu), ("camera_cy", cv),
    ]
    pairs += list(zip(("T_ci_tx", "T_ci_ty", "T_ci_tz"), camera.p_bc.tolist()))
    pairs += list(zip(("T_ci_qw", "T_ci_qx", "T_ci_qy", "T_ci_qz"), q_bc))
    return pairs + [(f"sim.{key}", value) for key, value in sim.settings.items()]


def write_tracks_csv(path, sim: Simulation, camera: CameraConfig) -> None:
    """Write the IMU and feature observations of ``sim`` as a feature-track CSV."""
    imu, tracks = sim.imu, sim.tracks
    epoch_s = sim.epoch_ns * 1e-9
    t_first = min(imu.t[0], tracks.t[0])
    event_t = np.concatenate([tracks.t, imu.t])
    event_kind = np.concatenate([np.zeros(len(tracks.t)), np.ones(len(imu.t))])
    order = np.lexsort((event_kind, event_t))
    seq = np.empty(len(order), dtype=np.int64)
    seq[order] = np.arange(len(order))
    frame_seq, imu_seq = seq[: len(tracks.t)].tolist(), seq[len(tracks.t):].tolist()
    t_abs = (epoch_s + event_t).tolist()
    t_rel = (event_t - t_first).tolist()
    nf = len(tracks.t)
    zeros6 = ",0,0,0,0,0,0"
    imu_vals = np.concatenate([imu.gyro_b, imu.accel_b], axis=1).tolist()
    events = [""] * len(order)
    for j, vals in enumerate(imu_vals):
        events[imu_seq[j]] = (f"imu,{t_abs[nf + j]},{t_rel[nf + j]},{imu_seq[j]},,,"
                              + ",".join(map(str, vals)) + zeros6 + ",,,,\n")
    blank12 = "," * 12
    lines = [[] for _ in range(nf)]
    for k, i, (x, y) in zip(tracks.obs_frame.tolist(), tracks.obs_id.tolist(),
                            tracks.obs_xy.tolist()):
        lines[k].append(f"vision_feature,{t_abs[k]},{t_rel[k]},{frame_seq[k]},{k},{i}"
                        f"{blank12},{x},{y},,\n")
    for k in range(nf):
        events[frame_seq[k]] = "".join(lines[k])
    head = [",".join(HEADER)] + _meta_rows(_meta_pairs(sim, camera, epoch_s + t_first))
    Path(path).write_text("\n".join(head) + "\n" + "".join(events))


def write_groundtruth_csv(path, truth: GroundTruth, epoch_ns: int = 0) -> None:
    """Write ``truth`` as EuRoC ground truth (``ns, p, qw qx qy qz, v, bg, ba``)."""
    t_ns = epoch_ns + np.round(np.asarray(truth.t) * 1e9).astype(np.int64)
    cols = np.concatenate([truth.p_n, truth.q_nb, truth.v_n, truth.bg_b, truth.ba_b], axis=1)
    rows = [f"{t}," + ",".join(map(str, vals)) for t, vals in zip(t_ns.tolist(), cols.tolist())]
    Path(path).write_text(GROUNDTRUTH_HEADER + "\n" + "\n".join(rows) + "\n")
