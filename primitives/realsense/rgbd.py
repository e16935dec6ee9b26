"""Intel RealSense backend: colour + depth aligned to colour, depth converted to uint16 mm.

pyrealsense2 is an optional extra; importing this module without it is fine, constructing the
camera says how to install it.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from aimm.errors import DeviceError
from aimm.geometry.camera import CameraIntrinsics
from primitives.interfaces import RGBDCamera, RGBDFrame


def _sdk():
    try:
        import pyrealsense2 as rs  # type: ignore[import-not-found]
    except ImportError:
        raise DeviceError("the RealSense backend needs pyrealsense2: pip install 'aimm[realsense]'") from None
    return rs


class RealSenseRGBDCamera(RGBDCamera):
    def __init__(self, *, width: int = 1280, height: int = 720, fps: int = 30,
                 serial: str | None = None, name: str = "rgbd") -> None:
        rs = _sdk()
        self.name = name
        self._rs = rs
        self._pipe = rs.pipeline()
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.bgr8, fps)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        try:
            profile = self._pipe.start(cfg)
        except RuntimeError as e:
            raise DeviceError(f"RealSense camera did not start: {e}") from None
        self._scale_mm = profile.get_device().first_depth_sensor().get_depth_scale() * 1000.0
        self._align = rs.align(rs.stream.color)
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        K = np.array([[intr.fx, 0, intr.ppx], [0, intr.fy, intr.ppy], [0, 0, 1]])
        self._cam = CameraIntrinsics(intr.width, intr.height, K, np.asarray(intr.coeffs[:5]), name)

    @classmethod
    def from_config(cls, config: dict, ctx: Any) -> "RealSenseRGBDCamera":
        return cls(width=int(config.get("width", 1280)), height=int(config.get("height", 720)),
                   fps=int(config.get("fps", 30)), serial=config.get("serial"),
                   name=str(config.get("name", "rgbd")))

    def intrinsics(self) -> CameraIntrinsics:
        return self._cam

    def capture(self) -> RGBDFrame:
        try:
            frames = self._align.process(self._pipe.wait_for_frames(2000))
        except RuntimeError as e:
            raise DeviceError(f"RealSense: no frames ({e})") from None
        color = np.asanyarray(frames.get_color_frame().get_data()).copy()
        raw = np.asanyarray(frames.get_depth_frame().get_data()).astype(np.float64)
        depth = np.clip(np.round(raw * self._scale_mm), 0, 65535).astype(np.uint16)
        return RGBDFrame(color, depth, self._cam, time.time(), f"{self.name}_optical")

    def close(self) -> None:
        self._pipe.stop()
