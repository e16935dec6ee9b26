"""Replay RGB-D backend: a recorded colour/depth folder behaves like a camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from aimm.errors import DeviceError, InputFileError
from aimm.geometry.camera import CameraIntrinsics
from primitives.interfaces import RGBDCamera, RGBDFrame
from primitives.replay.rgbd import ReplayRGBDCamera, record_rgbd


class CountingCamera(RGBDCamera):
    def __init__(self):
        self.n = 0
        self.cam = CameraIntrinsics.from_fov(64, 48, 1.0)

    def intrinsics(self):
        return self.cam

    def capture(self):
        self.n += 1
        color = np.full((48, 64, 3), self.n, np.uint8)
        depth = np.full((48, 64), 1000 + self.n, np.uint16)
        depth[0, 0] = 0
        return RGBDFrame(color, depth, self.cam, 100.0 + self.n)


def test_record_then_replay_round_trip(tmp_path):
    src = CountingCamera()
    record_rgbd(src, tmp_path / "rec", 3)
    cam = ReplayRGBDCamera(tmp_path / "rec")
    frames = [cam.capture() for _ in range(4)]
    assert [int(f.depth[5, 5]) for f in frames] == [1001, 1002, 1003, 1001]  # loops
    assert frames[0].depth.dtype == np.uint16 and frames[0].depth[0, 0] == 0
    assert frames[1].timestamp == pytest.approx(102.0)
    assert np.allclose(cam.intrinsics().K, src.cam.K)
    with pytest.raises(DeviceError, match="already holds"):
        record_rgbd(src, tmp_path / "rec", 1)


def test_bad_replay_folders_are_named(tmp_path):
    with pytest.raises(InputFileError, match="camera_info.yaml"):
        ReplayRGBDCamera(tmp_path)
    record_rgbd(CountingCamera(), tmp_path / "r", 1)
    (tmp_path / "r" / "depth_0000.png").unlink()
    with pytest.raises(InputFileError, match="no depth image for color_0000.png"):
        ReplayRGBDCamera(tmp_path / "r")
    record_rgbd(CountingCamera(), tmp_path / "s", 1)
    cv2.imwrite(str(tmp_path / "s" / "depth_0000.png"), np.zeros((48, 64), np.uint8))
    with pytest.raises(DeviceError, match="16-bit"):
        ReplayRGBDCamera(tmp_path / "s").capture()


def test_optional_sdks_explain_how_to_install():
    pytest.importorskip("cv2")
    try:
        import pyrealsense2  # noqa: F401
    except ImportError:
        from primitives.realsense.rgbd import RealSenseRGBDCamera

        with pytest.raises(DeviceError, match=r"aimm\[realsense\]"):
            RealSenseRGBDCamera()
    try:
        from openni import openni2  # noqa: F401
    except ImportError:
        from primitives.openni.rgbd import OpenNIRGBDCamera

        with pytest.raises(DeviceError, match=r"aimm\[openni\]"):
            OpenNIRGBDCamera()
