"""EuRoC ASL folders: cam0 images, one at a time, the imu0 samples, optional ground truth.

Layout (EuRoC MAV dataset): ``<root>/mav0/cam0/data.csv`` (``#timestamp [ns],filename``) with
the images in ``<root>/mav0/cam0/data/``, and ``<root>/mav0/imu0/data.csv`` (ns, gyro xyz
rad/s, accel xyz m/s^2, body frame). ``root`` may also be the ``mav0`` folder itself.
"""

import csv
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from msckf_jax.datasets.files import existing_file, ns_to_s
from msckf_jax.datasets.groundtruth import GroundTruth, load_groundtruth
from msckf_jax.datasets.sequence import Frame, ImuSamples
from msckf_jax.errors import InputError


def _mav0(root) -> Path:
    root = Path(root)
    return root if root.name == "mav0" else root / "mav0"


def _csv_rows(path: Path) -> list[list[str]]:
    """Rows of an ASL csv without comment lines; `InputError` naming a missing file."""
    with existing_file(path).open(newline="") as f:
        return [row for row in csv.reader(f) if row and not row[0].lstrip().startswith("#")]


def image_index(root, camera: str = "cam0") -> list[tuple[int, Path]]:
    """``(t_ns, image path)`` of every image listed in ``<camera>/data.csv``, in file order."""
    cam_dir = _mav0(root) / camera
    csv_path = cam_dir / "data.csv"
    index = []
    for line, row in enumerate(_csv_rows(csv_path), start=1):
        try:
            index.append((int(row[0]), cam_dir / "data" / row[1].strip()))
        except (ValueError, IndexError):
            raise InputError(f"{csv_path}: row {line}: expected 'timestamp_ns,filename'") from None
    return index


def read_image(path: Path) -> np.ndarray:
    """uint8 grey image (H, W); `InputError` naming the file when missing or unreadable (a
    missing one found before OpenCV, which would log its own warning)."""
    if not Path(path).is_file():
        raise InputError(f"{path}: missing")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError(f"{path}: not an image")
    return image


def iter_images(root, camera: str = "cam0") -> Iterator[tuple[int, np.ndarray]]:
    """Stream ``(t_ns, uint8 grey image)`` in the order of ``data.csv``, one image at a time."""
    for t_ns, path in image_index(root, camera):
        yield t_ns, read_image(path)


def read_imu(root) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``imu0`` samples: times (M,) ns int64, gyro (M, 3) rad/s, accel (M, 3) m/s^2."""
    path = _mav0(root) / "imu0" / "data.csv"
    rows = _csv_rows(path)
    try:
        data = np.array([[float(x) for x in row[:7]] for row in rows])
        t_ns = np.array([int(row[0]) for row in rows], dtype=np.int64)
    except (ValueError, IndexError):
        raise InputError(f"{path}: expected 7 numeric columns") from None
    if data.shape[0] == 0 or data.shape[1] != 7:
        raise InputError(f"{path}: no imu samples")
    return t_ns, data[:, 1:4], data[:, 4:7]


class EurocSequence:
    """An EuRoC ASL folder (``mav0/imu0``, ``mav0/cam0``, optional ground truth)."""

    def __init__(self, root, camera: str = "cam0"):
        self.root = Path(root)
        mav0 = _mav0(self.root)
        if not mav0.is_dir():
            raise InputError(f"{self.root}: not an EuRoC ASL folder (no mav0/)")
        self.source = str(self.root)
        self._index = image_index(self.root, camera)
        if not self._index:
            raise InputError(f"{mav0 / camera / 'data.csv'}: no images listed")
        self._gt_path = mav0 / "state_groundtruth_estimate0" / "data.csv"

    def imu(self) -> ImuSamples:
        t_ns, gyro_b, accel_b = read_imu(self.root)
        return ImuSamples(ns_to_s(t_ns), gyro_b, accel_b)

    def frame_times(self) -> np.ndarray:
        return ns_to_s([t for t, _ in self._index])

    def frames(self) -> Iterator[Frame]:
        for t_ns, path in self._index:
            yield Frame(float(ns_to_s(t_ns)), read_image(path), str(path))

    def groundtruth(self) -> GroundTruth | None:
        return load_groundtruth(self._gt_path) if self._gt_path.is_file() else None
