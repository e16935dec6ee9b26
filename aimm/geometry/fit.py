"""Robust geometric fits of circles (2D), spheres and cylinders.

Why geometric and not only algebraic: algebraic fits (Kasa, Taubin) minimise a distorted error
that is biased on short arcs — exactly what a laser profile of a calibration sphere is (an arc of
a few tens of degrees). The profiler TCP calibration turns a circle radius ``r`` into the
out-of-plane coordinate ``sqrt(R^2 - r^2)``, which amplifies any radius bias, so every fit here
runs: minimal-sample RANSAC (off-shape points: table, stray returns) -> algebraic fit of the
inliers -> geometric least squares (orthogonal distances, robust loss) -> re-gating of all points
at a multiple of the robust noise scale -> final geometric fit.

All functions take and return plain numpy arrays in the caller's units (SI in AIMM).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CircleFit", "SphereFit", "CylinderFit", "FitError",
    "fit_circle_algebraic", "fit_circle", "fit_sphere_algebraic", "fit_sphere", "fit_cylinder",
    "robust_sigma", "robust_cost", "robust_weights",
]


class FitError(ValueError):
    """A fit could not be computed (too few points, degenerate geometry)."""


@dataclass(frozen=True)
class CircleFit:
    centre: np.ndarray  # (2,)
    radius: float
    rms: float  # RMS orthogonal residual of the inliers
    inliers: np.ndarray  # (N,) bool over the input points
    sigma: float = 0.0  # robust noise scale (1.4826 MAD) of the inliers

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


@dataclass(frozen=True)
class SphereFit:
    centre: np.ndarray  # (3,)
    radius: float
    rms: float
    inliers: np.ndarray
    sigma: float = 0.0
    cov: np.ndarray | None = field(default=None, repr=False)  # covariance of (centre, radius)

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


@dataclass(frozen=True)
class CylinderFit:
    point: np.ndarray  # (3,) point on the axis (closest to the inlier centroid)
    axis: np.ndarray  # (3,) unit direction
    radius: float
    rms: float
    inliers: np.ndarray
    sigma: float = 0.0

    @property
    def diameter(self) -> float:
        return 2.0 * self.radius

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def robust_sigma(residuals: np.ndarray) -> float:
    """Gaussian-consistent noise scale from the median absolute deviation."""
    r = np.asarray(residuals, dtype=float)
    if r.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


def robust_cost(r: np.ndarray, loss: str, f: float) -> float:
    """Sum of the robust loss (scipy's conventions: ``linear``, ``soft_l1``, ``huber``)."""
    if loss == "soft_l1":
        return float(np.sum(2 * f * f * (np.sqrt(1 + (r / f) ** 2) - 1)))
    if loss == "huber":
        a = np.abs(r)
        return float(np.sum(np.where(a <= f, r * r, 2 * f * a - f * f)))
    return float(r @ r)


def robust_weights(r: np.ndarray, loss: str, f: float) -> np.ndarray:
    """IRLS weights of the robust loss: rho'(r^2) per residual."""
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1 + (r / f) ** 2)
    if loss == "huber":
        a = np.abs(r)
        return np.where(a <= f, 1.0, f / np.maximum(a, 1e-300))
    return np.ones_like(r)


@dataclass
class _LMResult:
    x: np.ndarray
    jac: np.ndarray
    fun: np.ndarray


def _lm(fun, x0: np.ndarray, jac=None, loss: str = "linear", f_scale: float = 1.0,
        max_iter: int = 50) -> _LMResult:
    """Small dense Levenberg-Marquardt with IRLS robust losses (soft_l1, huber, linear).

    Why not scipy.optimize.least_squares: its TRF solver takes an SVD of the full N x p Jacobian
    every iteration; for tens of thousands of points and p <= 5 the p x p normal equations are
    two orders of magnitude cheaper and just as accurate here.
    """
    def jac_fd(x, r):
        J = np.empty((len(r), len(x)))
        for i in range(len(x)):
            h = 1e-7 * max(1e-3, abs(x[i]))
            xp = x.copy()
            xp[i] += h
            J[:, i] = (fun(xp) - r) / h
        return J

    def weights(r):
        return robust_weights(r, loss, f_scale)

    def cost(r):
        return robust_cost(r, loss, f_scale)

    x = np.asarray(x0, dtype=float).copy()
    r = fun(x)
    J = jac(x) if jac is not None else jac_fd(x, r)
    c = cost(r)
    lam = 1e-4
    for _ in range(max_iter):
        w = weights(r)
        A = J.T @ (J * w[:, None])
        g = J.T @ (w * r)
        D = np.diag(np.maximum(np.diag(A), 1e-300))
        done = False
        while True:
            try:
                dx = -np.linalg.solve(A + lam * D, g)
            except np.linalg.LinAlgError:
                lam *= 10
                if lam > 1e12:
                    done = True
                    break
                continue
            xn = x + dx
            rn = fun(xn)
            cn = cost(rn)
            if np.isfinite(cn) and cn <= c:
                small = c - cn <= 1e-14 * max(c, 1e-300) or np.abs(dx).max() <= 1e-15 * max(1.0, np.abs(x).max())
                x, r, c = xn, rn, cn
                J = jac(x) if jac is not None else jac_fd(x, r)
                lam = max(lam / 10, 1e-12)
                done = small
                break
            lam *= 10
            if lam > 1e12:
                done = True
                break
        if done:
            break
    return _LMResult(x=x, jac=J, fun=r)


def _samples(gen: np.random.Generator, n: int, m: int, k: int) -> np.ndarray:
    """k random m-subsets of range(n) (rows with repeated indices dropped)."""
    idx = gen.integers(0, n, size=(k, m))
    s = np.sort(idx, axis=1)
    keep = np.all(s[:, 1:] != s[:, :-1], axis=1)
    return idx[keep] if keep.any() else np.tile(np.arange(m), (1, 1))


def _local_triples(gen: np.random.Generator, P: np.ndarray, k: int) -> np.ndarray:
    """Triples of nearby points along the first coordinate (a profile's scan order).

    Why: when the arc is a small part of the profile (a small sphere over a table), uniform
    triples almost never land on it together; an arc is contiguous along the scan, so triples
    from a random window do.
    """
    n = len(P)
    order = np.argsort(P[:, 0], kind="stable")
    span = gen.integers(4, max(5, n // 3), size=k)
    i0 = gen.integers(0, np.maximum(n - span, 1))
    i2 = np.minimum(i0 + span, n - 1)
    i1 = (i0 + i2) // 2
    keep = (i1 > i0) & (i2 > i1)
    return order[np.column_stack([i0, i1, i2])[keep]]


def _auto_threshold(points: np.ndarray) -> float:
    extent = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    return max(0.005 * extent, 1e-9)


# ------------------------------------------------------------------------------------ circle


def fit_circle_algebraic(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Taubin's algebraic circle fit (nearly unbiased on short arcs); returns (centre, radius)."""
    P = np.asarray(points, dtype=float)
    if P.shape[0] < 3:
        raise FitError("a circle needs at least 3 points")
    m = P.mean(axis=0)
    u = P - m
    z = (u ** 2).sum(axis=1)
    zm = z.mean()
    if zm <= 0:
        raise FitError("all points coincide")
    z0 = (z - zm) / (2.0 * np.sqrt(zm))
    Zm = np.column_stack([z0, u])
    _, s, Vt = np.linalg.svd(Zm, full_matrices=False)
    a = Vt[-1].copy()
    a[0] = a[0] / (2.0 * np.sqrt(zm))
    a = np.concatenate([a, [-zm * a[0]]])
    if abs(a[0]) < 1e-300:
        raise FitError("points are collinear: no circle")
    centre = -a[1:3] / (2.0 * a[0]) + m
    radius = np.sqrt(a[1] ** 2 + a[2] ** 2 - 4 * a[0] * a[3]) / (2.0 * abs(a[0]))
    if not np.isfinite(radius):
        raise FitError("degenerate circle")
    return centre, float(radius)


def _circles_from_triples(P: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
    bx, by = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    cx, cy = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
    d = 2.0 * (bx * cy - by * cx)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (cy * (bx ** 2 + by ** 2) - by * (cx ** 2 + cy ** 2)) / d
        uy = (bx * (cx ** 2 + cy ** 2) - cx * (bx ** 2 + by ** 2)) / d
    centres = np.column_stack([ux, uy]) + a
    radii = np.hypot(ux, uy)
    return centres, radii


def _refine_circle(P: np.ndarray, centre: np.ndarray, radius: float, loss: str,
                   f_scale: float) -> tuple[np.ndarray, float]:
    def fun(x):
        return np.hypot(P[:, 0] - x[0], P[:, 1] - x[1]) - x[2]

    def jac(x):
        d = P - x[:2]
        n = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)
        return np.column_stack([-d[:, 0] / n, -d[:, 1] / n, -np.ones(len(P))])

    x0 = np.array([centre[0], centre[1], radius], dtype=float)
    res = _lm(fun, x0, jac=jac, loss=loss, f_scale=f_scale)
    return res.x[:2].copy(), float(res.x[2])


def fit_circle(points: np.ndarray, *, threshold: float | None = None,
               max_radius: float | None = None, min_radius: float | None = None,
               ransac_iterations: int = 200, gate_sigmas: float = 4.0,
               rng: np.random.Generator | int | None = 0, robust: bool = True) -> CircleFit:
    """Robust geometric circle fit of (N, 2) points.

    threshold: RANSAC inlier distance (default 0.5 % of the point extent). max_radius /
    min_radius reject hypotheses outside a known range (e.g. a profile of a sphere of radius R
    can only be a circle of radius <= R). With ``robust=False`` all points are used.
    """
    P = np.asarray(points, dtype=float)
    P = P[np.all(np.isfinite(P), axis=1)] if P.ndim == 2 else P
    n = len(P)
    if n < 3:
        raise FitError(f"a circle needs at least 3 points, got {n}")
    tau = float(threshold) if threshold else _auto_threshold(P)
    inl = np.ones(n, dtype=bool)
    if robust and n > 6:
        gen = np.random.default_rng(rng)
        idx = np.vstack([_samples(gen, n, 3, ransac_iterations),
                         _local_triples(gen, P, ransac_iterations)])
        C, Rr = _circles_from_triples(P, idx)
        ok = np.isfinite(Rr)
        if max_radius is not None:
            ok &= Rr <= max_radius * 1.05 + tau
        if min_radius is not None:
            ok &= Rr >= min_radius * 0.95 - tau
        if ok.any():
            C, Rr = C[ok], Rr[ok]
            D = np.abs(np.hypot(P[None, :, 0] - C[:, 0, None], P[None, :, 1] - C[:, 1, None])
                       - Rr[:, None])
            counts = (D < tau).sum(axis=1)
            best = int(np.argmax(counts))
            if counts[best] >= 3:
                inl = D[best] < tau
    try:
        centre, radius = fit_circle_algebraic(P[inl])
    except FitError:
        centre, radius = fit_circle_algebraic(P)
        inl = np.ones(n, dtype=bool)
    loss = "soft_l1" if robust else "linear"
    centre, radius = _refine_circle(P[inl], centre, radius, loss, tau / 3.0)
    sigma = 0.0
    if robust:
        for _ in range(2):
            res = np.hypot(P[:, 0] - centre[0], P[:, 1] - centre[1]) - radius
            sigma = robust_sigma(res[inl])
            gate = max(gate_sigmas * sigma, 1e-12)
            new = np.abs(res) < gate
            if new.sum() < 3:
                break
            inl = new
            centre, radius = _refine_circle(P[inl], centre, radius, "linear", 1.0)
    res = np.hypot(P[inl, 0] - centre[0], P[inl, 1] - centre[1]) - radius
    sigma = robust_sigma(res) if robust else float(np.std(res))
    return CircleFit(centre=centre, radius=radius, rms=float(np.sqrt(np.mean(res ** 2))),
                     inliers=_expand(points, inl), sigma=sigma)


def _expand(original: np.ndarray, mask_on_finite: np.ndarray) -> np.ndarray:
    """Map an inlier mask over the finite rows back onto the caller's rows."""
    O = np.asarray(original, dtype=float)
    finite = np.all(np.isfinite(O), axis=1)
    if finite.all():
        return mask_on_finite
    out = np.zeros(len(O), dtype=bool)
    out[np.flatnonzero(finite)] = mask_on_finite
    return out


# ------------------------------------------------------------------------------------ sphere


def fit_sphere_algebraic(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Linear least-squares sphere (|p|^2 = 2 c.p + k); returns (centre, radius)."""
    P = np.asarray(points, dtype=float)
    if len(P) < 4:
        raise FitError("a sphere needs at least 4 points")
    m = P.mean(axis=0)
    U = P - m
    A = np.column_stack([2 * U, np.ones(len(U))])
    b = (U ** 2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:3]
    r2 = sol[3] + c @ c
    if not np.isfinite(r2) or r2 <= 0:
        raise FitError("degenerate sphere (coplanar points?)")
    return c + m, float(np.sqrt(r2))


def _spheres_from_quads(P: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Q = P[idx]  # (K, 4, 3)
    A = 2.0 * (Q[:, 1:] - Q[:, :1])  # (K, 3, 3)
    b = (Q[:, 1:] ** 2).sum(axis=2) - (Q[:, :1] ** 2).sum(axis=2)
    det = np.linalg.det(A)
    ok = np.abs(det) > 1e-18 * np.maximum(1.0, np.abs(A).max(axis=(1, 2)) ** 3)
    C = np.full((len(idx), 3), np.nan)
    if ok.any():
        C[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
    R = np.linalg.norm(Q[:, 0] - C, axis=1)
    return C, R


def fit_sphere(points: np.ndarray, *, radius: float | None = None, threshold: float | None = None,
               radius_range: tuple[float, float] | None = None, ransac_iterations: int = 300,
               gate_sigmas: float = 4.0, rng: np.random.Generator | int | None = 0,
               robust: bool = True) -> SphereFit:
    """Robust geometric sphere fit of (N, 3) points; ``radius`` fixes the radius if known."""
    P = np.asarray(points, dtype=float)
    P = P[np.all(np.isfinite(P), axis=1)]
    n = len(P)
    if n < 4:
        raise FitError(f"a sphere needs at least 4 points, got {n}")
    tau = float(threshold) if threshold else _auto_threshold(P)
    inl = np.ones(n, dtype=bool)
    if robust and n > 8:
        gen = np.random.default_rng(rng)
        idx = _samples(gen, n, 4, ransac_iterations)
        C, Rr = _spheres_from_quads(P, idx)
        ok = np.all(np.isfinite(C), axis=1)
        if radius is not None:
            ok &= np.abs(Rr - radius) < max(0.1 * radius, 3 * tau)
        if radius_range is not None:
            ok &= (Rr >= radius_range[0]) & (Rr <= radius_range[1])
        elif radius is None:  # a plane in the points looks like a huge sphere: bound by the extent
            ok &= Rr <= 0.5 * float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
        if ok.any():
            C, Rr = C[ok], Rr[ok]
            sub = P if n <= 4000 else P[gen.choice(n, 4000, replace=False)]
            D = np.abs(np.linalg.norm(sub[None] - C[:, None], axis=2) - Rr[:, None])
            best = int(np.argmax((D < tau).sum(axis=1)))
            inl = np.abs(np.linalg.norm(P - C[best], axis=1) - Rr[best]) < tau
            if inl.sum() < 4:
                inl = np.ones(n, dtype=bool)
    try:
        c0, r0 = fit_sphere_algebraic(P[inl])
    except FitError:
        c0, r0 = fit_sphere_algebraic(P)
    if radius is not None:
        r0 = radius
    x = np.concatenate([c0, [r0]])
    fixed_r = radius is not None

    def refine(x, Pin, loss, f_scale):
        def fun(v):
            r = radius if fixed_r else v[3]
            return np.linalg.norm(Pin - v[:3], axis=1) - r

        def jac(v):
            d = Pin - v[:3]
            nn = np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
            J = -d / nn
            return J if fixed_r else np.column_stack([J, -np.ones(len(Pin))])

        x0 = x[:3] if fixed_r else x
        res = _lm(fun, x0, jac=jac, loss=loss, f_scale=f_scale)
        out = np.concatenate([res.x, [radius]]) if fixed_r else res.x
        return out, res.jac

    x, J = refine(x, P[inl], "soft_l1" if robust else "linear", tau / 3.0)
    if robust:
        for _ in range(2):
            res = np.linalg.norm(P - x[:3], axis=1) - x[3]
            sigma = robust_sigma(res[inl])
            new = np.abs(res) < max(gate_sigmas * sigma, 1e-12)
            if new.sum() < 4:
                break
            inl = new
            x, J = refine(x, P[inl], "linear", 1.0)
    lo, hi = radius_range if radius_range is not None else (0.0, float(
        np.linalg.norm(P.max(axis=0) - P.min(axis=0))))
    if radius is None and not 0.9 * lo <= x[3] <= 1.1 * hi:
        # the refinement left the range the search allowed: a plane or another shape, not this
        raise FitError(f"no sphere in the points: the best fit (radius {x[3] * 1e3:.3f} mm) is "
                       f"outside the radius range {lo * 1e3:.3f}-{hi * 1e3:.3f} mm")
    res = np.linalg.norm(P[inl] - x[:3], axis=1) - x[3]
    dof = max(len(res) - J.shape[1], 1)
    s2 = float(res @ res) / dof
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = None
    return SphereFit(centre=x[:3].copy(), radius=float(x[3]), rms=float(np.sqrt(np.mean(res ** 2))),
                     inliers=_expand(points, inl), sigma=robust_sigma(res), cov=cov)


# ---------------------------------------------------------------------------------- cylinder


def _basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = d / np.linalg.norm(d)
    a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def _fibonacci_hemisphere(n: int) -> np.ndarray:
    i = np.arange(n) + 0.5
    z = i / n  # upper hemisphere (directions are sign-free)
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    r = np.sqrt(1 - z ** 2)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _direction_score(P: np.ndarray, d: np.ndarray, tau: float, r_lo: float, r_hi: float,
                     gen: np.random.Generator, k: int) -> tuple[int, np.ndarray, float]:
    u, v = _basis(d)
    Q = np.column_stack([P @ u, P @ v])
    idx = _samples(gen, len(Q), 3, k)
    C, R = _circles_from_triples(Q, idx)
    ok = np.isfinite(R) & (R >= r_lo) & (R <= r_hi)
    if not ok.any():
        return 0, np.zeros(2), 0.0
    C, R = C[ok], R[ok]
    D = np.abs(np.hypot(Q[None, :, 0] - C[:, 0, None], Q[None, :, 1] - C[:, 1, None]) - R[:, None])
    counts = (D < tau).sum(axis=1)
    b = int(np.argmax(counts))
    return int(counts[b]), C[b], float(R[b])


def fit_cylinder(points: np.ndarray, *, radius: float | None = None,
                 radius_range: tuple[float, float] | None = None,
                 axis_hint: np.ndarray | None = None, threshold: float | None = None,
                 gate_sigmas: float = 4.0, rng: np.random.Generator | int | None = 0,
                 n_directions: int = 400) -> CylinderFit:
    """Robust cylinder fit of (N, 3) points (partial arcs are fine).

    The axis is searched globally: for each direction on a hemisphere grid the points are
    projected onto the orthogonal plane and scored by a RANSAC circle; the best directions are
    refined on a finer grid, then all five cylinder parameters (axis direction, axis position,
    radius) by geometric least squares with re-gating. ``radius`` fixes a known radius;
    ``radius_range`` bounds the search (strongly recommended when a table is in the scan, since
    a plane looks like a huge-radius cylinder).
    """
    P = np.asarray(points, dtype=float)
    P = P[np.all(np.isfinite(P), axis=1)]
    n = len(P)
    if n < 6:
        raise FitError(f"a cylinder needs at least 6 points, got {n}")
    gen = np.random.default_rng(rng)
    tau = float(threshold) if threshold else _auto_threshold(P)
    extent = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    if radius is not None:
        r_lo, r_hi = 0.9 * radius, 1.1 * radius
    elif radius_range is not None:
        r_lo, r_hi = radius_range
    else:
        r_lo, r_hi = 0.0, extent
    centroid = P.mean(axis=0)
    P0 = P - centroid
    sub = P0 if n <= 1500 else P0[gen.choice(n, 1500, replace=False)]
    dirs = list(_fibonacci_hemisphere(n_directions))
    if axis_hint is not None:
        dirs.insert(0, np.asarray(axis_hint, dtype=float) / np.linalg.norm(axis_hint))
    scores = [(_direction_score(sub, d, tau, r_lo, r_hi, gen, 40)[0], i) for i, d in enumerate(dirs)]
    scores.sort(reverse=True)
    step = np.sqrt(2 * np.pi / n_directions)  # grid spacing (rad)
    best = None
    for _, i in scores[:4]:
        d0 = dirs[i]
        u, v = _basis(d0)
        for a in np.linspace(-step, step, 5):
            for b in np.linspace(-step, step, 5):
                d = d0 + a * u + b * v
                d /= np.linalg.norm(d)
                cnt, c2, r = _direction_score(sub, d, tau, r_lo, r_hi, gen, 60)
                if best is None or cnt > best[0]:
                    best = (cnt, d, c2, r)
    if best is None or best[0] < 6:
        raise FitError("no cylinder found in the points (check the radius range)")
    _, d, c2, r = best
    u, v = _basis(d)
    pt = c2[0] * u + c2[1] * v
    dist = _cyl_dist(P0, pt, d)
    inl = np.abs(dist - r) < 2 * tau

    def refine(pt, d, r, Pin, loss, f_scale):
        u, v = _basis(d)

        def unpack(x):
            dd = d + x[0] * u + x[1] * v
            dd /= np.linalg.norm(dd)
            return pt + x[2] * u + x[3] * v, dd, (radius if radius is not None else x[4])

        def fun(x):
            p, dd, rr = unpack(x)
            return _cyl_dist(Pin, p, dd) - rr

        x0 = np.zeros(4 if radius is not None else 5)
        if radius is None:
            x0[4] = r
        res = _lm(fun, x0, loss=loss, f_scale=f_scale)
        return unpack(res.x)

    pt, d, r = refine(pt, d, r, P0[inl], "soft_l1", tau / 3.0)
    for _ in range(2):
        res = _cyl_dist(P0, pt, d) - r
        sigma = robust_sigma(res[inl])
        new = np.abs(res) < max(gate_sigmas * sigma, 1e-12)
        if new.sum() < 6:
            break
        inl = new
        pt, d, r = refine(pt, d, r, P0[inl], "linear", 1.0)
    if radius is None and not 0.9 * r_lo <= r <= 1.1 * r_hi:
        # the refinement left the range the search allowed: a plane or another shape, not this
        raise FitError(f"no cylinder in the points: the best fit (radius {r * 1e3:.3f} mm) is "
                       f"outside the radius range {r_lo * 1e3:.3f}-{r_hi * 1e3:.3f} mm")
    res = _cyl_dist(P0[inl], pt, d) - r
    # report the axis point closest to the inlier centroid, in the caller's frame
    m = P0[inl].mean(axis=0)
    pt = pt + ((m - pt) @ d) * d
    if d[np.argmax(np.abs(d))] < 0:
        d = -d
    return CylinderFit(point=pt + centroid, axis=d, radius=float(r),
                       rms=float(np.sqrt(np.mean(res ** 2))), inliers=_expand(points, inl),
                       sigma=robust_sigma(res))


def _cyl_dist(P: np.ndarray, p: np.ndarray, d: np.ndarray) -> np.ndarray:
    w = P - p
    return np.linalg.norm(w - np.outer(w @ d, d), axis=1)
