"""Find the calibration board's plane in a laser cloud, automatically.

Why it is not "the biggest RANSAC plane" (what a naive reading of the seed gives): in a real cell
the board is the *smallest* plane in the scan: the back wall, the floor and cabinet doors behind
it are far bigger, black squares return nothing (the seed's Fig. 7) so the board is a lattice of
white squares, and beams that straddle the board edge return a range mixed between board and
background. What we know and use:

1. The background is static while the board moves between views: points whose voxel is occupied
   in most views are background. They are not deleted (the board pivots about a point that all
   views share) but plane hypotheses are drawn from the moving points only.
2. The board's size: each hypothesis' inliers are split into connected patches in the plane; a
   patch is the board only if its minimum-area rectangle matches the board's outer size.
3. Mixed edge beams lie off the plane, so the final least-squares refit with a robust
   (MAD-based) threshold drops them; ``select_predicted`` later re-selects points strictly inside
   the board outline once a first calibration predicts where the board is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from aimm.calibration.laser_camera_dataset import BoardSpec
from aimm.geometry.planes import Plane, fit_plane, ransac_plane
from aimm.geometry.transforms import invert, transform_points


@dataclass
class BoardPlaneResult:
    plane: Plane  # in the laser frame, normal towards the scanner
    ransac_plane: Plane  # the raw RANSAC plane (the seed's estimate)
    inliers: np.ndarray  # indices into the view's points
    size_m: tuple[float, float]  # measured extent of the patch (long, short)
    rms_m: float
    static_fraction: float


def static_mask(clouds: Sequence[np.ndarray], voxel: float = 0.04,
                min_fraction: float = 0.5) -> list[np.ndarray]:
    """Per view, True where the point's voxel is occupied in at least ``min_fraction`` of views."""
    k = len(clouds)
    if k < 3:
        return [np.zeros(len(c), bool) for c in clouds]
    keys_per_view = []
    for c in clouds:
        idx = np.floor(c / voxel).astype(np.int64)
        keys_per_view.append((idx[:, 0] * 73856093) ^ (idx[:, 1] * 19349663) ^ (idx[:, 2] * 83492791))
    uniq = [np.unique(k_) for k_ in keys_per_view]
    allk, counts = np.unique(np.concatenate(uniq), return_counts=True)
    need = max(2, int(np.ceil(min_fraction * k)))
    static_keys = allk[counts >= need]
    return [np.isin(kv, static_keys) for kv in keys_per_view]


def _in_plane_coords(plane: Plane, pts: np.ndarray) -> np.ndarray:
    n = plane.normal
    a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    return np.stack([pts @ a, pts @ b], axis=1)


def _patches(uv: np.ndarray, cell: float, min_points: int) -> list[np.ndarray]:
    """Connected patches (8-connected after one dilation) of 2D points, as index arrays."""
    lo = uv.min(axis=0)
    ij = np.floor((uv - lo) / cell).astype(np.int64)
    shape = ij.max(axis=0) + 3
    if shape[0] * shape[1] > 25_000_000:  # absurd extent: coarsen
        return _patches(uv, cell * 2, min_points)
    occ = np.zeros((int(shape[1]), int(shape[0])), np.uint8)
    occ[ij[:, 1] + 1, ij[:, 0] + 1] = 1
    occ = cv2.dilate(occ, np.ones((3, 3), np.uint8))
    n, lab = cv2.connectedComponents(occ, connectivity=8)
    labels = lab[ij[:, 1] + 1, ij[:, 0] + 1]
    order = np.argsort(labels, kind="stable")
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    out = [g for g in np.split(order, splits) if len(g) >= min_points]
    return out


def _robust_refit(pts: np.ndarray, plane: Plane, noise: float) -> tuple[Plane, np.ndarray]:
    keep = np.ones(len(pts), bool)
    for _ in range(4):
        d = plane.distance(pts)
        mad = 1.4826 * np.median(np.abs(d[keep] - np.median(d[keep])))
        thr = max(3.0 * mad, 2.0 * noise, 0.0015)
        new_keep = np.abs(d) < thr
        if new_keep.sum() < 10:
            break
        plane = fit_plane(pts[new_keep])
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
    return plane, keep


def find_board_plane(points: np.ndarray, board: BoardSpec | tuple[float, float],
                     static: np.ndarray | None = None,
                     noise: float = 0.0015, rng: np.random.Generator | None = None,
                     max_planes: int = 6, size_tolerance: float = 0.2) -> tuple[BoardPlaneResult | None, str]:
    """Best board candidate in one cloud, or (None, reason).

    ``board`` is a chessboard spec or just the (width, height) of a plain flat board, m.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    P = np.asarray(points, dtype=float)
    if len(P) < 50:
        return None, f"only {len(P)} laser points"
    static = np.zeros(len(P), bool) if static is None else static
    if isinstance(board, BoardSpec):
        W, H = sorted(board.outer_size, reverse=True)
        cell = max(0.02, 0.6 * board.square)
    else:
        W, H = sorted((float(board[0]), float(board[1])), reverse=True)
        cell = 0.02
    thr = max(3.0 * noise, 0.004)
    pool = np.flatnonzero(~static)
    if len(pool) < 30:
        pool = np.arange(len(P))
    best, best_score, seen_sizes = None, np.inf, []
    for _ in range(max_planes):
        if len(pool) < 30:
            break
        try:
            rr = ransac_plane(P[pool], thr, rng=rng, max_iterations=400, refit=False)
        except ValueError:
            break
        hyp = rr.plane
        dyn_in = pool[rr.inliers]
        pool = pool[~rr.inliers]
        if len(dyn_in) < 30:
            continue
        near = np.flatnonzero(np.abs(hyp.distance(P)) < thr)  # static points too (pivot overlap)
        uv_near = _in_plane_coords(hyp, P[near])
        uv = _in_plane_coords(hyp, P[dyn_in])
        for patch in _patches(uv, cell, 30):
            (cx, cy), (rw, rh), ang = cv2.minAreaRect(uv[patch].astype(np.float32))
            w, h = sorted((rw, rh), reverse=True)
            seen_sizes.append((w, h))
            if not (w <= W * (1 + size_tolerance) + 0.02 and h <= H * (1 + size_tolerance) + 0.02
                    and w >= W * 0.6 and h >= H * 0.6):
                continue
            a = np.deg2rad(ang)
            loc = (uv_near - [cx, cy]) @ np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            idx = near[(np.abs(loc[:, 0]) <= rw / 2 + 0.5 * cell) & (np.abs(loc[:, 1]) <= rh / 2 + 0.5 * cell)]
            sfrac = float(static[idx].mean())
            if sfrac >= 0.6:
                continue
            score = max(abs(w - W) / W, abs(h - H) / H) + 0.5 * sfrac
            if score < best_score:
                best_score = score
                plane, keep = _robust_refit(P[idx], fit_plane(P[idx]), noise)
                d = plane.distance(P[idx[keep]])
                best = BoardPlaneResult(plane.oriented_towards(), hyp.oriented_towards(), idx[keep],
                                        (float(w), float(h)), float(np.sqrt(np.mean(d * d))), sfrac)
    if best is None:
        sizes = ", ".join(f"{w:.2f}x{h:.2f}" for w, h in sorted(seen_sizes, key=lambda s: -s[0] * s[1])[:4])
        return None, (f"no plane patch of the board's size {W:.2f}x{H:.2f} m found"
                      + (f" (patches seen: {sizes} m)" if sizes else ""))
    return best, ""


def find_board_planes(clouds: Sequence[np.ndarray], board: BoardSpec | tuple[float, float], noise: float = 0.0015,
                      seed: int = 0) -> list[tuple[BoardPlaneResult | None, str]]:
    """Board plane per view, using that the background is the same in every view."""
    masks = static_mask(clouds)
    rng = np.random.default_rng(seed)
    return [find_board_plane(c, board, m, noise, rng) for c, m in zip(clouds, masks)]


def select_predicted(points: np.ndarray, T_laser_board: np.ndarray, board: BoardSpec,
                     tolerance: float = 0.02, margin: float = 0.01) -> np.ndarray:
    """Indices of points within ``tolerance`` of the predicted board and inside its outline
    shrunk by ``margin`` (drops mixed edge beams that happen to fall near the plane)."""
    Q = transform_points(invert(T_laser_board), np.asarray(points, dtype=float))
    c = board.outer_corners()
    ok = ((np.abs(Q[:, 2]) < tolerance) & (Q[:, 0] > c[0, 0] + margin) & (Q[:, 0] < c[1, 0] - margin)
          & (Q[:, 1] > c[0, 1] + margin) & (Q[:, 1] < c[2, 1] - margin))
    return np.flatnonzero(ok)
