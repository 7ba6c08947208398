"""One interface over recorded inputs: IMU samples, a stream of images, optional ground truth.

`EurocSequence` reads an EuRoC ASL folder; `msckf_jax.datasets.bags.BagSequence` reads ROS1
and ROS2 bags. Images are yielded one at a time (never the whole sequence in memory). IMU
checks (`check_imu`) name the source and the sample at fault.
"""

from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from msckf_jax.datasets.euroc_images import image_index, read_image, read_imu
from msckf_jax.datasets.groundtruth import GroundTruth, load_groundtruth
from msckf_jax.datasets.tracks import InputError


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


def check_imu(imu: ImuSamples, source: str, max_gap_s: float) -> ImuSamples:
    """``imu`` if finite, strictly increasing and without gaps over ``max_gap_s``."""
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
    if np.any(dt > max_gap_s):
        k = int(np.argmax(dt > max_gap_s))
        raise InputError(f"{source}: IMU gap of {dt[k]:.3f} s after t = {imu.t[k]:.6f} s "
                         f"(limit imu.max_gap_s = {max_gap_s} s)")
    return imu


class EurocSequence:
    """An EuRoC ASL folder (``mav0/imu0``, ``mav0/cam0``, optional ground truth)."""

    def __init__(self, root, camera: str = "cam0"):
        self.root = Path(root)
        mav0 = self.root if self.root.name == "mav0" else self.root / "mav0"
        if not mav0.is_dir():
            raise InputError(f"{self.root}: not an EuRoC ASL folder (no mav0/)")
        self.source = str(self.root)
        self._index = image_index(self.root, camera)
        if not self._index:
            raise InputError(f"{mav0 / camera / 'data.csv'}: no images listed")
        self._gt_path = mav0 / "state_groundtruth_estimate0" / "data.csv"

    def imu(self) -> ImuSamples:
        t_ns, gyro_b, accel_b = read_imu(self.root)
        return ImuSamples(t_ns * 1e-9, gyro_b, accel_b)

    def frame_times(self) -> np.ndarray:
        return np.array([t for t, _ in self._index]) * 1e-9

    def frames(self) -> Iterator[Frame]:
        for t_ns, path in self._index:
            yield Frame(t_ns * 1e-9, read_image(path), str(path))

    def groundtruth(self) -> GroundTruth | None:
        return load_groundtruth(self._gt_path) if self._gt_path.is_file() else None
