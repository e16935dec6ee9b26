"""PLY (ascii / binary little and big endian) and .npy point files."""

from __future__ import annotations

import numpy as np
import pytest

from aimm.errors import InputFileError
from aimm.pointcloud import PointCloud, load_points, read_ply, save_points, write_ply


@pytest.fixture
def cloud():
    rng = np.random.default_rng(1)
    n = 257
    return PointCloud(rng.normal(0, 1, (n, 3)), rng.integers(0, 256, (n, 3)).astype(np.uint8),
                      rng.normal(0, 1, (n, 3)), rng.uniform(0, 1, n))


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip_keeps_points_colours_normals(tmp_path, cloud, binary):
    p = tmp_path / "c.ply"
    write_ply(p, cloud, binary=binary, comment="made by a test\nsecond line")
    back = read_ply(p)
    assert np.allclose(back.points, cloud.points, atol=1e-7)
    assert np.array_equal(back.colors, cloud.colors)
    assert np.allclose(back.normals, cloud.normals, atol=1e-6)
    assert np.allclose(back.intensity, cloud.intensity, atol=1e-6)
    head = p.read_bytes()[:200]
    assert (b"binary_little_endian" in head) == binary


def test_reads_big_endian_float_ply_with_faces_written_by_another_tool(tmp_path):
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], ">f4")
    head = (b"ply\nformat binary_big_endian 1.0\ncomment other tool\nelement vertex 3\n"
            b"property float x\nproperty float y\nproperty float z\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n")
    face = np.array([3], ">u1").tobytes() + np.array([0, 1, 2], ">i4").tobytes()
    p = tmp_path / "be.ply"
    p.write_bytes(head + pts.tobytes() + face)
    assert np.allclose(load_points(p), pts.astype(float))


def test_binary_le_ply_with_face_lists_before_the_vertices(tmp_path):
    """Elements in another order (faces first, lists of varying length, CRLF header, type
    aliases float32/uint8) as some writers produce them."""
    pts = np.array([[0.5, -1, 2], [1, 0, 0.25], [0, 1, 0], [3, 2, 1]])
    head = (b"ply\r\nformat binary_little_endian 1.0\r\nobj_info x\r\nelement face 2\r\n"
            b"property list uint8 int32 vertex_indices\r\nproperty uchar flags\r\nelement vertex 4\r\n"
            b"property float32 x\r\nproperty float32 y\r\nproperty float32 z\r\n"
            b"property uint8 red\r\nproperty uint8 green\r\nproperty uint8 blue\r\nend_header\r\n")
    faces = (bytes([3]) + np.array([0, 1, 2], "<i4").tobytes() + bytes([7])
             + bytes([4]) + np.array([0, 1, 2, 3], "<i4").tobytes() + bytes([9]))
    v = np.zeros(4, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    v["x"], v["y"], v["z"] = pts.T
    v["r"], v["g"], v["b"] = 10, 20, 30
    p = tmp_path / "faces_first.ply"
    p.write_bytes(head + faces + v.tobytes())
    c = read_ply(p)
    assert np.allclose(c.points, pts) and np.array_equal(c.colors[0], [10, 20, 30])
    p.write_bytes(head + faces[:-3])  # truncated inside the face list
    with pytest.raises(InputFileError, match="ends early in 'face'"):
        read_ply(p)


def test_ascii_ply_with_extra_columns_and_uchar_colours(tmp_path):
    p = tmp_path / "a.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n"
                 "property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
                 "property float confidence\nend_header\n1 2 3 255 0 10 0.5\n4 5 6 1 2 3 0.7\n")
    c = read_ply(p)
    assert np.allclose(c.points, [[1, 2, 3], [4, 5, 6]])
    assert c.colors.tolist() == [[255, 0, 10], [1, 2, 3]]


def test_npy_round_trip_and_nonfinite_rows_dropped(tmp_path):
    pts = np.array([[1.0, 2, 3], [np.nan, 0, 0], [4, 5, 6]])
    save_points(tmp_path / "p.npy", pts)
    assert load_points(tmp_path / "p.npy").tolist() == [[1, 2, 3], [4, 5, 6]]
    save_points(tmp_path / "p.ply", pts[[0, 2]], binary=False)
    assert load_points(tmp_path / "p.ply").tolist() == [[1, 2, 3], [4, 5, 6]]


@pytest.mark.parametrize("text, where, what", [
    (b"plx\n", "1:1", "not a PLY"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nend_header\n1 2\n3 4\n",
     ":3:1", "no 'z'"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + b"\0" * 12, ":3:1", "ends early"),
    (b"ply\nformat ascii 1.0\nelement vertex two\nend_header\n", ":3:1", "bad 'element'"),
    (b"ply\nformat foo 1.0\nend_header\n", ":2:1", "unsupported PLY format"),
])
def test_malformed_ply_names_file_line_and_problem(tmp_path, text, where, what):
    p = tmp_path / "bad.ply"
    p.write_bytes(text)
    with pytest.raises(InputFileError) as e:
        read_ply(p)
    msg = str(e.value)
    assert "bad.ply" in msg and where in msg and what in msg


def test_bad_npy_shape_and_unknown_suffix(tmp_path):
    np.save(tmp_path / "flat.npy", np.zeros(5))
    with pytest.raises(InputFileError, match="N×3"):
        load_points(tmp_path / "flat.npy")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(InputFileError, match="unsupported"):
        load_points(tmp_path / "x.xyz")
