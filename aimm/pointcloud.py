"""Point clouds on disk: PLY (ascii, binary_little_endian, binary_big_endian) and ``.npy``.

Why our own reader: calibration datasets and fused scans are exchanged with other tools
(CloudCompare, Open3D, PCL, MeshLab), and the core install must not pull in a heavy 3D library.
A PLY file is a small header plus one table; numpy's structured dtypes read it in one call.
Only the ``vertex`` element matters to us (x y z, optional red green blue, nx ny nz, intensity);
other elements (faces) are skipped. Malformed files raise ``InputFileError`` naming the file and
the header line that is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aimm.errors import InputFileError
from aimm.yamlio import atomic_write_bytes

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass
class PointCloud:
    """Points (N,3) float64 metres, optional colours (N,3) uint8 RGB, normals (N,3), intensity (N,)."""

    points: np.ndarray
    colors: np.ndarray | None = None
    normals: np.ndarray | None = None
    intensity: np.ndarray | None = None

    def __len__(self) -> int:
        return int(len(self.points))


@dataclass
class _Element:
    name: str
    count: int
    props: list[tuple[str, str, str | None]]  # (name, dtype, list-count dtype or None)
    line: int


def _parse_header(path: Path, raw: bytes) -> tuple[str, list[_Element], int]:
    if not raw.startswith(b"ply"):
        raise InputFileError.at(path, "not a PLY file (no 'ply' magic)", 1, 1)
    end = raw.find(b"end_header")
    if end < 0:
        raise InputFileError.at(path, "PLY header has no 'end_header'", 1, 1)
    nl = raw.find(b"\n", end)
    body_start = len(raw) if nl < 0 else nl + 1
    lines = raw[:end].decode("ascii", errors="replace").splitlines()
    fmt = None
    elements: list[_Element] = []
    for i, line in enumerate(lines, start=1):
        tok = line.split()
        if not tok or tok[0] in ("ply", "comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) < 2 or tok[1] not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise InputFileError.at(path, f"unsupported PLY format '{' '.join(tok[1:])}'", i, 1)
            fmt = tok[1]
        elif tok[0] == "element":
            try:
                elements.append(_Element(tok[1], int(tok[2]), [], i))
            except (IndexError, ValueError):
                raise InputFileError.at(path, "bad 'element' line (expected: element NAME COUNT)", i, 1) from None
        elif tok[0] == "property":
            if not elements:
                raise InputFileError.at(path, "'property' before any 'element'", i, 1)
            if len(tok) >= 5 and tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise InputFileError.at(path, f"unknown PLY type in '{line.strip()}'", i, 1)
                elements[-1].props.append((tok[4], _PLY_TYPES[tok[3]], _PLY_TYPES[tok[2]]))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1].props.append((tok[2], _PLY_TYPES[tok[1]], None))
            else:
                raise InputFileError.at(path, f"bad property line '{line.strip()}'", i, 1)
    if fmt is None:
        raise InputFileError.at(path, "PLY header has no 'format' line", 1, 1)
    return fmt, elements, body_start


def _skip_binary_lists(path: Path, raw: bytes, pos: int, el: _Element, endian: str) -> int:
    """Byte offset after a binary element with list properties (item by item: lists vary in length)."""
    props = [(np.dtype(endian + t).itemsize, None if ct is None else np.dtype(endian + ct))
             for _, t, ct in el.props]
    for _ in range(el.count):
        for size, count_dt in props:
            if count_dt is not None:
                if pos + count_dt.itemsize > len(raw):
                    raise InputFileError.at(path, f"PLY ends early in '{el.name}'", el.line, 1)
                size *= int(np.frombuffer(raw, count_dt, 1, pos)[0])
                pos += count_dt.itemsize
            pos += size
    if pos > len(raw):
        raise InputFileError.at(path, f"PLY ends early in '{el.name}'", el.line, 1)
    return pos


def read_ply(path: str | Path) -> PointCloud:
    """Read the vertex table of a PLY file (any of the three encodings)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputFileError.at(path, "file not found") from None
    fmt, elements, pos = _parse_header(path, raw)
    vertex = None
    for el in elements:
        if el.name == "vertex":
            vertex = el
            break
    if vertex is None:
        raise InputFileError.at(path, "PLY has no 'vertex' element", 1, 1)
    names = [p[0] for p in vertex.props]
    for axis in ("x", "y", "z"):
        if axis not in names:
            raise InputFileError.at(path, f"PLY vertex element has no '{axis}' property", vertex.line, 1)
    if fmt == "ascii":
        text = raw[pos:].decode("ascii", errors="replace").split("\n")
        table = None
        row = 0
        for el in elements:
            if any(p[2] is not None for p in el.props):
                if el.name == "vertex":
                    raise InputFileError.at(path, "list properties in 'vertex' are not supported", el.line, 1)
                row += el.count  # one line per item in ascii
                continue
            if el.name == "vertex":
                rows = [r for r in text[row:row + el.count]]
                if len(rows) < el.count or (el.count and not rows[-1].strip()):
                    raise InputFileError.at(path, f"PLY ends early: expected {el.count} vertices", el.line, 1)
                try:
                    table = np.loadtxt(rows, dtype=float, ndmin=2) if el.count else np.zeros((0, len(el.props)))
                except ValueError as e:
                    raise InputFileError.at(path, f"bad ascii vertex data: {e}", el.line, 1) from None
                if table.shape[1] != len(el.props):
                    raise InputFileError.at(path, f"vertex rows have {table.shape[1]} values, header "
                                            f"declares {len(el.props)}", el.line, 1)
                break
            row += el.count
        cols = {n: table[:, i] for i, n in enumerate(names)}
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        cols = None
        for el in elements:
            if any(p[2] is not None for p in el.props):
                if el.name == "vertex":
                    raise InputFileError.at(path, "list properties in 'vertex' are not supported", el.line, 1)
                pos = _skip_binary_lists(path, raw, pos, el, endian)  # e.g. faces written first
                continue
            dt = np.dtype([(n, endian + t) for n, t, _ in el.props])
            nbytes = dt.itemsize * el.count
            if pos + nbytes > len(raw):
                raise InputFileError.at(path, f"PLY ends early: '{el.name}' needs {nbytes} bytes", el.line, 1)
            if el.name == "vertex":
                arr = np.frombuffer(raw, dtype=dt, count=el.count, offset=pos)
                cols = {n: arr[n].astype(float) for n in names}
                break
            pos += nbytes
    pts = np.stack([cols["x"], cols["y"], cols["z"]], axis=1).astype(float)
    colors = None
    if all(c in cols for c in ("red", "green", "blue")):
        colors = np.clip(np.stack([cols["red"], cols["green"], cols["blue"]], axis=1), 0, 255).astype(np.uint8)
    normals = None
    if all(c in cols for c in ("nx", "ny", "nz")):
        normals = np.stack([cols["nx"], cols["ny"], cols["nz"]], axis=1).astype(float)
    intensity = cols.get("intensity")
    return PointCloud(pts, colors, normals, None if intensity is None else np.asarray(intensity, float))


def write_ply(path: str | Path, cloud: PointCloud | np.ndarray, binary: bool = True,
              comment: str | None = None) -> None:
    """Write a PLY (binary_little_endian by default, or ascii) atomically (temp file + rename)."""
    if not isinstance(cloud, PointCloud):
        cloud = PointCloud(np.asarray(cloud, dtype=float).reshape(-1, 3))
    n = len(cloud.points)
    fields: list[tuple[str, str, np.ndarray]] = [
        ("x", "f8", cloud.points[:, 0]), ("y", "f8", cloud.points[:, 1]),
        ("z", "f8", cloud.points[:, 2])]
    if cloud.colors is not None:
        c = np.asarray(cloud.colors).reshape(n, 3).astype(np.uint8)
        fields += [("red", "u1", c[:, 0]), ("green", "u1", c[:, 1]), ("blue", "u1", c[:, 2])]
    if cloud.normals is not None:
        nn = np.asarray(cloud.normals, dtype=float).reshape(n, 3)
        fields += [("nx", "f4", nn[:, 0]), ("ny", "f4", nn[:, 1]), ("nz", "f4", nn[:, 2])]
    if cloud.intensity is not None:
        fields.append(("intensity", "f4", np.asarray(cloud.intensity, dtype=float).reshape(n)))
    ply_name = {"f8": "double", "f4": "float", "u1": "uchar"}
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0"]
    if comment:
        header += [f"comment {line}" for line in comment.splitlines()]
    header.append(f"element vertex {n}")
    header += [f"property {ply_name[t]} {name}" for name, t, _ in fields]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")
    if binary:
        arr = np.empty(n, dtype=np.dtype([(name, "<" + t) for name, t, _ in fields]))
        for name, _, values in fields:
            arr[name] = values
        body = arr.tobytes()
    else:
        fmts = ["%.9g" if t != "u1" else "%d" for _, t, _ in fields]
        table = np.column_stack([v.astype(float) for _, _, v in fields]) if n else np.zeros((0, len(fields)))
        lines = [" ".join(f % v for f, v in zip(fmts, row)) for row in table]
        body = ("\n".join(lines) + ("\n" if lines else "")).encode("ascii")
    atomic_write_bytes(path, head + body)


def load_points(path: str | Path) -> np.ndarray:
    """(N,3) float64 points from ``.ply`` or ``.npy`` (N×3; rows with non-finite values dropped)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".ply":
        pts = read_ply(path).points
    elif suffix == ".npy":
        try:
            pts = np.load(path, allow_pickle=False)
        except FileNotFoundError:
            raise InputFileError.at(path, "file not found") from None
        except ValueError as e:
            raise InputFileError.at(path, f"not a numpy array file: {e}") from None
        pts = np.asarray(pts)
        if pts.ndim != 2 or pts.shape[1] < 3 or not np.issubdtype(pts.dtype, np.number):
            raise InputFileError.at(path, f"expected an N×3 numeric array, got shape {pts.shape} "
                                    f"dtype {pts.dtype}")
        pts = pts[:, :3].astype(float)
    else:
        raise InputFileError.at(path, "unsupported point file type (expected .ply or .npy)")
    return pts[np.all(np.isfinite(pts), axis=1)]


def save_points(path: str | Path, points: np.ndarray, binary: bool = True) -> None:
    """Save (N,3) points as ``.ply`` or ``.npy`` by the file suffix."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        path.parent.mkdir(parents=True, exist_ok=True)
        np.save(path, np.asarray(points, dtype=float).reshape(-1, 3))
    else:
        write_ply(path, np.asarray(points, dtype=float), binary=binary)
