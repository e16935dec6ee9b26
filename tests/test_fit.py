"""Robust geometric fits: accuracy on seeded noisy data with outliers, and degenerate input."""

from __future__ import annotations

import numpy as np
import pytest

from aimm.geometry.fit import (
    FitError, fit_circle, fit_circle_algebraic, fit_cylinder, fit_sphere, fit_sphere_algebraic,
)


def _arc(rng, centre, r, a0, a1, n, noise):
    t = rng.uniform(a0, a1, n)
    P = np.column_stack([centre[0] + r * np.sin(t), centre[1] - r * np.cos(t)])
    return P + rng.normal(0, noise, P.shape)


def test_circle_exact_points_recovered_exactly():
    P = _arc(np.random.default_rng(0), (0.01, 0.12), 0.015, -1.0, 1.0, 50, 0.0)
    c, r = fit_circle_algebraic(P)
    assert np.allclose(c, [0.01, 0.12], atol=1e-12) and abs(r - 0.015) < 1e-12
    f = fit_circle(P)
    assert np.allclose(f.centre, [0.01, 0.12], atol=1e-10) and abs(f.radius - 0.015) < 1e-10


def test_circle_short_noisy_arc_with_table_and_strays():
    rng = np.random.default_rng(1)
    arc = _arc(rng, (0.002, 0.10), 0.019, -0.6, 0.6, 600, 10e-6)
    # the table behind the sphere, visible only beside it (the sphere hides the rest)
    tx = rng.uniform(-0.04, 0.04, 300)
    tx = tx[np.abs(tx - 0.002) > 0.02][:150]
    table = np.column_stack([tx, np.full(len(tx), 0.105)])
    stray = np.column_stack([rng.uniform(-0.02, 0.02, 20), rng.uniform(0.07, 0.13, 20)])
    P = np.vstack([arc, table, stray])
    f = fit_circle(P, max_radius=0.01905)
    # on a +-34 deg arc the centre depth and the radius are strongly correlated (expected
    # ~10 um each), while the arc apex (zc - r) is known to ~1 um
    assert np.linalg.norm(f.centre - [0.002, 0.10]) < 30e-6
    assert abs(f.radius - 0.019) < 30e-6
    assert abs((f.centre[1] - f.radius) - (0.10 - 0.019)) < 3e-6
    assert f.inliers[:600].mean() > 0.98 and f.inliers[600:].sum() < 3
    assert 7e-6 < f.sigma < 13e-6
    # a plain least-squares fit of the same points is badly off: the robustness matters
    g = fit_circle(P, robust=False)
    assert abs(g.radius - 0.019) > 20 * abs(f.radius - 0.019)


def test_circle_rejects_degenerate_input():
    with pytest.raises(FitError):
        fit_circle(np.zeros((2, 2)))
    with pytest.raises(FitError):
        fit_circle_algebraic(np.column_stack([np.linspace(0, 1, 10), np.linspace(0, 1, 10)]))


def test_sphere_cap_with_plane_outliers():
    rng = np.random.default_rng(2)
    c = np.array([0.5, -0.1, 0.2])
    d = rng.normal(size=(6000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    d = d[d[:, 2] > 0.2]  # a cap, as scanned from above
    S = c + 0.01905 * d + rng.normal(0, 10e-6, d.shape)
    T = np.column_stack([rng.uniform(0.45, 0.55, 1500), rng.uniform(-0.15, -0.05, 1500),
                         np.full(1500, 0.17)])
    f = fit_sphere(np.vstack([S, T]))
    assert np.linalg.norm(f.centre - c) < 3e-6 and abs(f.radius - 0.01905) < 3e-6
    assert f.inliers[len(S):].sum() == 0
    assert f.cov is not None and np.sqrt(f.cov[3, 3]) < 2e-6
    fk = fit_sphere(S, radius=0.01905)
    assert fk.radius == 0.01905 and np.linalg.norm(fk.centre - c) < 3e-6
    c2, r2 = fit_sphere_algebraic(S)
    assert np.linalg.norm(c2 - c) < 1e-4


def test_cylinder_partial_with_table():
    rng = np.random.default_rng(3)
    ax = np.array([1.0, 0.3, 0.05])
    ax /= np.linalg.norm(ax)
    u = np.cross(ax, [0, 0, 1.0])
    u /= np.linalg.norm(u)
    v = np.cross(ax, u)
    if v[2] < 0:
        v = -v
    r = 0.03015
    th = rng.uniform(-1.3, 1.3, 5000)  # upper half only, as seen from above
    s = rng.uniform(-0.05, 0.05, 5000)
    p0 = np.array([0.4, 0.0, 0.1])
    C = (p0 + np.outer(s, ax) + r * (np.outer(np.sin(th), u) + np.outer(np.cos(th), v))
         + rng.normal(0, 10e-6, (5000, 3)))
    T = np.column_stack([rng.uniform(0.3, 0.5, 2000), rng.uniform(-0.1, 0.1, 2000),
                         np.full(2000, p0[2] - r)])
    f = fit_cylinder(np.vstack([C, T]), radius_range=(0.02, 0.05))
    assert abs(abs(f.axis @ ax) - 1) < 1e-8
    assert abs(f.diameter - 2 * r) < 5e-6
    w = f.point - p0
    assert np.linalg.norm(w - (w @ ax) * ax) < 5e-6
    assert f.inliers[5000:].mean() < 0.01
