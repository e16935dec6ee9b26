"""VISCA zoom camera backend against the emulator over a socat pty pair."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from aimm.errors import DeviceError
from aimm.geometry.camera import CameraIntrinsics
from primitives.replay.frames import FrameSource
from primitives.visca import protocol
from primitives.visca.camera import ViscaZoomCamera
from primitives.visca.emulator import ViscaEmulator
from tests.serial_pty import PtyPair


def focal_table(zoom: int) -> CameraIntrinsics:
    f = 800.0 + zoom * 0.25  # a stand-in for the zoom-indexed calibration table
    return CameraIntrinsics(640, 480, np.array([[f, 0, 320], [0, f, 240], [0, 0, 1]]))


def test_protocol_bytes():
    assert protocol.zoom_direct(0x1234) == bytes.fromhex("8101044701020304ff")
    assert protocol.zoom_position_inquiry() == bytes.fromhex("81090447ff")
    r = protocol.parse_reply(bytes.fromhex("9050010203 04ff".replace(" ", "")))
    assert r.kind == "inquiry" and protocol.from_nibbles(r.payload) == 0x1234
    assert protocol.parse_reply(bytes.fromhex("9041ff")).kind == "ack"
    assert protocol.parse_reply(bytes.fromhex("9051ff")).kind == "completion"
    err = protocol.parse_reply(bytes.fromhex("906141ff"))
    assert err.kind == "error" and "not executable" in err.error_message
    with pytest.raises(ValueError):
        protocol.parse_reply(b"\x01\x02")


@pytest.fixture
def rig(tmp_path):
    pty = PtyPair(tmp_path)
    emu = ViscaEmulator(pty.a).start()
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(2):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((480, 640, 3), 40 * (i + 1), np.uint8))
    cam = ViscaZoomCamera(pty.b, focal_table, FrameSource(str(folder)), ack_timeout=0.3,
                          completion_timeout=1.0)
    yield emu, cam
    cam.close()
    emu.stop()
    pty.close()


def test_zoom_then_intrinsics_at_reported_position(rig):
    emu, cam = rig
    cam.set_zoom(8000)
    assert emu.position == 8000
    assert cam.zoom() == 8000
    assert cam.intrinsics().fx == pytest.approx(800 + 8000 * 0.25)
    frame = cam.capture()
    assert frame.zoom == 8000 and frame.image.shape == (480, 640, 3)
    assert frame.intrinsics.fx == pytest.approx(2800.0)
    assert cam.capture().image[0, 0, 0] == 80  # the folder is replayed in order


def test_refused_zoom_is_reported(rig):
    emu, cam = rig
    emu.inject = "not_executable"
    with pytest.raises(DeviceError, match="not executable"):
        cam.set_zoom(100)


def test_missing_completion_means_untrusted_intrinsics(rig):
    emu, cam = rig
    cam.set_zoom(1000)
    emu.inject = "no_completion"
    with pytest.raises(DeviceError, match="did not answer"):
        cam.set_zoom(9000)
    # The lens moved, the completion never came: intrinsics follow the position it reports now.
    emu.inject = None
    assert cam.intrinsics().fx == pytest.approx(800 + 9000 * 0.25)


def test_silent_camera_times_out(rig):
    emu, cam = rig
    emu.inject = "silent"
    with pytest.raises(DeviceError, match="did not answer"):
        cam.zoom()
    with pytest.raises(DeviceError, match="outside"):
        cam.set_zoom(99999)
