"""The EuRoC ASL reader on the shipped real V1_01 excerpt (12 frames, still camera)."""

import threading

import numpy as np
import pytest

from msckf_jax.datasets import shipped
from msckf_jax.datasets.euroc import iter_images, read_image, read_imu
from msckf_jax.datasets.sequence import prefetched
from msckf_jax.errors import InputError

DATASET = shipped("euroc_v1_01_micro")


@pytest.fixture(scope="module")
def frames():
    return [image for _, image in iter_images(DATASET)]


def test_reader_streams_the_shipped_frames(frames):
    assert len(frames) == 12
    assert all(f.shape == (480, 752) and f.dtype == np.uint8 for f in frames)
    t_ns, gyro_b, accel_b = read_imu(DATASET)
    assert len(t_ns) == 881 and np.all(np.diff(t_ns) > 0)
    assert 9.5 < np.median(np.linalg.norm(accel_b, axis=1)) < 10.1  # still: gravity only


def test_reader_errors_name_the_missing_file(tmp_path):
    with pytest.raises(InputError, match="cam0/data.csv"):
        next(iter_images(tmp_path))
    with pytest.raises(InputError, match="nothere.png: missing"):
        read_image(tmp_path / "nothere.png")
    (tmp_path / "broken.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="broken.png: not an image"):
        read_image(tmp_path / "broken.png")


def test_prefetched_frames_keep_order_errors_and_stop_when_closed():
    """Read ahead on a thread: the same items in order, the reader's error raised where its
    item would have come, and closing the iterator stops the reader and waits for it."""
    assert list(prefetched(iter(range(50)), depth=3)) == list(range(50))

    def failing():
        yield "a"
        yield "b"
        raise InputError("frame.png: cannot read")

    got = []
    with pytest.raises(InputError, match="frame.png"):
        for item in prefetched(failing()):
            got.append(item)
    assert got == ["a", "b"]
    read = []

    def endless():
        for k in range(10**6):
            read.append(k)
            yield k

    stream = prefetched(endless(), depth=2)
    assert [next(stream), next(stream)] == [0, 1]
    stream.close()  # returns once the reader has stopped: none left running at exit
    assert not [t for t in threading.enumerate() if t.name == "msckf-jax-reader"]
    assert len(read) <= 2 + 2 + 1  # taken, queued, and the one the reader held
