"""Planes: least-squares fit, RANSAC, point-to-plane distances, change of frame.

Why a small module: board-plane calibration (laser–camera, robot–laser) and the fused-scan
normals all reduce to "which plane do these points lie on, and how far is each point from it".
Convention: a plane is ``n · x = d`` with ``|n| = 1``; ``d`` is the signed distance of the
origin's projection (the plane's offset along ``n``). Sign: callers choose; ``oriented_towards``
flips ``n`` so the plane faces a viewpoint (a sensor sees the side its normal points to).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Plane:
    normal: np.ndarray  # (3,) unit
    d: float  # n . x = d

    def __post_init__(self) -> None:
        n = np.asarray(self.normal, dtype=float).reshape(3)
        norm = np.linalg.norm(n)
        if not np.isfinite(norm) or norm == 0:
            raise ValueError("plane normal must be a non-zero finite vector")
        object.__setattr__(self, "normal", n / norm)
        object.__setattr__(self, "d", float(self.d) / norm)

    @classmethod
    def from_point_normal(cls, point: np.ndarray, normal: np.ndarray) -> "Plane":
        n = np.asarray(normal, dtype=float).reshape(3)
        n = n / np.linalg.norm(n)
        return cls(n, float(n @ np.asarray(point, dtype=float).reshape(3)))

    @classmethod
    def from_pose(cls, T: np.ndarray) -> "Plane":
        """The z = 0 plane of a frame whose pose is ``T`` (e.g. a board from solvePnP): seed eq. 2."""
        n = T[:3, 2]
        return cls(n, float(n @ T[:3, 3]))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (N,) of points (N,3) to the plane."""
        return np.asarray(points, dtype=float).reshape(-1, 3) @ self.normal - self.d

    def project(self, points: np.ndarray) -> np.ndarray:
        P = np.asarray(points, dtype=float).reshape(-1, 3)
        return P - np.outer(self.distance(P), self.normal)

    def flipped(self) -> "Plane":
        return Plane(-self.normal, -self.d)

    def oriented_towards(self, viewpoint: np.ndarray | None = None) -> "Plane":
        """Same plane with the normal pointing to ``viewpoint`` (default: the frame origin)."""
        v = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=float)
        return self if (v @ self.normal - self.d) >= 0 else self.flipped()

    def transformed(self, T_a_b: np.ndarray) -> "Plane":
        """This plane (given in frame b) expressed in frame a (seed eq. 7: pi_a = H^-T pi_b)."""
        R, t = T_a_b[:3, :3], T_a_b[:3, 3]
        n = R @ self.normal
        return Plane(n, self.d + float(n @ t))

    def as_vector(self) -> np.ndarray:
        """Homogeneous 4-vector ``[n, -d]`` (``pi . [x, 1] = 0``), the seed's notation."""
        return np.concatenate([self.normal, [-self.d]])

    def angle_to(self, other: "Plane") -> float:
        """Angle (rad) between the two normals, ignoring orientation."""
        return float(np.arccos(np.clip(abs(self.normal @ other.normal), 0.0, 1.0)))


def fit_plane(points: np.ndarray, weights: np.ndarray | None = None) -> Plane:
    """Total least-squares plane (smallest singular vector of the centred points)."""
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(P) < 3:
        raise ValueError(f"need at least 3 points to fit a plane, got {len(P)}")
    if weights is None:
        c = P.mean(axis=0)
        _, _, Vt = np.linalg.svd(P - c, full_matrices=False)
    else:
        w = np.asarray(weights, dtype=float).reshape(-1)
        c = (w[:, None] * P).sum(axis=0) / w.sum()
        _, _, Vt = np.linalg.svd(np.sqrt(w)[:, None] * (P - c), full_matrices=False)
    n = Vt[2]
    return Plane(n, float(n @ c))


def plane_rms(plane: Plane, points: np.ndarray) -> float:
    d = plane.distance(points)
    return float(np.sqrt(np.mean(d * d))) if len(d) else float("nan")


@dataclass
class RansacResult:
    plane: Plane
    inliers: np.ndarray  # bool mask (N,)
    iterations: int


def ransac_plane(points: np.ndarray, threshold: float, rng: np.random.Generator | None = None,
                 max_iterations: int = 500, confidence: float = 0.999, refit: bool = True,
                 min_inliers: int = 3) -> RansacResult:
    """RANSAC plane (the seed's laser-side plane fit), with adaptive iteration count.

    ``refit`` re-estimates the plane by least squares on the inliers (twice, tightening the set):
    the seed used the raw RANSAC plane, which is only as good as three sampled points.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    n_pts = len(P)
    if n_pts < 3:
        raise ValueError(f"need at least 3 points for RANSAC, got {n_pts}")
    rng = np.random.default_rng(0) if rng is None else rng
    best_count, best = -1, None
    needed = max_iterations
    it = 0
    batch = 64
    while it < min(needed, max_iterations):
        idx = rng.integers(0, n_pts, size=(batch, 3))
        a, b, c = P[idx[:, 0]], P[idx[:, 1]], P[idx[:, 2]]
        nrm = np.cross(b - a, c - a)
        ln = np.linalg.norm(nrm, axis=1)
        ok = ln > 1e-12
        nrm = nrm[ok] / ln[ok, None]
        dd = np.einsum("ij,ij->i", nrm, a[ok])
        if len(nrm):
            # Score in chunks to bound memory (points x hypotheses).
            sample = P if n_pts <= 20000 else P[rng.choice(n_pts, 20000, replace=False)]
            counts = (np.abs(sample @ nrm.T - dd) < threshold).sum(axis=0)
            k = int(np.argmax(counts))
            if counts[k] > best_count:
                best_count = int(counts[k])
                best = (nrm[k], dd[k])
                frac = best_count / len(sample)
                if frac > 0:
                    denom = np.log(max(1e-12, 1.0 - frac ** 3))
                    needed = int(np.ceil(np.log(1.0 - confidence) / denom)) if denom < 0 else 0
        it += batch
    if best is None:
        raise ValueError("RANSAC found no plane (degenerate points)")
    plane = Plane(best[0], best[1])
    inl = np.abs(plane.distance(P)) < threshold
    if refit:
        for _ in range(2):
            if inl.sum() < max(3, min_inliers):
                break
            plane = fit_plane(P[inl])
            inl = np.abs(plane.distance(P)) < threshold
    return RansacResult(plane, inl, it)
