"""Standard ROS 2 messages (Humble type store) built from capturekit's arrays.

Quaternions come in capturekit's scalar-first order (``quat_wxyz``) and leave as ROS's
(x, y, z, w) fields; stamps are ns since 1970. ``io.rosbag`` writes these messages to
rosbag2 folders.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
TYPES = TYPESTORE.types
"""The message classes by type name (``TYPES[POSE_STAMPED](...)``)."""
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
WRENCH_STAMPED = "geometry_msgs/msg/WrenchStamped"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
IMU = "sensor_msgs/msg/Imu"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"

_T = TYPES


def _stamp(ns: int) -> Any:
    return _T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns: int, frame_id: str) -> Any:
    """std_msgs/Header of a stamp in ns."""
    return _T["std_msgs/msg/Header"](stamp=_stamp(ns), frame_id=frame_id)


def vector3(v: np.ndarray) -> Any:
    """geometry_msgs/Vector3 of a 3-vector."""
    return _T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _pose(p: np.ndarray, q_wxyz: np.ndarray) -> Any:
    return _T["geometry_msgs/msg/Pose"](
        position=_T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=_T["geometry_msgs/msg/Quaternion"](
            x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])
        ),
    )


def pose_stamped(ns: int, frame_id: str, p: np.ndarray, q_wxyz: np.ndarray) -> Any:
    return _T[POSE_STAMPED](header=header(ns, frame_id), pose=_pose(p, q_wxyz))


def transform_stamped(ns: int, parent: str, child: str, p: np.ndarray, q_wxyz: np.ndarray) -> Any:
    return _T["geometry_msgs/msg/TransformStamped"](
        header=header(ns, parent),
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


def pose_with_covariance_stamped(
    ns: int, frame_id: str, p: np.ndarray, q_wxyz: np.ndarray, covariance_6x6: np.ndarray
) -> Any:
    """geometry_msgs/PoseWithCovarianceStamped; ``covariance_6x6`` over (x, y, z, rx, ry, rz)."""
    return _T[POSE_WITH_COVARIANCE_STAMPED](
        header=header(ns, frame_id),
        pose=_T["geometry_msgs/msg/PoseWithCovariance"](
            pose=_pose(p, q_wxyz),
            covariance=np.ascontiguousarray(covariance_6x6, dtype=float).reshape(36),
        ),
    )


def imu_rates(ns: int, frame_id: str, rate_xyz: np.ndarray, variance: float) -> Any:
    """sensor_msgs/Imu of a rate gyro: angular velocity only (REP 145: orientation and
    acceleration marked unknown with covariance[0] = -1)."""
    unknown = np.zeros(9)
    unknown[0] = -1.0
    return _T[IMU](
        header=header(ns, frame_id),
        orientation=_T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=unknown.copy(),
        angular_velocity=vector3(rate_xyz),
        angular_velocity_covariance=(np.eye(3) * variance).reshape(9),
        linear_acceleration=vector3(np.zeros(3)),
        linear_acceleration_covariance=unknown.copy(),
    )


def image_message(ns: int, frame_id: str, image: np.ndarray) -> Any:
    """sensor_msgs/Image, mono8, of a (height, width) uint8 array."""
    h, w = image.shape
    return _T[IMAGE](
        header=header(ns, frame_id),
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
        header=header(ns, frame_id),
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
