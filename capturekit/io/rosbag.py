"""rosbag2 folders (MCAP storage) with standard ROS 2 messages, written with ``rosbags``.

Foxglove opens them directly; ``rosbags.rosbag2.Reader`` and evo (``evo_traj bag2``,
``evo_ape bag2``) read them. Stamps are the simulation time from t = 0.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from capturekit.core.mission.tf_tree import StaticFrame
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.errors import ArtifactError
from capturekit.io.atomic import atomic_path

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"

TOPIC_TARGET_POSE = "/truth/target_pose"
TOPIC_CAPTURE_POSE = "/truth/capture_pose"
TOPIC_JOINTS = "/truth/joint_states"
JOINT_NAMES = [f"joint{i}" for i in range(1, 7)]

_LATCHED = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.TRANSIENT_LOCAL,
    QosTime(0, 0),
    QosTime(0, 0),
    QosLiveliness.AUTOMATIC,
    QosTime(0, 0),
    False,
)


def _stamp(ns: int) -> Any:
    return _T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _header(ns: int, frame_id: str) -> Any:
    return _T["std_msgs/msg/Header"](stamp=_stamp(ns), frame_id=frame_id)


def _pose(p: np.ndarray, q_wxyz: np.ndarray) -> Any:
    return _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=_T["geometry_msgs/msg/Quaternion"](
            x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])
        ),
    )


def pose_stamped(ns: int, frame_id: str, p: np.ndarray, q_wxyz: np.ndarray) -> Any:
    return _T[POSE_STAMPED](header=_header(ns, frame_id), pose=_pose(p, q_wxyz))


def transform_stamped(ns: int, parent: str, child: str, p: np.ndarray, q_wxyz: np.ndarray) -> Any:
    return _T["geometry_msgs/msg/TransformStamped"](
        header=_header(ns, parent),
        child_frame_id=child,
        transform=_T["geometry_msgs/msg/Transform"](
            translation=_T["geometry_msgs/msg/Vector3"](
                x=float(p[0]), y=float(p[1]), z=float(p[2])
            ),
            rotation=_T["geometry_msgs/msg/Quaternion"](
                x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])
            ),
        ),
    )


class BagWriter:
    """Thin wrapper over rosbags' Writer that serialises typed messages by type name."""

    def __init__(self, writer: Writer):
        self._writer = writer
        self._connections: dict[str, Any] = {}

    def add(self, topic: str, msgtype: str, latched: bool = False) -> None:
        qos = (_LATCHED,) if latched else ()
        self._connections[topic] = (
            self._writer.add_connection(
                topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=qos
            ),
            msgtype,
        )

    def write(self, topic: str, ns: int, msg: Any) -> None:
        conn, msgtype = self._connections[topic]
        self._writer.write(conn, ns, TYPESTORE.serialize_cdr(msg, msgtype))


@contextlib.contextmanager
def open_bag(path: Path) -> Iterator[BagWriter]:
    """A streaming MCAP rosbag2 writer whose folder appears at ``path`` only when complete;
    an exception (or a kill) leaves any previous bag there untouched."""
    with atomic_path(path) as tmp:
        # rosbags names the storage file after the folder: write the bag under its final
        # name inside the staging folder, then lift its files up.
        inner = tmp / path.name
        tmp.mkdir()
        with Writer(inner, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            yield BagWriter(w)
        for f in inner.iterdir():
            f.replace(tmp / f.name)
        inner.rmdir()


def storage_file(path: Path) -> Path:
    """The MCAP file inside a bag folder. ``rosbags.highlevel.AnyReader`` takes any path
    ending in ``.bag`` for ROS 1, so open ``AnyReader([storage_file(bag)])`` instead."""
    return path / f"{path.name}.mcap"


def write_bag(path: Path, fill: Any) -> None:
    """Create an MCAP rosbag2 folder at ``path`` atomically; ``fill(BagWriter)`` writes it."""
    with open_bag(path) as bag:
        fill(bag)


def _write_static_tf(bag: BagWriter, ns: int, static_frames: list[StaticFrame]) -> None:
    """The latched ``/tf_static`` message of the fixed frames (added to ``bag`` first)."""
    bag.add("/tf_static", TF_MESSAGE, latched=True)
    bag.write(
        "/tf_static",
        ns,
        _T[TF_MESSAGE](
            transforms=[
                transform_stamped(ns, s.parent, s.child, s.position_xyz, s.quat_wxyz)
                for s in static_frames
            ]
        ),
    )


def _write_joints_and_tf(
    bag: BagWriter,
    topic_joints: str,
    ns: int,
    truth: TruthTrajectory,
    i: int,
    tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
) -> None:
    """Row ``i`` of the truth as a JointState on ``topic_joints`` and a ``/tf`` message."""
    bag.write(
        topic_joints,
        ns,
        _T[JOINT_STATE](
            header=_header(ns, ""),
            name=JOINT_NAMES,
            position=truth.joint_angles_rad[i].copy(),
            velocity=truth.joint_rates_rad_s[i].copy(),
            effort=truth.joint_torques_nm[i].copy(),
        ),
    )
    bag.write(
        "/tf",
        ns,
        _T[TF_MESSAGE](
            transforms=[
                transform_stamped(ns, parent, child, p[i], q[i])
                for child, (parent, p, q) in tf_frames.items()
            ]
        ),
    )


class TruthBagStream:
    """``truth.bag`` written as it goes (``open_truth_bag``): the messages of
    ``write_truth_bag``, one block of truth rows at a time."""

    def __init__(self, bag: BagWriter) -> None:
        self._bag = bag
        bag.add(TOPIC_TARGET_POSE, POSE_STAMPED)
        bag.add(TOPIC_CAPTURE_POSE, POSE_STAMPED)
        bag.add(TOPIC_JOINTS, JOINT_STATE)
        bag.add("/tf", TF_MESSAGE)
        self._started = False

    def write(
        self,
        truth: TruthTrajectory,
        tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
        static_frames: list[StaticFrame],
    ) -> None:
        """The rows of ``truth`` (the next block of the run) and their TF frames; the fixed
        frames are written with the first block."""
        bag = self._bag
        stamps = np.round(truth.time_s * 1e9).astype(np.int64)
        if not self._started:
            _write_static_tf(bag, int(stamps[0]), static_frames)
            self._started = True
        for i, ns in enumerate(stamps.tolist()):
            bag.write(
                TOPIC_TARGET_POSE,
                ns,
                pose_stamped(ns, "r1", truth.r1_r2_position_xyz[i], truth.r1_r2_quat_wxyz[i]),
            )
            bag.write(
                TOPIC_CAPTURE_POSE,
                ns,
                pose_stamped(ns, "r1", truth.r1_cap_position_xyz[i], truth.r1_cap_quat_wxyz[i]),
            )
            _write_joints_and_tf(bag, TOPIC_JOINTS, ns, truth, i, tf_frames)


@contextlib.contextmanager
def open_truth_bag(path: Path) -> Iterator[TruthBagStream]:
    """A ``truth.bag`` written block by block, appearing at ``path`` when complete."""
    with open_bag(path) as bag:
        yield TruthBagStream(bag)


def write_truth_bag(
    path: Path,
    truth: TruthTrajectory,
    tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
    static_frames: list[StaticFrame],
) -> None:
    """``truth.bag``: R1→R2 and R1→Cap poses, joint states and the TF tree per control step.

    ``tf_frames`` maps a child frame to (parent, positions (n, 3), quats_wxyz (n, 4)).
    """
    with open_truth_bag(path) as stream:
        stream.write(truth, tf_frames, static_frames)


def write_closed_loop_bag(
    path: Path,
    truth: TruthTrajectory,
    table: Mapping[str, np.ndarray],
    tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
    static_frames: list[StaticFrame],
) -> None:
    """``closed_loop.bag``: truth, navigation estimate and vision poses of Σ_R2 in Σ_R1
    (``/truth/target_pose``, ``/nav/target_pose``, ``/vision/target_pose`` stamped at the
    image time), joint states and TF, from the closed-loop table's rows and their truth."""
    stamps = np.round(np.asarray(table["time"], float) * 1e9).astype(np.int64)

    def pose_at(prefix: str, i: int) -> tuple[np.ndarray, np.ndarray] | None:
        p = np.array([table[f"{prefix}_position_{c}"][i] for c in "xyz"], float)
        q = np.array([table[f"{prefix}_quat_{c}"][i] for c in "wxyz"], float)
        return (p, q) if np.all(np.isfinite(p)) and np.all(np.isfinite(q)) else None

    def fill(bag: BagWriter) -> None:
        for topic in ("/truth/target_pose", "/nav/target_pose", "/vision/target_pose"):
            bag.add(topic, POSE_STAMPED)
        bag.add("/joint_states", JOINT_STATE)
        bag.add("/tf", TF_MESSAGE)
        _write_static_tf(bag, int(stamps[0]) if stamps.size else 0, static_frames)
        vision: list[tuple[int, Any]] = []
        for i, ns in enumerate(stamps.tolist()):
            for topic, prefix in (
                ("/truth/target_pose", "r1_r2"),
                ("/nav/target_pose", "est_r1_r2"),
            ):
                pq_ = pose_at(prefix, i)
                if pq_ is not None:
                    bag.write(topic, ns, pose_stamped(ns, "r1", *pq_))
            meas = pose_at("meas_r1_r2", i)
            if meas is not None:
                # Stamped with the image time (the measurement's validity), written in
                # stamp order after the loop.
                img_ns = round(float(table["meas_time"][i]) * 1e9)
                vision.append((img_ns, pose_stamped(img_ns, "r1", *meas)))
            _write_joints_and_tf(bag, "/joint_states", ns, truth, i, tf_frames)
        for ns, msg in sorted(vision, key=lambda v: v[0]):
            bag.write("/vision/target_pose", ns, msg)

    write_bag(path, fill)


@dataclass(frozen=True)
class PoseSeries:
    """Poses of one PoseStamped topic: stamps (n,), positions (n, 3), quats_wxyz (n, 4)."""

    stamps_ns: np.ndarray
    frame_id: str
    positions_xyz: np.ndarray
    quats_wxyz: np.ndarray


def _messages(path: Path, topic: str) -> Iterator[tuple[int, Any]]:
    if not path.is_dir():
        raise ArtifactError(f"{path}: rosbag2 folder not found")
    try:
        # rosbag2's own Reader: AnyReader takes any path ending in ".bag" for ROS 1.
        with Reader(path) as reader:
            conns = [c for c in reader.connections if c.topic == topic]
            if not conns:
                raise ArtifactError(f"{path}: no topic {topic}")
            for conn, ns, raw in reader.messages(connections=conns):
                yield ns, TYPESTORE.deserialize_cdr(raw, conn.msgtype)
    except ArtifactError:
        raise
    except Exception as exc:  # rosbags raises several unrelated types for a broken bag
        raise ArtifactError(f"{path}: unreadable rosbag2 ({exc})") from None


def read_pose_series(path: Path, topic: str) -> PoseSeries:
    """All poses of a PoseStamped topic, by header stamp."""
    stamps, pos, quat, frame = [], [], [], ""
    for _ns, msg in _messages(path, topic):
        h, p, o = msg.header, msg.pose.position, msg.pose.orientation
        stamps.append(h.stamp.sec * 1_000_000_000 + h.stamp.nanosec)
        frame = h.frame_id
        pos.append((p.x, p.y, p.z))
        quat.append((o.w, o.x, o.y, o.z))
    return PoseSeries(np.asarray(stamps, np.int64), frame, np.asarray(pos), np.asarray(quat))


def read_joint_states(path: Path, topic: str = TOPIC_JOINTS) -> tuple[np.ndarray, np.ndarray]:
    """(stamps_ns (n,), positions (n, 6)) of a JointState topic."""
    stamps, pos = [], []
    for _ns, msg in _messages(path, topic):
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        pos.append(np.asarray(msg.position, dtype=float))
    return np.asarray(stamps, np.int64), np.asarray(pos)


# ---- camera images -----------------------------------------------------------------
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
STEREO_TOPICS = {
    "left": ("/camera/left/image_raw", "/camera/left/camera_info"),
    "right": ("/camera/right/image_raw", "/camera/right/camera_info"),
}


def image_message(ns: int, frame_id: str, image: np.ndarray) -> Any:
    """sensor_msgs/Image, mono8, of a (height, width) uint8 array."""
    h, w = image.shape
    return _T[IMAGE](
        header=_header(ns, frame_id),
        height=h,
        width=w,
        encoding="mono8",
        is_bigendian=0,
        step=w,
        data=np.ascontiguousarray(image).reshape(-1),
    )


def camera_info_message(
    ns: int, frame_id: str, width: int, height: int, K: np.ndarray, P: np.ndarray
) -> Any:
    """sensor_msgs/CameraInfo of an undistorted pinhole camera (plumb_bob, D = 0)."""
    roi = _T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    return _T[CAMERA_INFO](
        header=_header(ns, frame_id),
        height=height,
        width=width,
        distortion_model="plumb_bob",
        d=np.zeros(5),
        k=np.asarray(K, float).reshape(-1),
        r=np.eye(3).reshape(-1),
        p=np.asarray(P, float).reshape(-1),
        binning_x=0,
        binning_y=0,
        roi=roi,
    )


def add_stereo_topics(bag: BagWriter) -> None:
    for image_topic, info_topic in STEREO_TOPICS.values():
        bag.add(image_topic, IMAGE)
        bag.add(info_topic, CAMERA_INFO)


@dataclass(frozen=True)
class StereoFrame:
    """One stereo pair from an images bag: index in the bag, stamp, two mono8 images."""

    index: int
    stamp_ns: int
    left: np.ndarray
    right: np.ndarray

    @property
    def time_s(self) -> float:
        return self.stamp_ns * 1e-9


def _decode_image(path: Path, topic: str, index: int, msg: Any) -> np.ndarray:
    where = f"{path}: frame {index} on {topic}"
    if msg.encoding != "mono8":
        raise ArtifactError(f"{where}: expected mono8, got encoding {msg.encoding!r}")
    data = np.asarray(msg.data, dtype=np.uint8)
    if msg.step != msg.width or data.size != msg.height * msg.width:
        raise ArtifactError(
            f"{where}: corrupt image ({data.size} bytes for {msg.width}×{msg.height}, "
            f"step {msg.step})"
        )
    return data.reshape(msg.height, msg.width)


def read_stereo_frames(path: Path) -> Iterator[StereoFrame]:
    """Stereo pairs of an images bag, in time order, paired by header stamp; streamed.

    A pair whose other half never comes is skipped; a corrupt image is an ArtifactError
    naming the frame.
    """
    left_topic, right_topic = STEREO_TOPICS["left"][0], STEREO_TOPICS["right"][0]
    pending: dict[int, dict[str, np.ndarray]] = {}
    counts = {left_topic: 0, right_topic: 0}
    index = 0
    if not path.is_dir():
        raise ArtifactError(f"{path}: rosbag2 folder not found")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:
        raise ArtifactError(f"{path}: unreadable rosbag2 ({exc})") from None
    try:
        conns = [c for c in reader.connections if c.topic in counts]
        if len(conns) < 2:
            raise ArtifactError(f"{path}: no stereo image topics {left_topic}, {right_topic}")
        for conn, _ns, raw in reader.messages(connections=conns):
            n = counts[conn.topic]
            counts[conn.topic] += 1
            try:
                msg: Any = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            except Exception as exc:
                raise ArtifactError(
                    f"{path}: frame {n} on {conn.topic}: corrupt message ({exc})"
                ) from None
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            side = "left" if conn.topic == left_topic else "right"
            slot = pending.setdefault(stamp, {})
            slot[side] = _decode_image(path, conn.topic, n, msg)
            if len(slot) == 2:
                del pending[stamp]
                # Older unmatched halves can no longer be paired: messages come in time order.
                for old in [s for s in pending if s < stamp]:
                    del pending[old]
                yield StereoFrame(index, stamp, slot["left"], slot["right"])
                index += 1
    finally:
        reader.close()
