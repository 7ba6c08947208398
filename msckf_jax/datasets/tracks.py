"""The feature-track CSV: IMU samples and undistorted normalized feature observations.

Rows (header ``row_type,t_abs,t_rel,seq,frame_idx,landmark_id,gx,gy,gz,ax,ay,az,bgx,...,
u_norm,v_norm,key,value``): ``meta`` (key, value), ``imu`` (t_abs s, gyro rad/s, accel m/s^2
in the body frame), ``vision_feature`` (t_abs s, frame_idx, landmark_id, u_norm, v_norm in the
undistorted normalized camera frame). ``.gz`` files are read transparently.
"""

import csv
import gzip
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from msckf_jax.datasets.files import existing_file, open_text
from msckf_jax.datasets.sequence import ImuSamples
from msckf_jax.errors import InputError

HEADER = (
    "row_type,t_abs,t_rel,seq,frame_idx,landmark_id,gx,gy,gz,ax,ay,az,"
    "bgx,bgy,bgz,bax,bay,baz,u_norm,v_norm,key,value"
).split(",")


class TrackSequence(NamedTuple):
    """A pre-tracked sequence, IMU and features, times in seconds."""

    imu_t: np.ndarray  # (M,) s
    gyro_b: np.ndarray  # (M, 3) rad/s
    accel_b: np.ndarray  # (M, 3) m/s^2
    frame_t: np.ndarray  # (Nf,) s, image time of each frame index 0..Nf-1
    obs_frame: np.ndarray  # (O,) int, frame index of each observation
    obs_id: np.ndarray  # (O,) int, landmark id
    obs_xy: np.ndarray  # (O, 2) undistorted normalized coordinates
    meta: dict  # key -> value strings

    def imu(self) -> ImuSamples:
        """The IMU samples as `ImuSamples`."""
        return ImuSamples(self.imu_t, self.gyro_b, self.accel_b)


def _floats(row, cols, path, line):
    try:
        vals = [float(row[c]) for c in cols]
    except (ValueError, IndexError):
        raise InputError(f"{path}:{line}: expected numbers in columns {cols}") from None
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{path}:{line}: NaN or infinite value")
    return vals


def load_tracks(path) -> TrackSequence:
    """Read a feature-track CSV; raises `InputError` naming the file and line on bad input."""
    path = existing_file(path)
    col = {name: i for i, name in enumerate(HEADER)}
    imu, obs, meta, frame_t = [], [], {}, {}
    try:
        with open_text(path) as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or [h.strip() for h in header[: len(HEADER)]] != HEADER:
                raise InputError(f"{path}:1: not a feature-track CSV (unexpected header)")
            for line, row in enumerate(reader, start=2):
                kind = row[0] if row else ""
                if kind == "imu":
                    imu.append(_floats(row, [1, 6, 7, 8, 9, 10, 11], path, line))
                elif kind == "vision_feature":
                    t, k, lid, x, y = _floats(row, [1, 4, 5, 18, 19], path, line)
                    k = int(k)
                    if frame_t.setdefault(k, t) != t:
                        raise InputError(f"{path}:{line}: frame {k} has two timestamps")
                    obs.append((k, int(lid), x, y))
                elif kind == "meta":
                    meta[row[col["key"]]] = row[col["value"]]
                elif kind:
                    raise InputError(f"{path}:{line}: unknown row type {kind!r}")
    except (OSError, EOFError, gzip.BadGzipFile) as err:
        raise InputError(f"{path}: cannot read: {err}") from None
    if not imu:
        raise InputError(f"{path}: no imu rows")
    if not obs:
        raise InputError(f"{path}: no vision_feature rows")
    imu = np.asarray(imu)
    order = np.diff(imu[:, 0])
    if np.any(order <= 0):
        bad = int(np.argmax(order <= 0))
        raise InputError(f"{path}: IMU timestamps not increasing at imu sample {bad + 1}")
    frames = np.array(sorted(frame_t))
    if not np.array_equal(frames, np.arange(len(frames))):
        missing = sorted(set(range(frames[-1] + 1)) - set(frames))
        raise InputError(f"{path}: frame indices are not contiguous (missing {missing[:5]})")
    frame_times = np.array([frame_t[k] for k in frames])
    if np.any(np.diff(frame_times) <= 0):
        raise InputError(f"{path}: frame timestamps not increasing")
    obs = np.asarray(obs)
    return TrackSequence(
        imu_t=imu[:, 0],
        gyro_b=imu[:, 1:4],
        accel_b=imu[:, 4:7],
        frame_t=frame_times,
        obs_frame=obs[:, 0].astype(np.int64),
        obs_id=obs[:, 1].astype(np.int64),
        obs_xy=obs[:, 2:4],
        meta=meta,
    )


def write_tracks(path, tracks: TrackSequence, meta: dict, epoch_s: float = 0.0) -> None:
    """Write ``tracks`` as a feature-track CSV that `load_tracks` reads back bit-identically.

    Times are written as ``epoch_s + t`` (``t_abs``) and relative to the first event
    (``t_rel``); a frame comes before an IMU sample of the same time and ``seq`` counts these
    events; the IMU bias columns are zero. ``meta``: key -> value rows written first.
    """
    nf = len(tracks.frame_t)
    event_t = np.concatenate([tracks.frame_t, tracks.imu_t])
    event_kind = np.concatenate([np.zeros(nf), np.ones(len(tracks.imu_t))])
    order = np.lexsort((event_kind, event_t))
    seq = np.empty(len(order), dtype=np.int64)
    seq[order] = np.arange(len(order))
    frame_seq, imu_seq = seq[:nf].tolist(), seq[nf:].tolist()
    t_abs = (epoch_s + event_t).tolist()
    t_rel = (event_t - event_t.min()).tolist()
    events = [""] * len(order)
    imu_vals = np.concatenate([tracks.gyro_b, tracks.accel_b], axis=1).tolist()
    for j, vals in enumerate(imu_vals):
        events[imu_seq[j]] = (f"imu,{t_abs[nf + j]},{t_rel[nf + j]},{imu_seq[j]},,,"
                              + ",".join(map(str, vals)) + ",0,0,0,0,0,0,,,,\n")
    lines = [[] for _ in range(nf)]
    for k, i, (x, y) in zip(tracks.obs_frame.tolist(), tracks.obs_id.tolist(),
                            tracks.obs_xy.tolist()):
        lines[k].append(f"vision_feature,{t_abs[k]},{t_rel[k]},{frame_seq[k]},{k},{i}"
                        f"{',' * 12},{x},{y},,\n")
    for k in range(nf):
        events[frame_seq[k]] = "".join(lines[k])
    blank = "," * (len(HEADER) - 3)
    head = [",".join(HEADER)] + [f"meta{blank},{key},{value}" for key, value in meta.items()]
    Path(path).write_text("\n".join(head) + "\n" + "".join(events))
