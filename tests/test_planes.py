"""Plane fit, RANSAC, point-to-plane distances and change of frame."""

from __future__ import annotations

import numpy as np
import pytest

from aimm.geometry.planes import Plane, fit_plane, plane_rms, ransac_plane
from aimm.geometry.transforms import make_T, rot_x, rot_z, transform_points


def _plane_points(rng, n, normal, d, sigma):
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(normal, [1, 0, 0] if abs(normal[0]) < 0.9 else [0, 1, 0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    uv = rng.uniform(-0.5, 0.5, (n, 2))
    return d * normal + uv[:, :1] * a + uv[:, 1:] * b + rng.normal(0, sigma, (n, 1)) * normal


def test_least_squares_fit_recovers_plane_within_noise():
    rng = np.random.default_rng(0)
    pts = _plane_points(rng, 2000, [0.2, -0.3, 1.0], 1.5, 0.001)
    pl = fit_plane(pts)
    true_n = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    pl = pl if pl.normal @ true_n > 0 else pl.flipped()
    assert np.degrees(np.arccos(pl.normal @ true_n)) < 0.05
    assert abs(pl.d - 1.5) < 2e-4
    assert 0.0008 < plane_rms(pl, pts) < 0.0012


def test_ransac_ignores_half_outliers_and_a_second_plane():
    rng = np.random.default_rng(1)
    board = _plane_points(rng, 800, [0, 0, 1], 1.0, 0.001)
    wall = _plane_points(rng, 500, [1, 0, 0], 3.0, 0.001)
    junk = rng.uniform(-2, 2, (700, 3))
    pts = np.concatenate([board, wall, junk])
    res = ransac_plane(pts, 0.004, rng=rng)
    assert abs(abs(res.plane.normal[2]) - 1) < 1e-4
    assert res.inliers[:800].mean() > 0.98
    assert res.inliers[800:1300].mean() < 0.02


def test_transformed_plane_matches_transformed_points_and_from_pose():
    rng = np.random.default_rng(2)
    pts = _plane_points(rng, 100, [0.3, 0.1, -1], 0.8, 0.0)
    pl = fit_plane(pts)
    T = make_T(rot_z(0.7) @ rot_x(-0.4), [0.1, -0.5, 2.0])
    assert np.abs(pl.transformed(T).distance(transform_points(T, pts))).max() < 1e-9
    board = make_T(rot_x(0.3), [0, 0, 1.2])
    bp = Plane.from_pose(board)
    assert abs(bp.distance(board[:3, 3])[0]) < 1e-12
    assert bp.oriented_towards().distance(np.zeros(3))[0] > 0  # origin on the normal's side
    v = bp.as_vector()
    assert abs(v @ np.append(board[:3, 3], 1.0)) < 1e-12
    pn = Plane.from_point_normal([0.0, 0.0, 1.2], board[:3, 2] * 3.0)  # normal need not be unit
    assert np.allclose(pn.normal, bp.normal) and pn.d == pytest.approx(bp.d)
