"""rosbag2 folders (MCAP storage) with standard ROS 2 messages, written with ``rosbags``.

A bag is a folder named after it (``truth/``), holding ``truth_0.mcap`` and
``metadata.yaml``: rosbag2's own layout, which Foxglove, ``rosbags.highlevel.AnyReader``,
``rosbags.rosbag2.Reader``, evo (``evo_traj bag2``) and the ``mcap`` library open as they
are. Stamps are the scenario's epoch (``simulation.epoch_utc``) plus mission time; the
epoch is also in ``metadata.yaml``'s ``custom_data`` (``capturekit.epoch_ns``), which the
readers here subtract to give mission time back.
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

from capturekit.core.mission.tf_tree import StaticFrame
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.errors import ArtifactError
from capturekit.io.atomic import atomic_path
from capturekit.io.ros_messages import (
    CAMERA_INFO,
    IMAGE,
    JOINT_STATE,
    POSE_STAMPED,
    STRING,
    TF_MESSAGE,
    TYPES,
    TYPESTORE,
    header,
    pose_stamped,
    transform_stamped,
)

TOPIC_TARGET_POSE = "/truth/target_pose"
TOPIC_CAPTURE_POSE = "/truth/capture_pose"
TOPIC_JOINTS = "/joint_states"
TOPIC_ROBOT_DESCRIPTION = "/robot_description"  # the chaser's URDF (latched)
TOPIC_TARGET_DESCRIPTION = "/target_description"  # the target's URDF (latched)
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


EPOCH_KEY = "capturekit.epoch_ns"
"""``custom_data`` key of ``metadata.yaml``: the stamp of mission time 0, in ns."""


class BagWriter:
    """Thin wrapper over rosbags' Writer that serialises typed messages by type name.

    ``stamp(mission_ns)`` is the ROS time of a mission time: the bag's epoch added.
    """

    def __init__(self, writer: Writer, epoch_ns: int = 0):
        self._writer = writer
        self._connections: dict[str, Any] = {}
        self.epoch_ns = int(epoch_ns)

    def stamp(self, mission_ns: int) -> int:
        """The bag stamp (ns since 1970) of a mission time in ns."""
        return self.epoch_ns + int(mission_ns)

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

    def serialize(self, topic: str, msg: Any) -> bytes:
        """``msg`` as ``write`` stores it on ``topic`` (CDR): a writer that holds messages
        back holds these few bytes, not the message objects."""
        return bytes(TYPESTORE.serialize_cdr(msg, self._connections[topic][1]))

    def write_serialized(self, topic: str, ns: int, data: bytes) -> None:
        """A message ``serialize`` gave, written on ``topic`` at ``ns``."""
        self._writer.write(self._connections[topic][0], ns, data)


@contextlib.contextmanager
def open_bag(path: Path, epoch_ns: int = 0) -> Iterator[BagWriter]:
    """A streaming MCAP rosbag2 writer whose folder appears at ``path`` only when complete;
    an exception (or a kill) leaves any previous bag there untouched. ``epoch_ns`` is the
    stamp of mission time 0, recorded in ``metadata.yaml``'s ``custom_data``."""
    with atomic_path(path) as tmp:
        # rosbags names the storage file after the folder it writes: write the bag as
        # ``NAME_0`` inside the staging folder (giving rosbag2's ``NAME_0.mcap``, listed so
        # in metadata.yaml), then lift its files up.
        inner = tmp / f"{path.name}_0"
        tmp.mkdir()
        with Writer(inner, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            w.set_custom_data(EPOCH_KEY, str(int(epoch_ns)))
            yield BagWriter(w, epoch_ns)
        for f in inner.iterdir():
            f.replace(tmp / f.name)
        inner.rmdir()


def storage_file(path: Path) -> Path:
    """The MCAP file inside a bag folder (``NAME/NAME_0.mcap``)."""
    return path / f"{path.name}_0.mcap"


def bag_epoch_ns(path: Path) -> int:
    """The stamp of mission time 0 of a bag folder: its ``custom_data`` epoch, 0 without
    (a bag from elsewhere: its stamps are taken as they are)."""
    from ruamel.yaml import YAML  # rosbags' own YAML reader

    try:
        meta = YAML(typ="safe").load((path / "metadata.yaml").read_text())
        custom = meta["rosbag2_bagfile_information"].get("custom_data") or {}
        return int(custom.get(EPOCH_KEY, 0))
    except (OSError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ArtifactError(f"{path}/metadata.yaml: no readable {EPOCH_KEY} ({exc})") from None


def write_bag(path: Path, fill: Any, epoch_ns: int = 0) -> None:
    """Create an MCAP rosbag2 folder at ``path`` atomically; ``fill(BagWriter)`` writes it."""
    with open_bag(path, epoch_ns) as bag:
        fill(bag)


def write_static_tf(
    bag: BagWriter,
    ns: int,
    static_frames: list[StaticFrame],
    descriptions: Mapping[str, str] | None,
) -> None:
    """The latched ``/tf_static`` message of the fixed frames and the latched URDF
    documents of ``descriptions`` (topic → URDF: ``/robot_description`` …)."""
    bag.add("/tf_static", TF_MESSAGE, latched=True)
    bag.write(
        "/tf_static",
        ns,
        TYPES[TF_MESSAGE](
            transforms=[
                transform_stamped(ns, s.parent, s.child, s.position_xyz, s.quat_wxyz)
                for s in static_frames
            ]
        ),
    )
    for topic, urdf in (descriptions or {}).items():
        bag.add(topic, STRING, latched=True)
        bag.write(topic, ns, TYPES[STRING](data=urdf))


def write_frames_tf(
    bag: BagWriter,
    ns: int,
    tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
    i: int,
    extra: list[Any] | None = None,
) -> None:
    """Row ``i`` of the moving frames, and the TransformStamped of ``extra``, as one
    ``/tf`` message."""
    transforms = [
        transform_stamped(ns, parent, child, p[i], q[i])
        for child, (parent, p, q) in tf_frames.items()
    ]
    bag.write("/tf", ns, TYPES[TF_MESSAGE](transforms=transforms + (extra or [])))


def write_joints_and_tf(
    bag: BagWriter,
    ns: int,
    truth: TruthTrajectory,
    i: int,
    tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
    extra_tf: list[Any] | None = None,
) -> None:
    """Row ``i`` of the truth as a JointState on ``/joint_states`` and a ``/tf`` message."""
    bag.write(
        TOPIC_JOINTS,
        ns,
        TYPES[JOINT_STATE](
            header=header(ns, ""),
            name=JOINT_NAMES,
            position=truth.joint_angles_rad[i].copy(),
            velocity=truth.joint_rates_rad_s[i].copy(),
            effort=truth.joint_torques_nm[i].copy(),
        ),
    )
    write_frames_tf(bag, ns, tf_frames, i, extra_tf)


def add_frames_topics(
    bag: BagWriter,
    ns: int,
    static_frames: list[StaticFrame],
    descriptions: Mapping[str, str] | None = None,
) -> None:
    """``/tf`` and the latched ``/tf_static`` of a bag without joint states (images.bag)."""
    bag.add("/tf", TF_MESSAGE)
    write_static_tf(bag, ns, static_frames, descriptions)


class TruthBagStream:
    """``truth.bag`` written as it goes (``open_truth_bag``): the messages of
    ``write_truth_bag``, one block of truth rows at a time."""

    def __init__(self, bag: BagWriter, descriptions: Mapping[str, str] | None = None) -> None:
        self._bag = bag
        self._descriptions = descriptions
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
        frames and the robots' descriptions are written with the first block."""
        bag = self._bag
        mission_ns = np.round(truth.time_s * 1e9).astype(np.int64)
        if not self._started:
            first = bag.stamp(int(mission_ns[0]))
            write_static_tf(bag, first, static_frames, self._descriptions)
            self._started = True
        for i, t_ns in enumerate(mission_ns.tolist()):
            ns = bag.stamp(t_ns)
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
            write_joints_and_tf(bag, ns, truth, i, tf_frames)


@contextlib.contextmanager
def open_truth_bag(
    path: Path, *, epoch_ns: int = 0, descriptions: Mapping[str, str] | None = None
) -> Iterator[TruthBagStream]:
    """A ``truth.bag`` written block by block, appearing at ``path`` when complete; stamps
    are ``epoch_ns`` plus mission time, ``descriptions`` the robots' URDF
    (``/robot_description`` …)."""
    with open_bag(path, epoch_ns) as bag:
        yield TruthBagStream(bag, descriptions)


def write_truth_bag(
    path: Path,
    truth: TruthTrajectory,
    tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
    static_frames: list[StaticFrame],
    *,
    epoch_ns: int = 0,
    descriptions: Mapping[str, str] | None = None,
) -> None:
    """``truth``: R1→R2 and R1→Cap poses, joint states and the TF tree per control step,
    the robots' URDF (``descriptions``: ``/robot_description`` …).

    ``tf_frames`` maps a child frame to (parent, positions (n, 3), quats_wxyz (n, 4)).
    """
    with open_truth_bag(path, epoch_ns=epoch_ns, descriptions=descriptions) as stream:
        stream.write(truth, tf_frames, static_frames)


@dataclass(frozen=True)
class PoseSeries:
    """Poses of one pose topic: header stamps (n,) in ns since 1970, positions (n, 3),
    quats_wxyz (n, 4); ``epoch_ns`` is the bag's stamp of mission time 0."""

    stamps_ns: np.ndarray
    frame_id: str
    positions_xyz: np.ndarray
    quats_wxyz: np.ndarray
    epoch_ns: int = 0

    @property
    def mission_time_s(self) -> np.ndarray:
        """Mission time of each pose (stamp − epoch), in s."""
        return (self.stamps_ns - self.epoch_ns) * 1e-9


def _open_reader(path: Path) -> Reader:
    if not path.is_dir():
        raise ArtifactError(f"{path}: rosbag2 folder not found")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for a broken bag
        raise ArtifactError(f"{path}: unreadable rosbag2 ({exc})") from None
    return reader


def _messages(path: Path, topic: str, epoch: list[int] | None = None) -> Iterator[tuple[int, Any]]:
    reader = _open_reader(path)
    try:
        if epoch is not None:
            epoch.append(bag_epoch_ns(path))
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise ArtifactError(f"{path}: no topic {topic}")
        for conn, ns, raw in reader.messages(connections=conns):
            yield ns, TYPESTORE.deserialize_cdr(raw, conn.msgtype)
    except ArtifactError:
        raise
    except Exception as exc:  # rosbags raises several unrelated types for a broken bag
        raise ArtifactError(f"{path}: unreadable rosbag2 ({exc})") from None
    finally:
        reader.close()


def read_pose_series(path: Path, topic: str) -> PoseSeries:
    """All poses of a PoseStamped or PoseWithCovarianceStamped topic, by header stamp."""
    stamps, pos, quat, frame = [], [], [], ""
    epoch: list[int] = []
    for _ns, msg in _messages(path, topic, epoch):
        h = msg.header
        pose = msg.pose.pose if hasattr(msg.pose, "covariance") else msg.pose
        p, o = pose.position, pose.orientation
        stamps.append(h.stamp.sec * 1_000_000_000 + h.stamp.nanosec)
        frame = h.frame_id
        pos.append((p.x, p.y, p.z))
        quat.append((o.w, o.x, o.y, o.z))
    return PoseSeries(
        np.asarray(stamps, np.int64),
        frame,
        np.asarray(pos).reshape(-1, 3),
        np.asarray(quat).reshape(-1, 4),
        epoch[0] if epoch else 0,
    )


def read_joint_states(path: Path, topic: str = TOPIC_JOINTS) -> tuple[np.ndarray, np.ndarray]:
    """(header stamps_ns (n,), positions (n, 6)) of a JointState topic."""
    stamps, pos = [], []
    for _ns, msg in _messages(path, topic):
        stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        pos.append(np.asarray(msg.position, dtype=float))
    return np.asarray(stamps, np.int64), np.asarray(pos)


# ---- camera images -----------------------------------------------------------------
STEREO_TOPICS = {
    "left": ("/camera/left/image_raw", "/camera/left/camera_info"),
    "right": ("/camera/right/image_raw", "/camera/right/camera_info"),
}


def add_stereo_topics(bag: BagWriter) -> None:
    for image_topic, info_topic in STEREO_TOPICS.values():
        bag.add(image_topic, IMAGE)
        bag.add(info_topic, CAMERA_INFO)


@dataclass(frozen=True)
class StereoFrame:
    """One stereo pair from an images bag: index in the bag, mission time in ns (header
    stamp minus the bag's epoch), two mono8 images."""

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
    Their ``stamp_ns`` is mission time (``frames.parquet``'s ``stamp_ns``).

    A pair whose other half never comes is skipped; a corrupt image is an ArtifactError
    naming the frame.
    """
    left_topic, right_topic = STEREO_TOPICS["left"][0], STEREO_TOPICS["right"][0]
    pending: dict[int, dict[str, np.ndarray]] = {}
    counts = {left_topic: 0, right_topic: 0}
    index = 0
    reader = _open_reader(path)
    try:
        epoch_ns = bag_epoch_ns(path)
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
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec - epoch_ns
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
