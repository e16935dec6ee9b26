"""Where colour frames come from: an OpenCV VideoCapture device, a video file, or an image folder.

One small class so every camera backend (VISCA zoom camera, replay) reads frames the same way;
an image folder loops, so a short recording can feed a long test.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from aimm.errors import DeviceError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


class FrameSource:
    def __init__(self, source: str | int, *, loop: bool = True) -> None:
        self.source = source
        self.loop = loop
        self._files: list[Path] = []
        self._index = 0
        self._cap: cv2.VideoCapture | None = None
        if isinstance(source, int) or (isinstance(source, str) and source.isdigit()):
            self.kind = "device"
            self._cap = cv2.VideoCapture(int(source))
        else:
            path = Path(source)
            if path.is_dir():
                self.kind = "folder"
                self._files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
                if not self._files:
                    raise DeviceError(f"no images in {path}")
            elif path.is_file():
                self.kind = "video"
                self._cap = cv2.VideoCapture(str(path))
            elif str(source).startswith("/dev/"):
                self.kind = "device"
                self._cap = cv2.VideoCapture(str(source), cv2.CAP_V4L2)
            else:
                raise DeviceError(f"frame source {source} does not exist")
        if self._cap is not None and not self._cap.isOpened():
            raise DeviceError(f"cannot open video source {source}")

    def read(self) -> np.ndarray:
        if self._files:
            if self._index >= len(self._files):
                if not self.loop:
                    raise DeviceError(f"end of image folder {self.source}")
                self._index = 0
            path = self._files[self._index]
            self._index += 1
            img = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if img is None:
                raise DeviceError(f"cannot read image {path}")
            return img
        assert self._cap is not None
        ok, frame = self._cap.read()
        if not ok and self.kind == "video" and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        if not ok or frame is None:
            raise DeviceError(f"no frame from {self.source}")
        return frame

    def flush(self, frames: int = 4) -> None:
        """Drop frames a capture device has already queued (V4L2 keeps a few buffers), so the
        next read shows the scene now. Files and folders are replayed as recorded: no-op."""
        if self.kind != "device" or self._cap is None:
            return
        for _ in range(frames):
            self._cap.grab()

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
