"""Pinhole camera model and view poses, in Drake's conventions.

Camera frame C: +z forward (optical axis), +x right, +y down, as Drake's RgbdSensor.
Pixel (u, v) has its centre at integer coordinates; the principal point is
((w - 1) / 2, (h - 1) / 2), which is what ``pydrake.systems.sensors.CameraInfo(w, h,
fov_y)`` uses.  Depth images hold z in C (metres); 0 and +inf mean "no return".

A *view* is a camera position p_WC with a yaw (heading of the optical axis about world z,
radians, 0 along +x) and a pitch (elevation of the optical axis, radians, positive looks
up).  ``view_pose`` turns it into X_WC as a 4 x 4 homogeneous matrix.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass(frozen=True)
class CameraModel:
    """Intrinsics of a pinhole camera with square pixels."""

    width: int = 400
    height: int = 400
    fov_y: float = math.radians(67.38)  # vertical field of view, radians

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width} x {self.height}")
        if not 0 < self.fov_y < math.pi:
            raise ValueError(f"camera fov_y must be in (0, pi) radians, got {self.fov_y}")

    @property
    def focal(self) -> float:
        """Focal length in pixels (fx = fy)."""
        return 0.5 * self.height / math.tan(0.5 * self.fov_y)

    @property
    def cx(self) -> float:
        return 0.5 * self.width - 0.5

    @property
    def cy(self) -> float:
        return 0.5 * self.height - 0.5

    @property
    def K(self) -> np.ndarray:
        f = self.focal
        return np.array([[f, 0.0, self.cx], [0.0, f, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: float) -> "CameraModel":
        """The same field of view at another resolution (for fast tests)."""
        return CameraModel(max(1, round(self.width * factor)), max(1, round(self.height * factor)),
                           self.fov_y)

    def project(self, p_C: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) of points (..., 3) in the camera frame."""
        p = np.asarray(p_C, float)
        return np.stack([self.focal * p[..., 0] / p[..., 2] + self.cx,
                         self.focal * p[..., 1] / p[..., 2] + self.cy], axis=-1)

    def pixel_rays(self, u: np.ndarray | None = None, v: np.ndarray | None = None) -> np.ndarray:
        """Ray directions in C with unit z (so ``depth * ray`` is the point), shape (..., 3).

        With no arguments, one ray per pixel, shape (height, width, 3).
        """
        if u is None or v is None:
            v, u = np.mgrid[0:self.height, 0:self.width].astype(float)
        u = np.asarray(u, float)
        v = np.asarray(v, float)
        return np.stack([(u - self.cx) / self.focal, (v - self.cy) / self.focal,
                         np.ones_like(u)], axis=-1)


def view_rotation(yaw: float, pitch: float) -> np.ndarray:
    """R_WC for a camera looking along (yaw, pitch) with no roll (x_C horizontal)."""
    cp, sp, cy, sy = math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    z = np.array([cp * cy, cp * sy, sp])
    x = np.array([sy, -cy, 0.0])
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def view_pose(p_WC, yaw: float, pitch: float) -> np.ndarray:
    """X_WC (4 x 4) of a view."""
    X = np.eye(4)
    X[:3, :3] = view_rotation(yaw, pitch)
    X[:3, 3] = np.asarray(p_WC, float)
    return X


def view_poses(positions, yaws, pitches) -> np.ndarray:
    """X_WC (N, 4, 4) of N views: ``view_pose`` of each, in one batch."""
    p = np.asarray(positions, float).reshape(-1, 3)
    yaw = np.asarray(yaws, float).reshape(-1)
    pitch = np.asarray(pitches, float).reshape(-1)
    cp, sp, cy, sy = np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    z = np.stack([cp * cy, cp * sy, sp], axis=1)
    x = np.stack([sy, -cy, np.zeros_like(sy)], axis=1)
    X = np.tile(np.eye(4), (len(p), 1, 1))
    X[:, :3, :3] = np.stack([x, np.cross(z, x), z], axis=2)
    X[:, :3, 3] = p
    return X


def look_at(p_WC, p_WT) -> tuple[float, float]:
    """(yaw, pitch) of the view at p_WC whose optical axis passes through p_WT."""
    d = np.asarray(p_WT, float) - np.asarray(p_WC, float)
    yaw = math.atan2(d[1], d[0])
    pitch = math.atan2(d[2], math.hypot(d[0], d[1]))
    return yaw, pitch


def yaw_pitch_of(R_WC: np.ndarray) -> tuple[float, float]:
    """(yaw, pitch) of a camera rotation's optical axis."""
    z = np.asarray(R_WC)[:3, 2]
    return math.atan2(z[1], z[0]), math.atan2(z[2], math.hypot(z[0], z[1]))


def backproject(depth: np.ndarray, camera: CameraModel, X_WC: np.ndarray,
                stride: int = 1) -> np.ndarray:
    """World points (N, 3) of the valid pixels of a depth image (0 and inf dropped)."""
    d = depth[::stride, ::stride]
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    ok = np.isfinite(d) & (d > 0)
    p_C = camera.pixel_rays(u[ok], v[ok]) * d[ok][:, None]
    return p_C @ X_WC[:3, :3].T + X_WC[:3, 3]
