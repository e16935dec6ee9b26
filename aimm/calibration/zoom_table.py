"""Zoom-indexed camera calibrations, interpolated by the zoom position the camera reports.

Why: a zoom lens changes focal length, principal point and distortion with every zoom step, and
calibrating every one of the (VISCA: 0..0x4000) positions is impossible. An operator calibrates at
a handful of zoom positions (``aimm calibrate camera ... --zoom POS``) and the table interpolates
in between. Focal length grows roughly exponentially with the motor position on real zoom lenses,
so ``fx, fy`` are interpolated in log space; principal point and distortion linearly. Outside the
calibrated range the nearest entry is used (no extrapolation: it is never safe on a zoom curve).

File format (YAML)::

    zoom_table:
      camera_name: zoom_cam
      entries:
        - zoom: 0          # raw position reported by the camera
          camera_info: {...ROS camera_info fields...}
        - zoom: 8192
          camera_info_file: cal_8192.yaml   # or a file, relative to the table
                                            # (``camera_info: cal_8192.yaml`` works too)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aimm.camera_info import camera_info_from_dict, camera_info_to_dict, load_camera_info
from aimm.errors import InputFileError
from aimm.geometry.camera import CameraIntrinsics
from aimm.yamlio import atomic_write_text, dump_yaml, load_yaml, problem


@dataclass
class ZoomCalibrationTable:
    entries: list[tuple[float, CameraIntrinsics]]  # sorted by zoom
    camera_name: str = "camera"

    def __post_init__(self) -> None:
        self.entries = sorted(self.entries, key=lambda e: e[0])
        if not self.entries:
            raise ValueError("a zoom table needs at least one entry")
        zs = [z for z, _ in self.entries]
        if len(set(zs)) != len(zs):
            raise ValueError("duplicate zoom positions in the table")
        sizes = {(c.width, c.height) for _, c in self.entries}
        if len(sizes) != 1:
            raise ValueError("all zoom table entries must have the same image size")

    @property
    def zoom_range(self) -> tuple[float, float]:
        return self.entries[0][0], self.entries[-1][0]

    def add(self, zoom: float, intrinsics: CameraIntrinsics, replace: bool = False) -> None:
        for i, (z, _) in enumerate(self.entries):
            if z == zoom:
                if not replace:
                    raise ValueError(f"zoom position {zoom} is already calibrated (use replace)")
                self.entries[i] = (zoom, intrinsics)
                return
        self.entries = sorted(self.entries + [(float(zoom), intrinsics)], key=lambda e: e[0])

    def at(self, zoom: float) -> CameraIntrinsics:
        """Intrinsics at a reported zoom position (interpolated between the two nearest entries)."""
        zs = np.array([z for z, _ in self.entries])
        if zoom <= zs[0]:
            return self.entries[0][1]
        if zoom >= zs[-1]:
            return self.entries[-1][1]
        i = int(np.searchsorted(zs, zoom)) - 1
        (z0, a), (z1, b) = self.entries[i], self.entries[i + 1]
        w = (zoom - z0) / (z1 - z0)
        K = (1 - w) * a.K + w * b.K
        K[0, 0] = np.exp((1 - w) * np.log(a.fx) + w * np.log(b.fx))
        K[1, 1] = np.exp((1 - w) * np.log(a.fy) + w * np.log(b.fy))
        n = max(a.D.size, b.D.size)
        Da = np.pad(a.D, (0, n - a.D.size))
        Db = np.pad(b.D, (0, n - b.D.size))
        return CameraIntrinsics(a.width, a.height, K, (1 - w) * Da + w * Db, self.camera_name,
                                a.distortion_model)

    def intrinsics_at(self, zoom: float) -> CameraIntrinsics:
        """Same as ``at`` (the name device backends call)."""
        return self.at(zoom)

    def to_dict(self) -> dict:
        return {"zoom_table": {"camera_name": self.camera_name,
                               "entries": [{"zoom": float(z), "camera_info": camera_info_to_dict(c)}
                                           for z, c in self.entries]}}


def load_zoom_table(path: str | Path) -> ZoomCalibrationTable:
    path = Path(path)
    doc = load_yaml(path)
    if not isinstance(doc, dict) or "zoom_table" not in doc:
        raise InputFileError.at(path, "expected a mapping with key 'zoom_table'", 1, 1)
    tab = doc["zoom_table"]
    if not isinstance(tab, dict) or not isinstance(tab.get("entries"), list) or not tab["entries"]:
        raise InputFileError(problem(path, tab if isinstance(tab, dict) else doc, "entries"
                                     if isinstance(tab, dict) else "zoom_table",
                                     "'zoom_table.entries' must be a non-empty list"))
    entries = []
    seen = set()
    for i, e in enumerate(tab["entries"]):
        if not isinstance(e, dict) or "zoom" not in e:
            raise InputFileError(problem(path, tab["entries"], i, "each entry needs 'zoom' and 'camera_info'"))
        z = e["zoom"]
        if isinstance(z, bool) or not isinstance(z, (int, float)):
            raise InputFileError(problem(path, e, "zoom", "'zoom' must be a number"))
        if z in seen:
            raise InputFileError(problem(path, e, "zoom", f"zoom position {z} appears twice"))
        seen.add(z)
        if "camera_info" in e and isinstance(e["camera_info"], str):  # a file name, as in cell files
            cam = load_camera_info(path.parent / e["camera_info"])
        elif "camera_info" in e:
            cam = camera_info_from_dict(e["camera_info"], path)
        elif "camera_info_file" in e:
            cam = load_camera_info(path.parent / str(e["camera_info_file"]))
        else:
            raise InputFileError(problem(path, e, None, "entry needs 'camera_info' or 'camera_info_file'"))
        entries.append((float(z), cam))
    try:
        return ZoomCalibrationTable(entries, str(tab.get("camera_name", "camera")))
    except ValueError as err:
        raise InputFileError(problem(path, tab, "entries", str(err))) from None


def save_zoom_table(path: str | Path, table: ZoomCalibrationTable) -> None:
    atomic_write_text(path, dump_yaml(table.to_dict()))
