"""One interface over recorded inputs: IMU samples, a stream of images, optional ground truth.

`msckf_jax.datasets.euroc.EurocSequence` reads an EuRoC ASL folder,
`msckf_jax.datasets.bags.BagSequence` ROS1 and ROS2 bags. Images are yielded one at a time
(never the whole sequence in memory; `prefetched` reads a few ahead on a thread). IMU checks
(`check_imu`) name the source and the sample at fault.
"""

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import NamedTuple, Protocol

import numpy as np

from msckf_jax.datasets.groundtruth import GroundTruth
from msckf_jax.errors import InputError


def interp_rows(t, t_data, y) -> np.ndarray:
    """The columns of ``y`` (N, D), sampled at ``t_data`` (N,), linearly interpolated at ``t``
    (held at the ends): (..., D)."""
    y = np.asarray(y)
    return np.stack([np.interp(t, t_data, y[:, j]) for j in range(y.shape[1])], axis=-1)


def spacing_around(t_data, t) -> np.ndarray:
    """The spacing (s) of the two samples of ``t_data`` (increasing, 2 or more) around each of
    ``t`` (the first or last two outside them)."""
    t_data = np.asarray(t_data)
    j = np.clip(np.searchsorted(t_data, t), 1, len(t_data) - 1)
    return t_data[j] - t_data[j - 1]


class ImuSamples(NamedTuple):
    """IMU samples in the body frame."""

    t: np.ndarray  # (M,) s
    gyro_b: np.ndarray  # (M, 3) rad/s
    accel_b: np.ndarray  # (M, 3) m/s^2


class Frame(NamedTuple):
    """One camera image."""

    t: float  # s
    image: np.ndarray  # (H, W) uint8 grey
    source: str  # file or bag message it came from, for error messages


class Sequence(Protocol):
    """What the pipeline reads."""

    source: str

    def imu(self) -> ImuSamples: ...

    def frame_times(self) -> np.ndarray: ...

    def frames(self) -> Iterator[Frame]: ...

    def groundtruth(self) -> GroundTruth | None: ...


def check_imu(imu: ImuSamples, source: str) -> ImuSamples:
    """``imu`` if finite and strictly increasing; `InputError` naming the sample otherwise.
    (Gaps are the filter's to bridge: `msckf_jax.pipeline.online.run_frames`.)"""
    if len(imu.t) < 2:
        raise InputError(f"{source}: fewer than two IMU samples")
    bad = ~np.all(np.isfinite(np.column_stack([imu.t, imu.gyro_b, imu.accel_b])), axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"{source}: IMU sample {k} (t = {imu.t[k]:.6f} s) is NaN or infinite")
    dt = np.diff(imu.t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        what = "duplicated" if dt[k - 1] == 0 else "out of order"
        raise InputError(f"{source}: IMU timestamp {what} at sample {k} (t = {imu.t[k]:.6f} s)")
    return imu


def prefetched(items: Iterable, depth: int = 4) -> Iterator:
    """``items`` (e.g. a sequence's `Frame` s) produced on a reader thread up to ``depth``
    ahead, so that reading and decoding (OpenCV and file reads release the GIL) overlap the
    filter; an exception the reader meets is raised here, where its item would have come.
    Closing the iterator stops the reader and waits for it (at most its current item)."""
    channel: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def send(message) -> bool:
        while not stop.is_set():
            try:
                channel.put(message, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def reader() -> None:
        try:
            for item in items:
                if not send((True, item)):
                    return
        except BaseException as err:  # noqa: BLE001 (handed to the consumer)
            send((False, err))
            return
        send((False, None))

    thread = threading.Thread(target=reader, daemon=True, name="msckf-jax-reader")
    thread.start()
    try:
        while True:
            ok, value = channel.get()
            if ok:
                yield value
            elif value is None:
                return
            else:
                raise value
    finally:
        stop.set()
        thread.join()  # not left inside OpenCV while the process exits (it aborted there)
