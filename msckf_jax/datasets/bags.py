"""ROS1 and ROS2 bags as a `Sequence`, and any `Sequence` written as a bag.

Read with rosbags `AnyReader`: a ROS1 bag is a ``.bag`` file, a ROS2 bag a folder. The IMU
topic (``topics.imu``) holds ``sensor_msgs/msg/Imu`` (angular_velocity rad/s,
linear_acceleration m/s^2, body frame); the camera topic (``topics.image``) holds
``sensor_msgs/msg/Image`` (mono8/8UC1, bgr8, rgb8; converted to grey uint8) or
``sensor_msgs/msg/CompressedImage`` (any format OpenCV decodes). Times are header stamps
(sec + nanosec) in seconds. Images are decoded one message at a time. Every failure is a
one-line `InputError` naming the bag and the topic.
"""

import dataclasses
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import ReaderError as Ros1ReaderError
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import ReaderError as Ros2ReaderError
from rosbags.rosbag2 import Writer as Ros2Writer
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from msckf_jax.config import TopicsConfig
from msckf_jax.datasets.files import seconds
from msckf_jax.datasets.sequence import Frame, ImuSamples, Sequence
from msckf_jax.errors import InputError

IMU_TYPE = "sensor_msgs/msg/Imu"
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
COMPRESSED_FORMATS = ("png", "jpeg")  # CompressedImage formats the writers produce
GREY_CONVERSIONS = {  # raw encoding -> OpenCV conversion to grey (None: already grey)
    "mono8": None, "8UC1": None, "bgr8": cv2.COLOR_BGR2GRAY, "rgb8": cv2.COLOR_RGB2GRAY,
}
ROS1_TYPES = get_typestore(Stores.ROS1_NOETIC)
ROS2_TYPES = get_typestore(Stores.ROS2_HUMBLE)  # for ROS2 bags without message definitions
READ_ERRORS = (  # what a damaged bag raises; OSError: bz2 chunks, RuntimeError: lz4 chunks
    AnyReaderError, Ros1ReaderError, Ros2ReaderError, SerdeError, OSError, ValueError, RuntimeError,
)


def stamp_s(header) -> float:
    """A ``std_msgs/Header`` stamp in seconds (`seconds`: as an ASL folder's nanoseconds)."""
    return float(seconds(header.stamp.sec, header.stamp.nanosec))


def split_stamp(t_s: float) -> tuple[int, int]:
    """``(sec, nanosec)`` of ``t_s`` seconds, nanosec in [0, 1e9), rounded to 1 ns. `stamp_s`
    gives ``t_s`` back bit for bit when ``t_s >= 2**23`` s (any Unix-epoch time, as EuRoC's: the
    float spacing there exceeds 1 ns), and to within 1 ns below."""
    sec = math.floor(t_s)
    return divmod(sec * 10**9 + round((t_s - sec) * 1e9), 10**9)


def _one_line(err: Exception) -> str:
    return " ".join(str(err).split()) or type(err).__name__


@contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """An open `AnyReader` of the bag ``path``; read failures inside the block (an unreadable
    or truncated bag) become an `InputError` naming ``path``."""
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    try:
        with AnyReader([path], default_typestore=ROS2_TYPES) as reader:
            yield reader
    except InputError:
        raise
    except READ_ERRORS as err:
        raise InputError(f"{path}: unreadable or truncated bag: {_one_line(err)}") from None


def topic_connections(reader: AnyReader, path: Path, topic: str, key: str, msgtypes) -> list:
    """The connections of ``topic`` (config ``key``); `InputError` when the bag lacks it (listing
    the topics it has) or when it holds a type not in ``msgtypes``."""
    connections = [c for c in reader.connections if c.topic == topic]
    if not connections:
        have = ", ".join(sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections}))
        raise InputError(f"{path}: no topic {topic} (config {key}); the bag has: {have or 'none'}")
    wrong = sorted({c.msgtype for c in connections} - set(msgtypes))
    if wrong:
        raise InputError(f"{path}: topic {topic} (config {key}) holds {', '.join(wrong)}, "
                         f"expected {' or '.join(msgtypes)}")
    return connections


def raw_to_grey(msg, where: str) -> np.ndarray:
    """uint8 grey (H, W) image of a ``sensor_msgs/Image``; `InputError` naming ``where`` for an
    unsupported encoding or data not matching height, width and step."""
    if msg.encoding not in GREY_CONVERSIONS:
        raise InputError(f"{where}: image encoding {msg.encoding!r} not supported "
                         f"(expected {', '.join(GREY_CONVERSIONS)})")
    conversion = GREY_CONVERSIONS[msg.encoding]
    row_bytes = msg.width * (1 if conversion is None else 3)
    if msg.step < row_bytes or msg.data.size != msg.height * msg.step:
        raise InputError(f"{where}: {msg.data.size} bytes of image data do not match "
                         f"{msg.width}x{msg.height} {msg.encoding} with step {msg.step}")
    rows = msg.data.reshape(msg.height, msg.step)[:, :row_bytes]
    if conversion is None:
        return rows.copy()
    return cv2.cvtColor(rows.reshape(msg.height, msg.width, 3), conversion)


def compressed_to_grey(msg, where: str) -> np.ndarray:
    """uint8 grey (H, W) image of a ``sensor_msgs/CompressedImage``; `InputError` naming
    ``where`` when OpenCV cannot decode it."""
    image = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError(f"{where}: cannot decode the {msg.format!r} compressed image")
    return image


TO_GREY = {IMAGE_TYPE: raw_to_grey, COMPRESSED_TYPE: compressed_to_grey}


class BagSequence:
    """A ROS1 ``.bag`` file or ROS2 bag folder with the IMU and camera topics of ``topics``."""

    def __init__(self, path, topics: TopicsConfig):
        self.path = Path(path)
        self.source = str(self.path)
        self.topics = topics
        with open_bag(self.path) as reader:
            self._imu_connections(reader)
            self._image_connections(reader)

    def _imu_connections(self, reader: AnyReader) -> list:
        return topic_connections(reader, self.path, self.topics.imu, "topics.imu", (IMU_TYPE,))

    def _image_connections(self, reader: AnyReader) -> list:
        return topic_connections(reader, self.path, self.topics.image, "topics.image",
                                 tuple(TO_GREY))

    def _image_messages(self, reader: AnyReader) -> Iterator[tuple[str, object, str]]:
        """``(msgtype, message, where)`` of each camera message, in bag order."""
        for k, (conn, _, raw) in enumerate(reader.messages(self._image_connections(reader))):
            where = f"{self.path}: topic {self.topics.image} message {k}"
            yield conn.msgtype, reader.deserialize(raw, conn.msgtype), where

    def imu(self) -> ImuSamples:
        """All IMU samples, in bag order (checked later by `check_imu`)."""
        with open_bag(self.path) as reader:
            connections = self._imu_connections(reader)
            rows = [_imu_row(reader.deserialize(raw, conn.msgtype))
                    for conn, _, raw in reader.messages(connections)]
        data = np.array(rows, dtype=float).reshape(-1, 7)
        return ImuSamples(data[:, 0], data[:, 1:4], data[:, 4:7])

    def frame_times(self) -> np.ndarray:
        """(N,) s, header stamps of the camera messages."""
        with open_bag(self.path) as reader:
            return np.array([stamp_s(msg.header) for _, msg, _ in self._image_messages(reader)])

    def frames(self) -> Iterator[Frame]:
        """The camera images as grey uint8, decoded one message at a time."""
        with open_bag(self.path) as reader:
            for msgtype, msg, where in self._image_messages(reader):
                yield Frame(stamp_s(msg.header), TO_GREY[msgtype](msg, where), where)

    def groundtruth(self) -> None:
        """Bags carry no ground truth here; give it with ``--gt``."""
        return None


def _imu_row(msg) -> tuple[float, ...]:
    """``(t s, gyro xyz rad/s, accel xyz m/s^2)`` of a ``sensor_msgs/Imu``."""
    w, a = msg.angular_velocity, msg.linear_acceleration
    return stamp_s(msg.header), w.x, w.y, w.z, a.x, a.y, a.z


def _header(typestore, t_s: float, frame_id: str):
    """``std_msgs/Header`` at ``t_s`` seconds (ROS1's ``seq`` left 0)."""
    types = typestore.types
    sec, nanosec = split_stamp(t_s)
    header = types["std_msgs/msg/Header"]
    seq = {"seq": 0} if "seq" in {f.name for f in dataclasses.fields(header)} else {}
    return header(**seq, stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                  frame_id=frame_id)


def imu_message(typestore, t_s: float, gyro_b, accel_b):
    """``sensor_msgs/Imu`` of one sample: gyro rad/s, accel m/s^2 (body frame), no orientation
    (``orientation_covariance[0] = -1``)."""
    types = typestore.types
    vector3 = types["geometry_msgs/msg/Vector3"]
    unknown = np.zeros(9)
    unknown[0] = -1.0
    return types[IMU_TYPE](
        header=_header(typestore, t_s, "imu0"),
        orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=unknown,
        angular_velocity=vector3(*map(float, gyro_b)), angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vector3(*map(float, accel_b)),
        linear_acceleration_covariance=np.zeros(9),
    )


def image_message(typestore, t_s: float, image: np.ndarray, encoding: str = "mono8"):
    """``sensor_msgs/CompressedImage`` of ``image`` when ``encoding`` is one of
    `COMPRESSED_FORMATS`, else ``sensor_msgs/Image`` of its pixels as given (H, W[, C]),
    little-endian, labelled ``encoding`` (mono8 for the grey images of a `Sequence`)."""
    types = typestore.types
    header = _header(typestore, t_s, "cam0")
    if encoding in COMPRESSED_FORMATS:
        ok, data = cv2.imencode(f".{encoding}", image)
        if not ok:
            raise ValueError(f"OpenCV cannot encode a {image.shape} {image.dtype} image "
                             f"as {encoding}")
        return types[COMPRESSED_TYPE](header=header, format=encoding, data=data.reshape(-1))
    pixels = np.ascontiguousarray(image, dtype=image.dtype.newbyteorder("<"))
    height, width = image.shape[:2]
    return types[IMAGE_TYPE](
        header=header, height=height, width=width, encoding=encoding, is_bigendian=0,
        step=pixels[0].nbytes, data=pixels.view(np.uint8).reshape(-1),
    )


def bag_messages(typestore, sequence: Sequence, topics: TopicsConfig,
                 encoding: str) -> Iterator[tuple[str, object]]:
    """``(topic, message)`` of every IMU sample and image of ``sequence`` in time order (IMU
    samples at a frame's time before the frame), streaming the images."""
    imu = sequence.imu()
    samples = zip(imu.t, imu.gyro_b, imu.accel_b)
    pending = next(samples, None)
    for frame in sequence.frames():
        while pending is not None and pending[0] <= frame.t:
            yield topics.imu, imu_message(typestore, *pending)
            pending = next(samples, None)
        yield topics.image, image_message(typestore, frame.t, frame.image, encoding)
    while pending is not None:
        yield topics.imu, imu_message(typestore, *pending)
        pending = next(samples, None)


def _write_bag(writer, typestore, serialize, sequence, topics, encoding) -> None:
    """Write `bag_messages` with an open rosbags ``writer``; record time = header stamp."""
    image_type = COMPRESSED_TYPE if encoding in COMPRESSED_FORMATS else IMAGE_TYPE
    connections = {
        topics.imu: writer.add_connection(topics.imu, IMU_TYPE, typestore=typestore),
        topics.image: writer.add_connection(topics.image, image_type, typestore=typestore),
    }
    for topic, msg in bag_messages(typestore, sequence, topics, encoding):
        conn = connections[topic]
        sec, nanosec = msg.header.stamp.sec, msg.header.stamp.nanosec
        writer.write(conn, sec * 10**9 + nanosec, serialize(msg, conn.msgtype))


def write_ros1_bag(path, sequence: Sequence, topics: TopicsConfig, encoding: str = "mono8",
                   compression: str | None = None) -> Path:
    """Write ``sequence`` as the ROS1 bag file ``path`` (which must not exist): IMU on
    ``topics.imu``, images on ``topics.image`` (see `image_message` for ``encoding``), chunks
    compressed with ``compression`` ("bz2", "lz4") or not (None)."""
    path = Path(path)
    writer = Ros1Writer(path)
    if compression is not None:
        writer.set_compression(Ros1Writer.CompressionFormat[compression.upper()])
    with writer:
        _write_bag(writer, ROS1_TYPES, ROS1_TYPES.serialize_ros1, sequence, topics, encoding)
    return path


def write_ros2_bag(path, sequence: Sequence, topics: TopicsConfig,
                   encoding: str = "mono8") -> Path:
    """Write ``sequence`` as the ROS2 bag folder ``path`` (sqlite3; must not exist), as
    `write_ros1_bag`."""
    path = Path(path)
    with Ros2Writer(path, version=9) as writer:
        _write_bag(writer, ROS2_TYPES, ROS2_TYPES.serialize_cdr, sequence, topics, encoding)
    return path
