"""Pinhole camera geometry: intrinsics from the field of view, mounts, projection.

Optical frame: x right, y down, z along the line of sight (OpenCV's convention); pixel
(0, 0) is the centre of the top-left pixel. The optional lens distortion is OpenCV's
radial-tangential model (k1, k2, p1, p2, k3), applied to normalized image coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from capturekit.core.config.scenario import CameraMount, CamerasConfig
from capturekit.core.spatial.frames import FloatArray, rotation_from_euler_zyx_deg, transform


@dataclass(frozen=True)
class PinholeCamera:
    width_px: int
    height_px: int
    fov_deg: float  # horizontal
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)  # k1, k2, p1, p2, k3

    @classmethod
    def from_config(cls, cams: CamerasConfig) -> PinholeCamera:
        return cls(cams.width_px, cams.height_px, cams.fov_deg, tuple(cams.distortion))

    @property
    def distorted(self) -> bool:
        return any(k != 0.0 for k in self.distortion)

    @property
    def focal_px(self) -> float:
        return 0.5 * self.width_px / float(np.tan(np.radians(self.fov_deg) / 2.0))

    @property
    def K(self) -> FloatArray:
        """3×3 intrinsic matrix (square pixels, principal point at the image centre)."""
        f = self.focal_px
        return np.array(
            [
                [f, 0.0, (self.width_px - 1) / 2.0],
                [0.0, f, (self.height_px - 1) / 2.0],
                [0.0, 0.0, 1.0],
            ]
        )

    def in_view(self, points_cam_xyz: ArrayLike, margin_m: float = 0.0) -> np.ndarray:
        """Which points (n, 3) in the optical frame can be seen, with a clearance margin."""
        p = np.atleast_2d(np.asarray(points_cam_xyz, dtype=float))
        half_w = np.arctan(0.5 * self.width_px / self.focal_px)
        half_h = np.arctan(0.5 * self.height_px / self.focal_px)
        # Distance of each point inside each side plane of the frustum (positive = inside).
        inside = [p[:, 2]]
        for half, axis in ((half_w, 0), (half_h, 1)):
            c, s = np.cos(half), np.sin(half)
            inside += [s * p[:, 2] - c * p[:, axis], s * p[:, 2] + c * p[:, axis]]
        return np.asarray(np.min(np.vstack(inside), axis=0) > -margin_m)


def T_parent_from_camera(mount: CameraMount) -> FloatArray:
    """Pose of a camera's optical frame in its mount frame (Σ_R1 or Σ_E)."""
    return transform(rotation_from_euler_zyx_deg(mount.attitude_deg).as_matrix(), mount.position)


def projection_matrix(K: ArrayLike, T_world_from_camera: ArrayLike) -> FloatArray:
    """3×4 C = K [R | t] mapping homogeneous points of frame W to pixels (Eq. 6)."""
    T_cam_from_world = np.linalg.inv(np.asarray(T_world_from_camera, dtype=float))
    return np.asarray(K, dtype=float) @ T_cam_from_world[:3, :]


def normalized_projection(C: ArrayLike) -> FloatArray:
    """The paper's form of a projection matrix (Eqs. 7–8): scaled so that C[0, 0] = 1."""
    C = np.asarray(C, dtype=float)
    return C / C[0, 0]


def project(C: ArrayLike, points_xyz: ArrayLike) -> FloatArray:
    """Pixels (n, 2) of points (n, 3) under a 3×4 projection matrix."""
    P = np.atleast_2d(np.asarray(points_xyz, dtype=float))
    h = np.hstack([P, np.ones((P.shape[0], 1))]) @ np.asarray(C, dtype=float).T
    return h[:, :2] / h[:, 2:3]


def distort_pixels(K: ArrayLike, dist: ArrayLike, uv: ArrayLike) -> FloatArray:
    """Pixels (n, 2) of the ideal pinhole pixels ``uv`` (n, 2) through the lens distortion
    ``dist`` = (k1, k2, p1, p2, k3) (OpenCV's model; what cv2.projectPoints applies)."""
    K = np.asarray(K, dtype=float)
    k1, k2, p1, p2, k3 = np.asarray(dist, dtype=float)
    p = np.atleast_2d(np.asarray(uv, dtype=float))
    x = (p[:, 0] - K[0, 2]) / K[0, 0]
    y = (p[:, 1] - K[1, 2]) / K[1, 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.column_stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]])
