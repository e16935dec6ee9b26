"""A motorised-zoom camera: VISCA zoom control over serial, frames from OpenCV.

Why the zoom table is keyed by the *reported* position and trusted only after the completion
reply: the lens may stop short of the commanded position, and intrinsics for a zoom the lens is
not at are wrong by far more than any calibration error.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import serial

from aimm.errors import DeviceError
from aimm.geometry.camera import CameraIntrinsics
from primitives.interfaces import ImageFrame, ZoomCamera
from primitives.replay.frames import FrameSource
from primitives.visca import protocol

IntrinsicsAt = Callable[[int], CameraIntrinsics]


class ViscaZoomCamera(ZoomCamera):
    def __init__(self, port: str, intrinsics_at: IntrinsicsAt, frames: FrameSource | None = None,
                 *, address: int = 1, baudrate: int = 9600, ack_timeout: float = 1.0,
                 completion_timeout: float = 10.0, zoom_range: tuple[int, int] = (0, 0x4000),
                 name: str = "zoom_camera") -> None:
        self.name = name
        self.port = port
        self.address = address
        self.ack_timeout = ack_timeout
        self.completion_timeout = completion_timeout
        self._zoom_range = zoom_range
        self._intrinsics_at = intrinsics_at
        self._frames = frames
        self._lock = threading.Lock()
        self._buf = bytearray()
        self._settled_zoom: int | None = None
        try:
            self._ser = serial.Serial(port, baudrate, bytesize=8, parity="N", stopbits=1, timeout=0.02)
        except serial.SerialException as e:
            raise DeviceError(f"cannot open VISCA port {port}: {e}") from None

    @classmethod
    def from_config(cls, config: dict, ctx: Any) -> "ViscaZoomCamera":
        from aimm.calibration.zoom_table import load_zoom_table

        def resolve(p: str) -> str:
            base = getattr(ctx, "cell_path", None)
            path = Path(p)
            return str(path if path.is_absolute() or base is None else Path(base).parent / path)

        table = load_zoom_table(resolve(config["zoom_table"]))
        frames = None
        if "frames" in config:
            src = config["frames"]
            frames = FrameSource(src if isinstance(src, int) or str(src).isdigit()
                                 or str(src).startswith("/dev/") else resolve(src))
        rng = tuple(config.get("zoom_range", (0, 0x4000)))
        return cls(str(config["port"]), table.intrinsics_at, frames,
                   address=int(config.get("address", 1)), zoom_range=(int(rng[0]), int(rng[1])),
                   name=str(config.get("name", "zoom_camera")))

    # -- wire
    def _read_reply(self, deadline: float) -> protocol.Reply:
        while True:
            pkts = protocol.split_packets(self._buf)
            if pkts:
                pkt, rest = pkts[0], pkts[1:]
                for p in reversed(rest):  # keep unread packets for the next call
                    self._buf[:0] = p
                try:
                    return protocol.parse_reply(pkt)
                except ValueError as e:
                    raise DeviceError(f"VISCA camera on {self.port}: {e}") from None
            if time.monotonic() > deadline:
                raise DeviceError(f"VISCA camera on {self.port} did not answer in time "
                                  "(check power, cable, address and 9600 baud)")
            self._buf.extend(self._ser.read(16))

    def _expect(self, kinds: tuple[str, ...], timeout: float) -> protocol.Reply:
        r = self._read_reply(time.monotonic() + timeout)
        if r.kind == "error":
            raise DeviceError(f"VISCA camera refused the command: {r.error_message}")
        if r.kind not in kinds:
            raise DeviceError(f"VISCA camera sent {r.kind}, expected {' or '.join(kinds)}")
        return r

    # -- ZoomCamera
    @property
    def zoom_range(self) -> tuple[int, int]:
        return self._zoom_range

    def set_zoom(self, position: int) -> None:
        lo, hi = self._zoom_range
        if not lo <= position <= hi:
            raise DeviceError(f"zoom {position} outside {lo}..{hi}")
        with self._lock:
            self._settled_zoom = None  # intrinsics untrusted until the completion reply
            self._buf.clear()
            self._ser.reset_input_buffer()
            self._ser.write(protocol.zoom_direct(position, self.address))
            self._expect(("ack",), self.ack_timeout)
            self._expect(("completion",), self.completion_timeout)
            self._settled_zoom = self._inquire()

    def _inquire(self) -> int:
        self._ser.write(protocol.zoom_position_inquiry(self.address))
        r = self._expect(("inquiry",), self.ack_timeout)
        try:
            return protocol.from_nibbles(r.payload)
        except ValueError as e:
            raise DeviceError(f"VISCA zoom inquiry: {e}") from None

    def zoom(self) -> int:
        with self._lock:
            self._buf.clear()
            return self._inquire()

    def intrinsics(self) -> CameraIntrinsics:
        if self._settled_zoom is None:
            with self._lock:
                self._buf.clear()
                self._settled_zoom = self._inquire()
        return self._intrinsics_at(self._settled_zoom)

    def capture(self) -> ImageFrame:
        if self._frames is None:
            raise DeviceError(f"{self.name}: no frame source configured")
        cam = self.intrinsics()
        img = self._frames.read()
        return ImageFrame(img, cam, time.time(), zoom=self._settled_zoom, frame_id=f"{self.name}_optical")

    def describe(self) -> dict:
        info = {"name": self.name, "backend": "visca", "port": self.port, "address": self.address}
        try:
            info.update(state="ok", zoom=self.zoom())
        except DeviceError as e:
            info.update(state="no answer", error=str(e))
        return info

    def close(self) -> None:
        self._ser.close()
        if self._frames:
            self._frames.close()
