"""Writers of a simulated run: the feature-track CSV (`msckf_jax.datasets.tracks`) and ground
truth in EuRoC csv format, both read back by `msckf_jax.datasets`.

Track CSV (`msckf_jax.datasets.tracks.write_tracks`): ``meta`` rows hold the camera intrinsics
``camera_fx .. camera_cy`` in px and the camera -> body extrinsic ``T_ci_t* / T_ci_q*``, as in
the EqVIO file, plus the simulation settings as ``sim.*``. The true biases are in the ground
truth, not in the IMU rows.
"""

from pathlib import Path

import numpy as np

from msckf_jax.config import CameraConfig
from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.datasets.tracks import write_tracks
from msckf_jax.sim.sequence import Simulation, track_sequence
from msckf_jax.sim.trajectory import quaternions

GROUNDTRUTH_HEADER = "#time(ns),px,py,pz,qw,qx,qy,qz,vx,vy,vz,bwx,bwy,bwz,bax,bay,baz"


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
    epoch_s = sim.epoch_ns * 1e-9
    t_first = min(sim.imu.t[0], sim.tracks.t[0])
    meta = dict(_meta_pairs(sim, camera, epoch_s + t_first))
    write_tracks(path, track_sequence(sim), meta, epoch_s)


def write_groundtruth_csv(path, truth: GroundTruth, epoch_ns: int = 0) -> None:
    """Write ``truth`` as EuRoC ground truth (``ns, p, qw qx qy qz, v, bg, ba``)."""
    t_ns = epoch_ns + np.round(np.asarray(truth.t) * 1e9).astype(np.int64)
    cols = np.concatenate([truth.p_n, truth.q_nb, truth.v_n, truth.bg_b, truth.ba_b], axis=1)
    rows = [f"{t}," + ",".join(map(str, vals)) for t, vals in zip(t_ns.tolist(), cols.tolist())]
    Path(path).write_text(GROUNDTRUTH_HEADER + "\n" + "\n".join(rows) + "\n")
