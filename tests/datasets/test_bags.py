"""ROS1/ROS2 bags: written from the shipped ASL folder at test time, read back by `BagSequence`."""

import argparse
import dataclasses
from collections.abc import Callable

import cv2
import numpy as np
import pytest

from msckf_jax.cli import simulate as sim_cli
from msckf_jax.config import TopicsConfig
from msckf_jax.datasets import shipped
from msckf_jax.datasets.bags import (
    ROS1_TYPES,
    BagSequence,
    image_message,
    raw_to_grey,
    split_stamp,
    stamp_s,
    write_ros1_bag,
    write_ros2_bag,
)
from msckf_jax.datasets.euroc import EurocSequence
from msckf_jax.datasets.files import ns_to_s
from msckf_jax.errors import InputError


@pytest.fixture(scope="module")
def euroc():
    return EurocSequence(shipped("euroc_v1_01_micro"))


@pytest.fixture(scope="module")
def ros1_bag(euroc, config, tmp_path_factory):
    return write_ros1_bag(tmp_path_factory.mktemp("bag") / "micro.bag", euroc, config.topics)


@dataclasses.dataclass
class Repainted:
    """``base`` with each image replaced by ``paint(image)`` (only what the writers read)."""

    base: EurocSequence
    paint: Callable[[np.ndarray], np.ndarray]

    def imu(self):
        return self.base.imu()

    def frames(self):
        for frame in self.base.frames():
            yield frame._replace(image=self.paint(frame.image))


def colour(grey: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 with three different channels made from ``grey``."""
    return np.stack([grey, grey // 2, 255 - grey], axis=-1)


def assert_same_sequence(bag: BagSequence, euroc: EurocSequence):
    for got, want in zip(bag.imu(), euroc.imu(), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(bag.frame_times(), euroc.frame_times())
    frames = list(bag.frames())
    assert len(frames) == len(euroc.frame_times()) == 12
    for got, want in zip(frames, euroc.frames(), strict=True):
        assert got.t == want.t
        assert got.image.dtype == np.uint8
        np.testing.assert_array_equal(got.image, want.image)
    assert bag.groundtruth() is None


@pytest.mark.parametrize("write, name, options", [
    (write_ros1_bag, "micro.bag", {}),
    (write_ros1_bag, "micro_lz4.bag", {"compression": "lz4"}),
    (write_ros1_bag, "micro_png.bag", {"encoding": "png"}),
    (write_ros2_bag, "micro_ros2", {}),
    (write_ros2_bag, "micro_ros2_png", {"encoding": "png"}),
], ids=["ros1", "ros1-lz4", "ros1-png", "ros2", "ros2-png"])
def test_bag_reads_as_the_asl_folder(write, name, options, euroc, config, tmp_path):
    bag = BagSequence(write(tmp_path / name, euroc, config.topics, **options), config.topics)
    assert_same_sequence(bag, euroc)
    assert next(bag.frames()).source == f"{tmp_path / name}: topic /cam0/image_raw message 0"


@pytest.mark.parametrize("encoding, conversion", [
    ("rgb8", cv2.COLOR_RGB2GRAY), ("bgr8", cv2.COLOR_BGR2GRAY),
])
def test_colour_images_become_grey(encoding, conversion, euroc, config, tmp_path):
    path = write_ros1_bag(tmp_path / "colour.bag", Repainted(euroc, colour), config.topics,
                          encoding=encoding)
    frames = list(BagSequence(path, config.topics).frames())
    assert len(frames) == 12
    for got, want in zip(frames, euroc.frames(), strict=True):
        np.testing.assert_array_equal(got.image, cv2.cvtColor(colour(want.image), conversion))


def test_row_padding_is_cropped_and_bad_sizes_rejected(euroc):
    grey = next(euroc.frames()).image
    padded = image_message(ROS1_TYPES, 1.5, np.pad(grey, ((0, 0), (0, 3))))  # step 755 bytes
    cropped = raw_to_grey(dataclasses.replace(padded, width=752), "here")
    np.testing.assert_array_equal(cropped, grey)
    with pytest.raises(InputError, match=r"^here: 362400 bytes of image data do not match "
                       r"755x481 mono8 with step 755$"):
        raw_to_grey(dataclasses.replace(padded, height=481), "here")


def test_unsupported_encoding_names_topic_and_encoding(euroc, config, tmp_path):
    deep = Repainted(euroc, lambda grey: grey.astype(np.uint16) * 256)
    path = write_ros1_bag(tmp_path / "deep.bag", deep, config.topics, encoding="16UC1")
    bag = BagSequence(path, config.topics)
    with pytest.raises(InputError, match=r"deep\.bag: topic /cam0/image_raw message 0: image "
                       r"encoding '16UC1' not supported"):
        next(bag.frames())


def test_missing_topic_lists_the_topics(ros1_bag, config):
    with pytest.raises(InputError) as err:
        BagSequence(ros1_bag, TopicsConfig(imu="/imu", image=config.topics.image))
    message = str(err.value)
    assert message.startswith(f"{ros1_bag}: no topic /imu (config topics.imu)")
    assert "/imu0 (sensor_msgs/msg/Imu)" in message
    assert "/cam0/image_raw (sensor_msgs/msg/Image)" in message
    assert "\n" not in message


def test_wrong_message_type(ros1_bag, config):
    topics = TopicsConfig(imu=config.topics.image, image=config.topics.image)
    with pytest.raises(InputError, match=r"topic /cam0/image_raw \(config topics.imu\) holds "
                       r"sensor_msgs/msg/Image, expected sensor_msgs/msg/Imu"):
        BagSequence(ros1_bag, topics)
    topics = TopicsConfig(imu=config.topics.imu, image=config.topics.imu)
    with pytest.raises(InputError, match=r"config topics.image\) holds sensor_msgs/msg/Imu"):
        BagSequence(ros1_bag, topics)


def _cut(path, dest, fraction=0.5):
    data = path.read_bytes()
    dest.write_bytes(data[: int(len(data) * fraction)])
    return dest


def test_truncated_ros1_bag(ros1_bag, config, tmp_path):
    cut = _cut(ros1_bag, tmp_path / "cut.bag")
    with pytest.raises(InputError, match=rf"^{cut}: unreadable or truncated bag: [^\n]+$"):
        BagSequence(cut, config.topics)


def test_damaged_chunk_while_streaming(euroc, config, tmp_path):
    path = write_ros1_bag(tmp_path / "lz4.bag", euroc, config.topics, compression="lz4")
    data = bytearray(path.read_bytes())
    data[len(data) // 2: len(data) // 2 + 4096] = bytes(4096)  # index at the end intact
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match=rf"^{path}: unreadable or truncated bag"):
        bag = BagSequence(path, config.topics)
        bag.imu()
        list(bag.frames())


def test_truncated_ros2_bag(euroc, config, tmp_path):
    folder = write_ros2_bag(tmp_path / "ros2", euroc, config.topics)
    (db,) = folder.glob("*.db3")
    _cut(db, db)
    with pytest.raises(InputError, match=rf"^{folder}: unreadable or truncated bag"):
        BagSequence(folder, config.topics)


@pytest.mark.parametrize("name", ["none.bag", "not_a_bag.bag", "notes.txt", "empty_folder"])
def test_not_a_bag(name, config, tmp_path):
    path = tmp_path / name
    if name == "not_a_bag.bag":
        path.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    elif name == "notes.txt":
        path.write_text("hello\n")
    elif name == "empty_folder":
        path.mkdir()
    with pytest.raises(InputError, match=rf"^{path}: (no such file or folder|unreadable)"):
        BagSequence(path, config.topics)


def _simulate(argv) -> int:
    parser = argparse.ArgumentParser()
    sim_cli.add_parser(parser.add_subparsers())
    args = parser.parse_args(["simulate", *argv])
    return args.func(args)


def test_simulate_writes_the_bag(config, tmp_path):
    argv = ["--out", str(tmp_path), "--mode", "images", "--duration", "0.5", "--bag"]
    assert _simulate(argv) == 0
    assert _simulate(argv) == 0  # rerun replaces sim.bag
    bag, asl = BagSequence(tmp_path / "sim.bag", config.topics), EurocSequence(tmp_path)
    np.testing.assert_allclose(bag.frame_times(), asl.frame_times(), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(bag.imu().accel_b, asl.imu().accel_b)
    for got, want in zip(bag.frames(), asl.frames(), strict=True):
        np.testing.assert_array_equal(got.image, want.image)
    assert _simulate(["--out", str(tmp_path), "--bag"]) == 2  # --bag needs images


def test_stamps_convert_like_the_asl_nanoseconds():
    """A header stamp and the same stamp as EuRoC nanoseconds give the same float seconds, and
    seconds written back to a stamp read back bit for bit."""
    rng = np.random.default_rng(7)
    t_ns = 1403715273262142976 + rng.integers(0, 10**11, 500)
    sec, nanosec = np.divmod(t_ns, 10**9)
    t_s = ns_to_s(t_ns)
    stamp = argparse.Namespace
    for k in range(len(t_ns)):
        header = stamp(stamp=stamp(sec=int(sec[k]), nanosec=int(nanosec[k])))
        assert stamp_s(header) == t_s[k]
        s, ns = split_stamp(t_s[k])
        assert stamp_s(stamp(stamp=stamp(sec=s, nanosec=ns))) == t_s[k]
