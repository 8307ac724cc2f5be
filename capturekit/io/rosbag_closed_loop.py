"""``closed_loop``: the rosbag2 folder of a closed-loop run (``replay``), from the
closed-loop table's rows and their truth.

Per control step: the truth and the navigation estimate of Σ_R2 in Σ_R1, the estimate's
tracking errors, the thrusters, the gyro, joint states and TF; the vision measurements
stamped at their image time, after the steps.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from capturekit.core.mission.tf_tree import StaticFrame
from capturekit.core.mission.truth import TruthTrajectory
from capturekit.core.spatial.frames import rotation_from_quat_wxyz
from capturekit.io.ros_messages import (
    FLOAT64_ARRAY,
    IMU,
    JOINT_STATE,
    POSE_STAMPED,
    POSE_WITH_COVARIANCE_STAMPED,
    TF_MESSAGE,
    TYPES,
    VECTOR3_STAMPED,
    WRENCH_STAMPED,
    header,
    imu_rates,
    pose_stamped,
    pose_with_covariance_stamped,
    transform_stamped,
    vector3,
)
from capturekit.io.rosbag import (
    TOPIC_CAPTURE_POSE,
    TOPIC_JOINTS,
    TOPIC_TARGET_POSE,
    BagWriter,
    open_bag,
    write_joints_and_tf,
    write_static_tf,
)

TOPIC_NAV_POSE = "/nav/target_pose"
TOPIC_VISION_POSE = "/vision/target_pose"
TOPIC_THRUST_WRENCH = "/thrusters/wrench"  # what the thrusters gave, mean over the step
TOPIC_THRUST_COMMAND = "/thrusters/command"  # the wrench asked of them
TOPIC_THRUSTER_ON_MS = "/thrusters/on_ms"  # each thruster's on-time in the step
TOPIC_NAV_ERROR_POSITION = "/nav/error/position"  # estimate − truth, m, R1 axes
TOPIC_NAV_ERROR_ATTITUDE = "/nav/error/attitude"  # rotation vector of R_est R_truthᵀ, deg
TOPIC_GYRO = "/imu/gyro"  # the rate gyro of the base (sensor_msgs/Imu, rates only)
TOPIC_WRIST_WRENCH = "/wrist/wrench"  # the wrist force/torque sensor, link 6's frame

Table = Mapping[str, np.ndarray]
Pose = tuple[np.ndarray, np.ndarray]


def _col3(table: Table, prefix: str, i: int) -> np.ndarray:
    return np.array([table[f"{prefix}_{c}"][i] for c in "xyz"], float)


def _pose_at(table: Table, prefix: str, i: int) -> Pose | None:
    """Row ``i``'s pose of ``prefix`` (position, quat_wxyz); None where not finite."""
    p = _col3(table, f"{prefix}_position", i)
    q = np.array([table[f"{prefix}_quat_{c}"][i] for c in "wxyz"], float)
    return (p, q) if np.all(np.isfinite(p)) and np.all(np.isfinite(q)) else None


def _add_topics(bag: BagWriter, gyro: bool, wrist: bool) -> None:
    bag.add(TOPIC_TARGET_POSE, POSE_STAMPED)
    bag.add(TOPIC_CAPTURE_POSE, POSE_STAMPED)
    bag.add(TOPIC_NAV_POSE, POSE_WITH_COVARIANCE_STAMPED)
    bag.add(TOPIC_VISION_POSE, POSE_WITH_COVARIANCE_STAMPED)
    bag.add(TOPIC_THRUST_WRENCH, WRENCH_STAMPED)
    bag.add(TOPIC_THRUST_COMMAND, WRENCH_STAMPED)
    bag.add(TOPIC_THRUSTER_ON_MS, FLOAT64_ARRAY)
    bag.add(TOPIC_NAV_ERROR_POSITION, VECTOR3_STAMPED)
    bag.add(TOPIC_NAV_ERROR_ATTITUDE, VECTOR3_STAMPED)
    if gyro:
        bag.add(TOPIC_GYRO, IMU)
    if wrist:
        bag.add(TOPIC_WRIST_WRENCH, WRENCH_STAMPED)
    bag.add(TOPIC_JOINTS, JOINT_STATE)
    bag.add("/tf", TF_MESSAGE)


def _write_truth_poses(bag: BagWriter, ns: int, table: Table, i: int) -> None:
    for topic, prefix in ((TOPIC_TARGET_POSE, "r1_r2"), (TOPIC_CAPTURE_POSE, "r1_cap")):
        pq_ = _pose_at(table, prefix, i)
        if pq_ is not None:
            bag.write(topic, ns, pose_stamped(ns, "r1", *pq_))


def _write_estimate(bag: BagWriter, ns: int, table: Table, i: int) -> Pose | None:
    """The navigation estimate of row ``i`` with its 1σ covariance, and its tracking
    errors; the estimate, or None where there is none."""
    est = _pose_at(table, "est_r1_r2", i)
    if est is not None:
        std = np.concatenate([_col3(table, "std_position", i), _col3(table, "std_attitude", i)])
        cov = np.diag(np.where(np.isfinite(std), std, 0.0) ** 2)
        bag.write(TOPIC_NAV_POSE, ns, pose_with_covariance_stamped(ns, "r1", *est, cov))
        for topic, name in (
            (TOPIC_NAV_ERROR_POSITION, "err_position"),
            (TOPIC_NAV_ERROR_ATTITUDE, "err_attitude"),
        ):
            msg = TYPES[VECTOR3_STAMPED](
                header=header(ns, "r1"), vector=vector3(_col3(table, name, i))
            )
            bag.write(topic, ns, msg)
    return est


def _vision_message(
    bag: BagWriter,
    table: Table,
    i: int,
    vision_covariance: Callable[[int, np.ndarray], np.ndarray] | None,
) -> tuple[int, Any] | None:
    """Row ``i``'s measurement, stamped with the image time (the measurement's validity):
    (stamp, message), or None where there is none."""
    meas = _pose_at(table, "meas_r1_r2", i)
    if meas is None:
        return None
    img_ns = bag.stamp(round(float(table["meas_time"][i]) * 1e9))
    T = np.eye(4)
    T[:3, :3] = rotation_from_quat_wxyz(meas[1]).as_matrix()
    T[:3, 3] = meas[0]
    R = np.zeros((6, 6)) if vision_covariance is None else vision_covariance(i, T)
    return img_ns, pose_with_covariance_stamped(img_ns, "r1", *meas, R)


def _write_wrist(bag: BagWriter, ns: int, table: Table, i: int) -> None:
    """Row ``i``'s wrist force/torque reading (where there is one) in link 6's frame."""
    force, torque = _col3(table, "wrist_force", i), _col3(table, "wrist_torque", i)
    if not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque))):
        return
    wrench = TYPES["geometry_msgs/msg/Wrench"](force=vector3(force), torque=vector3(torque))
    bag.write(
        TOPIC_WRIST_WRENCH, ns, TYPES[WRENCH_STAMPED](header=header(ns, "link6"), wrench=wrench)
    )


def _thruster_layout(n_thr: int) -> Any:
    return TYPES["std_msgs/msg/MultiArrayLayout"](
        dim=[TYPES["std_msgs/msg/MultiArrayDimension"](label="thruster", size=n_thr, stride=n_thr)],
        data_offset=0,
    )


def _write_thrusters(
    bag: BagWriter, ns: int, table: Table, i: int, layout: Any, n_thr: int
) -> None:
    """The thrusters' wrench and its command, and each thruster's on-time, of row ``i``."""
    for topic, kind in ((TOPIC_THRUST_WRENCH, "thrust"), (TOPIC_THRUST_COMMAND, "cmd")):
        wrench = TYPES["geometry_msgs/msg/Wrench"](
            force=vector3(_col3(table, f"{kind}_force", i)),
            torque=vector3(_col3(table, f"{kind}_torque", i)),
        )
        bag.write(topic, ns, TYPES[WRENCH_STAMPED](header=header(ns, "base"), wrench=wrench))
    on_ms = [float(table[f"thruster_on_ms_{k:02d}"][i]) for k in range(1, n_thr + 1)]
    bag.write(
        TOPIC_THRUSTER_ON_MS,
        ns,
        TYPES[FLOAT64_ARRAY](layout=layout, data=np.asarray(on_ms, dtype=float)),
    )


class ClosedLoopBagStream:
    """``closed_loop`` written as the loop runs (``open_closed_loop_bag``): the messages of
    ``write_closed_loop_bag``, one block of the table's rows at a time; the vision
    measurements, stamped at their image time, are written in stamp order at the end."""

    def __init__(
        self,
        bag: BagWriter,
        *,
        n_thrusters: int,
        gyro: bool,
        wrist: bool = False,
        gyro_variance_rad2_s2: float | None = None,
        descriptions: Mapping[str, str] | None = None,
    ) -> None:
        self._bag = bag
        self._n_thr, self._gyro, self._wrist = n_thrusters, gyro, wrist
        self._gyro_var = 0.0 if gyro_variance_rad2_s2 is None else float(gyro_variance_rad2_s2)
        self._descriptions = descriptions
        self._layout = _thruster_layout(n_thrusters)
        self._vision: list[tuple[int, bytes]] = []
        self._started = False
        _add_topics(bag, gyro, wrist)

    def _start(self, first_ns: int, static_frames: list[StaticFrame]) -> None:
        if not self._started:
            write_static_tf(self._bag, first_ns, static_frames, self._descriptions)
            self._started = True

    def write(
        self,
        truth: TruthTrajectory,
        table: Table,
        tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
        static_frames: list[StaticFrame],
        vision_covariance: Callable[[int, np.ndarray], np.ndarray] | None = None,
    ) -> None:
        """The next rows of the table, their truth and TF frames (one pose per row); the
        fixed frames and the robots' descriptions go with the first rows.
        ``vision_covariance(i, T)``: the R of these rows' measurement i
        (``write_closed_loop_bag``)."""
        bag = self._bag
        mission_ns = np.round(np.asarray(table["time"], float) * 1e9).astype(np.int64)
        if mission_ns.size:
            self._start(bag.stamp(int(mission_ns[0])), static_frames)
        for i, t_ns in enumerate(mission_ns.tolist()):
            ns = bag.stamp(t_ns)
            _write_truth_poses(bag, ns, table, i)
            est = _write_estimate(bag, ns, table, i)
            measured = _vision_message(bag, table, i, vision_covariance)
            if measured is not None:  # written in stamp order at the end, kept serialized
                self._vision.append((measured[0], bag.serialize(TOPIC_VISION_POSE, measured[1])))
            _write_thrusters(bag, ns, table, i, self._layout, self._n_thr)
            # The estimate as a frame beside the true r2, in the same /tf message.
            extra = [transform_stamped(ns, "r1", "r2_est", *est)] if est is not None else []
            if self._gyro:
                gyro_rate = _col3(table, "gyro_rate", i)
                bag.write(TOPIC_GYRO, ns, imu_rates(ns, "base", gyro_rate, self._gyro_var))
            if self._wrist:
                _write_wrist(bag, ns, table, i)
            write_joints_and_tf(bag, ns, truth, i, tf_frames, extra)

    def finish(self, static_frames: list[StaticFrame]) -> None:
        """The vision measurements, in stamp order (and the fixed frames, if no row came)."""
        self._start(self._bag.stamp(0), static_frames)
        for ns, data in sorted(self._vision, key=lambda v: v[0]):
            self._bag.write_serialized(TOPIC_VISION_POSE, ns, data)
        self._vision.clear()


@contextlib.contextmanager
def open_closed_loop_bag(
    path: Path,
    static_frames: list[StaticFrame],
    *,
    n_thrusters: int,
    gyro: bool,
    wrist: bool = False,
    gyro_variance_rad2_s2: float | None = None,
    epoch_ns: int = 0,
    descriptions: Mapping[str, str] | None = None,
) -> Iterator[ClosedLoopBagStream]:
    """A ``closed_loop`` bag written block by block (``ClosedLoopBagStream.write``),
    appearing at ``path`` when complete (``write_closed_loop_bag`` for the arguments)."""
    with open_bag(path, epoch_ns) as bag:
        stream = ClosedLoopBagStream(
            bag,
            n_thrusters=n_thrusters,
            gyro=gyro,
            wrist=wrist,
            gyro_variance_rad2_s2=gyro_variance_rad2_s2,
            descriptions=descriptions,
        )
        yield stream
        stream.finish(static_frames)


def write_closed_loop_bag(
    path: Path,
    truth: TruthTrajectory,
    table: Table,
    tf_frames: dict[str, tuple[str, np.ndarray, np.ndarray]],
    static_frames: list[StaticFrame],
    *,
    vision_covariance: Callable[[int, np.ndarray], np.ndarray] | None = None,
    gyro_variance_rad2_s2: float | None = None,
    epoch_ns: int = 0,
    descriptions: Mapping[str, str] | None = None,
) -> None:
    """``closed_loop``: truth, navigation estimate and vision poses of Σ_R2 in Σ_R1, the
    thrusters, joint states and TF (truth, and the estimate as ``r2_est``), from the
    closed-loop table's rows and their truth.

    ``/nav/target_pose`` and ``/vision/target_pose`` (stamped at the image time) are
    PoseWithCovarianceStamped: the filter's 1σ columns squared on the diagonal, and
    ``vision_covariance(i, T_r1_from_r2)`` (the filter's R of row i's measurement, its own
    covariance or the configured model's) for the measurements; without it
    the vision covariance is zero ("unknown" is not representable). The attitude block is in
    the filter's error coordinates (Σ_R2 axes). ``/imu/gyro`` carries the gyro's readings
    (table columns ``gyro_rate_*``) with ``gyro_variance_rad2_s2`` on the diagonal;
    ``/nav/error/position`` (m) and ``/nav/error/attitude`` (deg) the tracking errors of
    the estimate (``err_*``), for plots; ``/wrist/wrench`` (geometry_msgs/WrenchStamped,
    frame ``link6``) the wrist force/torque sensor's readings (``wrist_force_*``,
    ``wrist_torque_*``), where the run had one.
    """
    with open_closed_loop_bag(
        path,
        static_frames,
        n_thrusters=sum(1 for k in table if k.startswith("thruster_on_ms_")),
        gyro="gyro_rate_x" in table,
        wrist="wrist_force_x" in table and bool(np.isfinite(table["wrist_force_x"]).any()),
        gyro_variance_rad2_s2=gyro_variance_rad2_s2,
        epoch_ns=epoch_ns,
        descriptions=descriptions,
    ) as stream:
        stream.write(truth, table, tf_frames, static_frames, vision_covariance)
