"""Pinhole camera with plumb_bob (Brown-Conrady k1 k2 p1 p2 k3) distortion, as ROS camera_info.

Camera frame: OpenCV optical frame (x right, y down, z forward) — the ROS ``*_optical_frame``
convention of REP 103. Projection uses OpenCV's model so results match cv2 exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int
    height: int
    K: np.ndarray  # 3x3
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))  # plumb_bob k1 k2 p1 p2 k3
    name: str = "camera"
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=float).reshape(3, 3))
        object.__setattr__(self, "D", np.asarray(self.D, dtype=float).reshape(-1))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_rad: float, name: str = "camera",
                 D: np.ndarray | None = None) -> "CameraIntrinsics":
        f = (width / 2.0) / np.tan(hfov_rad / 2.0)
        K = np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1]])
        return cls(width, height, K, np.zeros(5) if D is None else D, name)

    def scaled(self, sx: float, sy: float | None = None) -> "CameraIntrinsics":
        """Intrinsics for the same lens at another resolution (e.g. 640x480 from 1280x960)."""
        sy = sx if sy is None else sy
        K = self.K.copy()
        K[0, :] *= sx
        K[1, :] *= sy
        return CameraIntrinsics(round(self.width * sx), round(self.height * sy), K, self.D.copy(),
                                self.name, self.distortion_model)

    def project(self, points_cam: np.ndarray, distort: bool = True) -> np.ndarray:
        """(N,3) points in the optical frame -> (N,2) pixels. Points behind the camera give nan."""
        P = np.asarray(points_cam, dtype=float).reshape(-1, 3)
        z = P[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            x = P[:, 0] / z
            y = P[:, 1] / z
        if distort and np.any(self.D):
            x, y = _distort(x, y, self.D)
        u = self.fx * x + self.K[0, 1] * y + self.cx
        v = self.fy * y + self.cy
        out = np.stack([u, v], axis=1)
        out[z <= 0] = np.nan
        return out

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """(N,2) distorted pixels -> (N,2) normalised image coordinates (x/z, y/z)."""
        px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
        if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
            und = cv2.undistortPointsIter(px, self.K, self.D, None, None, crit)
        else:  # OpenCV 5 folded the iterative variant into undistortPoints
            und = cv2.undistortPoints(px, self.K, self.D, R=None, P=None, criteria=crit)
        return und.reshape(-1, 2)

    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """(N,2) pixels -> (N,3) unit ray directions in the optical frame (lens distortion removed)."""
        xy = self.undistort_pixels(pixels)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def _distort(x: np.ndarray, y: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k1, k2, p1, p2 = D[:4]
    k3 = D[4] if len(D) > 4 else 0.0
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd
