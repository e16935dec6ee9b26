"""Vectorised ray casting against the scene: the one geometric core every sim sensor shares.

Why one caster for cameras, the laser scanner and the profiler: the sensors then disagree only
where their physics differ (noise, footprint, quantisation), never because two renderers model
the same box differently — which matters when methods fuse data from several sensors.

Speed comes from three things: all rays of one object are intersected in one numpy pass; each
object is first culled by its bounding sphere (one mat-vec when the rays share an origin, as a
camera's do); and shading attributes (normal, texture colour) are computed afterwards, only for
the rays each object finally won. Textures are sampled bilinearly from a mip pyramid chosen by
the ray footprint (``pixel_angle``), i.e. area-sampled, so a QR code's module edges are
anti-aliased the way a real pixel integrates them rather than aliased by point sampling.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from primitives.sim.scene import Box, Cylinder, Plane, Scene, SceneObject, Sphere

EPS = 1e-9
_GREY_W = np.array([0.114, 0.587, 0.299], dtype=np.float32)  # BGR -> luma (ITU-R BT.601)


@dataclass
class Hits:
    """Result of ``cast`` for N rays. Misses: t = inf, obj_index = -1, other fields 0/nan."""

    t: np.ndarray  # (N,) distance along the (unit) ray, m
    obj_index: np.ndarray  # (N,) int index into scene.objects, -1 = miss
    normal: np.ndarray  # (N,3) world unit normal, facing the ray origin
    uv: np.ndarray  # (N,2) texture coords in [0,1] on planes (u right, v down); nan elsewhere
    color: np.ndarray  # (N,3) float32 BGR 0..255 (texture or material colour)
    reflectivity: np.ndarray  # (N,) effective laser/IR reflectivity 0..1 (0 = dark, no return)
    cos_incidence: np.ndarray  # (N,) |cos| of the angle between ray and normal
    points: np.ndarray  # (N,3) world hit points (nan for misses)

    @property
    def hit(self) -> np.ndarray:
        return self.obj_index >= 0


def bounding_radius(obj: SceneObject) -> float:
    if isinstance(obj, Plane):
        return 0.5 * float(np.hypot(*obj.size))
    if isinstance(obj, Box):
        return 0.5 * float(np.linalg.norm(obj.size))
    if isinstance(obj, Cylinder):
        return float(np.hypot(obj.radius, obj.height / 2.0))
    if isinstance(obj, Sphere):
        return float(obj.radius)
    raise TypeError(f"cannot ray-cast {type(obj).__name__}")


# ------------------------------------------------------------------ per-shape intersections
# Each takes local origin(s) o ((3,) or (n,3)) and local directions d (n,3); returns (t, part)
# with t = inf where missed.


def _col(o: np.ndarray, i: int) -> np.ndarray | float:
    return o[..., i]


def _hit_plane(obj: Plane, o: np.ndarray, d: np.ndarray):
    dz = d[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -_col(o, 2) / dz
        x = _col(o, 0) + t * d[:, 0]
        y = _col(o, 1) + t * d[:, 1]
    ok = (t > EPS) & (np.abs(x) <= obj.size[0] / 2.0) & (np.abs(y) <= obj.size[1] / 2.0)
    return np.where(ok, t, np.inf), None


def _hit_box(obj: Box, o: np.ndarray, d: np.ndarray):
    h = np.asarray(obj.size, dtype=float) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (-h - o) * inv
        t2 = (h - o) * inv
    tlo = np.minimum(t1, t2)
    thi = np.maximum(t1, t2)
    tlo = np.nan_to_num(tlo, nan=-np.inf)
    thi = np.nan_to_num(thi, nan=np.inf)
    part = np.argmax(tlo, axis=1)
    tmin = tlo[np.arange(len(d)), part]
    tmax = thi.min(axis=1)
    ok = (tmax >= tmin) & (tmax > EPS)
    inside = tmin <= EPS
    t = np.where(inside, tmax, tmin)
    if np.any(inside & ok):  # origin inside the box: the exit face
        part = np.where(inside, np.argmin(thi, axis=1), part)
    return np.where(ok, t, np.inf), part.astype(np.int8)


def _hit_cylinder(obj: Cylinder, o: np.ndarray, d: np.ndarray):
    R, hh = obj.radius, obj.height / 2.0
    ox, oy, oz = _col(o, 0), _col(o, 1), _col(o, 2)
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = ox * d[:, 0] + oy * d[:, 1]
    c = ox * ox + oy * oy - R * R
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.sqrt(np.maximum(disc, 0.0))
        ts0 = (-b - s) / a
        ts1 = (-b + s) / a
        ts0 = np.where((disc >= 0) & (a > 1e-18), ts0, np.inf)
        ts1 = np.where((disc >= 0) & (a > 1e-18), ts1, np.inf)
        ts0 = np.where((ts0 > EPS) & (np.abs(oz + ts0 * d[:, 2]) <= hh), ts0, np.inf)
        ts1 = np.where((ts1 > EPS) & (np.abs(oz + ts1 * d[:, 2]) <= hh), ts1, np.inf)
        t_side = np.minimum(ts0, ts1)
        tt = (hh - oz) / d[:, 2]
        tb = (-hh - oz) / d[:, 2]
    def cap(tc):
        x = ox + tc * d[:, 0]
        y = oy + tc * d[:, 1]
        return np.where((tc > EPS) & (x * x + y * y <= R * R), tc, np.inf)
    t_top = cap(np.nan_to_num(tt, nan=np.inf))
    t_bot = cap(np.nan_to_num(tb, nan=np.inf))
    stack = np.stack([t_side, t_top, t_bot], axis=1)
    part = np.argmin(stack, axis=1)
    return stack[np.arange(len(d)), part], part.astype(np.int8)


def _hit_sphere(obj: Sphere, o: np.ndarray, d: np.ndarray):
    R = obj.radius
    b = (o * d).sum(axis=1) if o.ndim == 2 else d @ o
    c = (o * o).sum(axis=-1) - R * R
    disc = b * b - c
    s = np.sqrt(np.maximum(disc, 0.0))
    t = -b - s
    t = np.where(t > EPS, t, -b + s)
    return np.where((disc >= 0) & (t > EPS), t, np.inf), None


_HIT = {Plane: _hit_plane, Box: _hit_box, Cylinder: _hit_cylinder, Sphere: _hit_sphere}


def _local_normal(obj: SceneObject, p: np.ndarray, part: np.ndarray | None) -> np.ndarray:
    n = np.zeros_like(p)
    if isinstance(obj, Plane):
        n[:, 2] = 1.0
    elif isinstance(obj, Box):
        ax = part.astype(np.intp)
        rows = np.arange(len(p))
        n[rows, ax] = np.sign(p[rows, ax])
    elif isinstance(obj, Cylinder):
        side = part == 0
        r = np.hypot(p[:, 0], p[:, 1])
        r = np.where(r > 0, r, 1.0)
        n[:, 0] = np.where(side, p[:, 0] / r, 0.0)
        n[:, 1] = np.where(side, p[:, 1] / r, 0.0)
        n[:, 2] = np.where(part == 1, 1.0, np.where(part == 2, -1.0, 0.0))
    elif isinstance(obj, Sphere):
        n = p / obj.radius
    return n


# ------------------------------------------------------------------------ texture sampling

_PYRAMIDS: dict[int, tuple[np.ndarray, list[np.ndarray]]] = {}


def texture_pyramid(tex: np.ndarray) -> list[np.ndarray]:
    """Mip pyramid (float32, level 0 = the texture) made with area averaging; cached per array."""
    key = id(tex)
    hit = _PYRAMIDS.get(key)
    if hit is not None and hit[0] is tex:
        return hit[1]
    levels = [np.ascontiguousarray(tex, dtype=np.float32)]
    while min(levels[-1].shape[:2]) > 2:
        h, w = levels[-1].shape[:2]
        levels.append(cv2.resize(levels[-1], (max(1, w // 2), max(1, h // 2)),
                                 interpolation=cv2.INTER_AREA))
    if len(_PYRAMIDS) > 256:
        _PYRAMIDS.clear()
    _PYRAMIDS[key] = (tex, levels)
    return levels


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    x = np.clip(u * w - 0.5, 0.0, w - 1.0)
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0 = np.minimum(x.astype(np.intp), w - 2) if w > 1 else np.zeros(len(x), np.intp)
    y0 = np.minimum(y.astype(np.intp), h - 2) if h > 1 else np.zeros(len(y), np.intp)
    fx = (x - x0)[:, None].astype(np.float32)
    fy = (y - y0)[:, None].astype(np.float32)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bot = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def sample_texture(tex: np.ndarray, u: np.ndarray, v: np.ndarray,
                   footprint_texels: np.ndarray | None = None) -> np.ndarray:
    """BGR float32 samples at (u right, v down) in [0,1]; trilinear over the mip pyramid when a
    per-sample footprint (in level-0 texels) is given, so a sample averages ~its footprint."""
    levels = texture_pyramid(tex)
    if footprint_texels is None or len(levels) == 1:
        return _bilinear(levels[0], u, v)
    lev = np.clip(np.log2(np.maximum(footprint_texels, 1.0)), 0.0, len(levels) - 1.0)
    l0 = np.floor(lev).astype(np.intp)
    frac = (lev - l0).astype(np.float32)[:, None]
    out = np.empty((len(u), 3), dtype=np.float32)
    for L in np.unique(l0):
        m = l0 == L
        a = _bilinear(levels[L], u[m], v[m])
        if L + 1 < len(levels):
            b = _bilinear(levels[L + 1], u[m], v[m])
            a = a * (1 - frac[m]) + b * frac[m]
        out[m] = a
    return out


def dark_factor(grey: np.ndarray, threshold: float) -> np.ndarray:
    """0 below ``threshold`` (no return), 1 above 2x threshold, linear between: the fraction of
    the nominal reflectivity a surface of this visible grey level returns."""
    thr = max(float(threshold), 1e-6)
    return np.clip((grey - thr) / thr, 0.0, 1.0)


# -------------------------------------------------------------------------------- the cast


def cast(scene: Scene, origins: np.ndarray, dirs: np.ndarray, pixel_angle: float | np.ndarray | None = None,
         ignore: set[str] | frozenset[str] = frozenset(), shade: bool = True) -> Hits:
    """Cast N rays (unit ``dirs`` (N,3), ``origins`` (3,) shared or (N,3)) into ``scene``.

    ``pixel_angle`` (rad, scalar or (N,)) is the angular footprint of each ray, used to
    area-sample textures; None = point sampling (bilinear at full texture resolution).
    ``shade=False`` skips normals/colours (only t, obj_index, points are filled).
    """
    dirs = np.asarray(dirs, dtype=float).reshape(-1, 3)
    origins = np.asarray(origins, dtype=float)
    shared = origins.ndim == 1
    n = len(dirs)
    best_t = np.full(n, np.inf)
    best_obj = np.full(n, -1, dtype=np.int32)
    best_part = np.zeros(n, dtype=np.int8)
    for k, obj in enumerate(scene.objects):
        if obj.name in ignore:
            continue
        fn = _HIT.get(type(obj))
        if fn is None:
            for cls, f in _HIT.items():
                if isinstance(obj, cls):
                    fn = f
                    break
            else:
                continue
        T = np.asarray(obj.T_world_obj, dtype=float)
        R, c = T[:3, :3], T[:3, 3]
        r = bounding_radius(obj)
        if shared:
            oc = c - origins
            tca = dirs @ oc
            d2 = oc @ oc - tca * tca
        else:
            oc = c - origins
            tca = np.einsum("ij,ij->i", oc, dirs)
            d2 = np.einsum("ij,ij->i", oc, oc) - tca * tca
        cand = (d2 <= r * r) & (tca + r > 0) & (tca - r < best_t)
        idx = np.flatnonzero(cand)
        if idx.size == 0:
            continue
        d_loc = dirs[idx] @ R
        o_loc = (origins - c) @ R if shared else (origins[idx] - c) @ R
        t, part = fn(obj, o_loc, d_loc)
        better = t < best_t[idx]
        if not better.any():
            continue
        w = idx[better]
        best_t[w] = t[better]
        best_obj[w] = k
        if part is not None:
            best_part[w] = part[better]

    hit = best_obj >= 0
    o_all = origins if shared else origins
    points = np.full((n, 3), np.nan)
    if shared:
        points[hit] = origins + best_t[hit, None] * dirs[hit]
    else:
        points[hit] = o_all[hit] + best_t[hit, None] * dirs[hit]
    normal = np.zeros((n, 3))
    uv = np.full((n, 2), np.nan)
    color = np.zeros((n, 3), dtype=np.float32)
    refl = np.zeros(n)
    cosi = np.zeros(n)
    if shade and hit.any():
        order = np.flatnonzero(hit)
        objs = best_obj[order]
        for k in np.unique(objs):
            obj = scene.objects[k]
            w = order[objs == k]
            T = np.asarray(obj.T_world_obj, dtype=float)
            R, c = T[:3, :3], T[:3, 3]
            p_loc = (points[w] - c) @ R
            n_loc = _local_normal(obj, p_loc, best_part[w])
            nw = n_loc @ R.T
            dw = dirs[w]
            dn = np.einsum("ij,ij->i", nw, dw)
            nw = np.where(dn[:, None] > 0, -nw, nw)  # face the ray origin
            normal[w] = nw
            cosi[w] = np.abs(dn)
            mat = obj.material
            if isinstance(obj, Plane):
                uu = p_loc[:, 0] / obj.size[0] + 0.5
                vv = 0.5 - p_loc[:, 1] / obj.size[1]
                uv[w, 0] = uu
                uv[w, 1] = vv
            if isinstance(obj, Plane) and mat.texture is not None:
                tex = mat.texture
                if tex.ndim == 2:
                    tex = np.repeat(tex[:, :, None], 3, axis=2)
                    mat.texture = tex
                fp = None
                if pixel_angle is not None:
                    pa = pixel_angle if np.isscalar(pixel_angle) else np.asarray(pixel_angle)[w]
                    texels_per_m = max(tex.shape[1] / obj.size[0], tex.shape[0] / obj.size[1])
                    fp = best_t[w] * pa / np.maximum(cosi[w], 0.05) * texels_per_m
                col = sample_texture(tex, uu, vv, fp)
            else:
                col = np.broadcast_to(np.asarray(mat.color, dtype=np.float32), (len(w), 3))
            color[w] = col
            grey = col @ _GREY_W
            refl[w] = mat.reflectivity * dark_factor(grey, mat.dark_threshold)
    return Hits(best_t, best_obj, normal, uv, color, refl, cosi, points)
