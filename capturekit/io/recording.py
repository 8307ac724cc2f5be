"""Users' own stereo recordings: a ROS 1 ``.bag`` or a ROS 2 bag folder, any topic names.

``rosbags.highlevel.AnyReader`` opens both (the message definitions come from the
recording; ROS 2 bags without them fall back to Humble's). Left and right images are
paired by header stamp within a tolerance; ``camera_info`` gives the intrinsics, the
distortion and the baseline (from the right camera's projection matrix); an optional
pose topic gives the ground truth of Σ_R2 in Σ_R1. The images are streamed.
"""

from __future__ import annotations

import enum
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from capturekit.errors import ArtifactError
from capturekit.io.verify import guarded

_DEFAULT_TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)


class RecordingFormat(enum.Enum):
    """What kind of recording a path holds."""

    ROS1 = "ros1"  # a .bag file
    ROS2 = "ros2"  # a rosbag2 folder (metadata.yaml + storage files)


def recording_format(path: Path) -> RecordingFormat:
    """ROS 1 for a file, ROS 2 for a folder with ``metadata.yaml``; ArtifactError else."""
    if path.is_file():
        return RecordingFormat.ROS1
    if (path / "metadata.yaml").is_file():
        return RecordingFormat.ROS2
    if path.is_dir():
        raise ArtifactError(f"{path}: a folder without metadata.yaml is not a rosbag2 bag")
    raise ArtifactError(f"{path}: recording not found")


@dataclass(frozen=True)
class StereoTopics:
    """The recording's topic names; ``camera_info`` and ``truth_pose`` are optional."""

    left: str
    right: str
    left_info: str | None = None
    right_info: str | None = None
    truth_pose: str | None = None  # PoseStamped (or with covariance): Σ_R2 in Σ_R1


@dataclass(frozen=True)
class CameraInfo:
    """The first ``sensor_msgs/CameraInfo`` of a camera."""

    width: int
    height: int
    K: np.ndarray  # 3×3
    dist: np.ndarray  # k1, k2, p1, p2, k3 (plumb_bob)
    P: np.ndarray  # 3×4
    frame_id: str


@dataclass(frozen=True)
class RecordedPair:
    """One stereo pair: header stamp (ns since 1970) and two mono8 images."""

    stamp_ns: int
    left: np.ndarray
    right: np.ndarray


@dataclass(frozen=True)
class RecordedPose:
    stamp_ns: int
    position_xyz: np.ndarray
    quat_wxyz: np.ndarray


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


_LUMA = np.array([0.299, 0.587, 0.114])  # ITU-R BT.601, as cv2.cvtColor's RGB2GRAY


def decode_mono8(msg: Any, where: str) -> np.ndarray:
    """A sensor_msgs/Image as a (height, width) uint8 array: mono8 as it is, rgb8/bgr8
    converted to grey (BT.601), mono16 scaled by 1/256; ArtifactError for anything else."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    channels = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "mono16": 2, "16uc1": 2}
    enc = str(msg.encoding).lower()
    if enc not in channels:
        raise ArtifactError(f"{where}: unsupported encoding {msg.encoding!r} (mono8, rgb8, bgr8)")
    row_bytes = w * channels[enc]
    if step < row_bytes or data.size < h * step:
        raise ArtifactError(f"{where}: corrupt image ({data.size} bytes for {w}×{h}, step {step})")
    rows = data[: h * step].reshape(h, step)[:, :row_bytes]
    if channels[enc] == 1:
        return np.ascontiguousarray(rows)
    if channels[enc] == 2:
        big = bool(msg.is_bigendian)
        values = rows.reshape(h, w, 2).astype(np.uint16)
        wide = (
            (values[..., 0] << 8 | values[..., 1])
            if big
            else (values[..., 1] << 8 | values[..., 0])
        )
        return (wide >> 8).astype(np.uint8)
    rgb = rows.reshape(h, w, 3).astype(float)
    if enc == "bgr8":
        rgb = rgb[..., ::-1]
    return np.clip(np.rint(rgb @ _LUMA), 0, 255).astype(np.uint8)


class Recording:
    """An open recording; use as a context manager."""

    def __init__(self, path: Path, topics: StereoTopics):
        self.path = path
        self.format = recording_format(path)
        self.topics = topics
        try:
            self._reader = AnyReader([path], default_typestore=_DEFAULT_TYPESTORE)
            self._reader.open()
        except Exception as exc:  # rosbags raises several unrelated types for a broken bag
            raise ArtifactError(
                f"{path}: unreadable {self.format.value} recording ({exc})"
            ) from None
        found = {c.topic for c in self._reader.connections}
        wanted = [
            t
            for t in (
                topics.left,
                topics.right,
                topics.left_info,
                topics.right_info,
                topics.truth_pose,
            )
            if t is not None
        ]
        missing = [t for t in wanted if t not in found]
        if missing:
            self.close()
            raise ArtifactError(
                f"{path}: no topic {missing[0]} (topics: {', '.join(sorted(found))})"
            )

    def close(self) -> None:
        self._reader.close()

    def count(self, topic: str) -> int:
        """How many messages the recording holds on ``topic``."""
        return sum(c.msgcount for c in self._reader.connections if c.topic == topic)

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _messages(self, topics: list[str]) -> Iterator[tuple[str, Any]]:
        conns = [c for c in self._reader.connections if c.topic in topics]
        # A damaged bag (a record's length overwritten …) is one ArtifactError naming it.
        messages = guarded(self._reader.messages(connections=conns), self.path, "recording")
        for conn, _t, raw in messages:
            try:
                yield conn.topic, self._reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise ArtifactError(f"{self.path}: {conn.topic}: corrupt message ({exc})") from None

    def camera_info(self) -> tuple[CameraInfo, CameraInfo] | None:
        """The first CameraInfo of each camera, or None without the info topics."""
        t = self.topics
        if t.left_info is None or t.right_info is None:
            return None
        first: dict[str, CameraInfo] = {}
        for topic, msg in self._messages([t.left_info, t.right_info]):
            if topic in first:
                if len(first) == 2:
                    break
                continue
            d = np.zeros(5)
            given = np.asarray(msg.d if hasattr(msg, "d") else msg.D, float)[:5]
            d[: given.size] = given
            K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, float).reshape(3, 3)
            P = np.asarray(msg.p if hasattr(msg, "p") else msg.P, float).reshape(3, 4)
            first[topic] = CameraInfo(
                int(msg.width), int(msg.height), K, d, P, str(msg.header.frame_id)
            )
            if len(first) == 2:
                break
        if t.left_info not in first or t.right_info not in first:
            raise ArtifactError(f"{self.path}: no message on {t.left_info} or {t.right_info}")
        return first[t.left_info], first[t.right_info]

    def poses(self) -> list[RecordedPose]:
        """The ground-truth poses (empty without ``truth_pose``), by header stamp."""
        if self.topics.truth_pose is None:
            return []
        out = []
        for _topic, msg in self._messages([self.topics.truth_pose]):
            pose = msg.pose.pose if hasattr(msg.pose, "covariance") else msg.pose
            p, o = pose.position, pose.orientation
            out.append(
                RecordedPose(_stamp(msg), np.array([p.x, p.y, p.z]), np.array([o.w, o.x, o.y, o.z]))
            )
        return sorted(out, key=lambda r: r.stamp_ns)

    def pairs(self, max_skew_ns: int) -> Iterator[RecordedPair]:
        """Stereo pairs in time order: a left and a right image whose stamps differ by at
        most ``max_skew_ns``, each image used once; unpaired images are skipped."""
        t = self.topics
        pending: dict[str, list[tuple[int, np.ndarray]]] = {t.left: [], t.right: []}
        counts = {t.left: 0, t.right: 0}
        for topic, msg in self._messages([t.left, t.right]):
            n = counts[topic]
            counts[topic] += 1
            stamp = _stamp(msg)
            image = decode_mono8(msg, f"{self.path}: image {n} on {topic}")
            other = pending[t.right if topic == t.left else t.left]
            # The other side's images too old to pair with this one, or any later one.
            while other and other[0][0] < stamp - max_skew_ns:
                other.pop(0)
            if other and abs(other[0][0] - stamp) <= max_skew_ns:
                o_stamp, o_image = other.pop(0)
                left_stamp = stamp if topic == t.left else o_stamp
                pair = (image, o_image) if topic == t.left else (o_image, image)
                yield RecordedPair(left_stamp, *pair)
            else:
                pending[topic].append((stamp, image))


__all__ = [
    "CameraInfo",
    "RecordedPair",
    "RecordedPose",
    "Recording",
    "RecordingFormat",
    "StereoTopics",
    "decode_mono8",
    "recording_format",
]
