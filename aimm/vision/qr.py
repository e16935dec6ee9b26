"""QR code decoding with corners in the code's own order, refined to sub-pixel accuracy.

Why not ``pyzbar.decode``: it returns the convex hull of zbar's points, re-ordered by where they
lie in the image, so a code seen upside down gets its corners swapped. zbar itself reports the
corners in code order (top-left, bottom-left, bottom-right, top-right, from the finder patterns);
we read them through pyzbar's ctypes wrapper. OpenCV's detectors (TL, TR, BR, BL, also from the
finder patterns) are the fallback where libzbar is missing and the second chance where zbar fails.

Corners are pixel coordinates with the OpenCV convention (pixel centres at integers), ordered
TL, TR, BR, BL *of the code* (TL/TR/BL carry the finder patterns). ``refine_corners`` moves them
to the outer edges of the finder patterns measured at sub-pixel precision: each of the code's four
outer lines is fitted to edge points sampled along the finder patterns, and the corners are the
line intersections (the bottom-right corner has no feature of its own, so it can only come from
lines).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

log = logging.getLogger(__name__)

_ZBAR: Any = None  # module tuple once loaded, False when unavailable
_ZBAR_WARNED = False


def _load_zbar() -> Any:
    """Import pyzbar lazily; a missing libzbar gives one warning and the OpenCV fallback."""
    global _ZBAR, _ZBAR_WARNED
    if _ZBAR is None:
        try:
            from pyzbar import pyzbar as _pz  # noqa: WPS433 (optional system library)
            from pyzbar import wrapper as _w

            _ZBAR = (_pz, _w)
        except Exception as e:  # ImportError, OSError: libzbar not installed
            _ZBAR = False
            if not _ZBAR_WARNED:
                _ZBAR_WARNED = True
                warnings.warn(f"zbar unavailable ({e.__class__.__name__}: {e}); "
                              "using OpenCV's QR detector instead", RuntimeWarning, stacklevel=3)
    return _ZBAR


def zbar_available() -> bool:
    """True when libzbar could be loaded."""
    return bool(_load_zbar())


@dataclass
class QRDetection:
    """One decoded QR code."""

    text: str
    corners: np.ndarray  # (4, 2) TL, TR, BR, BL of the code, pixels (sub-pixel when refined)
    raw_corners: np.ndarray  # (4, 2) as the decoder reported them (same order)
    backend: str  # "zbar", "opencv" or "opencv-aruco"
    variant: str = "gray"  # image variant that decoded it
    modules: int | None = None  # modules per side (21 for version 1, +4 per version)
    refined: bool = False
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"text": self.text, "corners": [[float(u), float(v)] for u, v in self.corners],
                "backend": self.backend, "variant": self.variant, "modules": self.modules,
                "refined": self.refined}

    @property
    def center(self) -> np.ndarray:
        return self.corners.mean(axis=0)

    @property
    def side_px(self) -> float:
        c = self.corners
        return float(np.mean([np.linalg.norm(c[i] - c[(i + 1) % 4]) for i in range(4)]))


# ----------------------------------------------------------------------------------------------
# decoders (each returns list of (text, corners TL,TR,BR,BL))


def _decode_zbar(gray: np.ndarray) -> list[tuple[str, np.ndarray]]:
    z = _load_zbar()
    if not z:
        return []
    pz, w = z
    from ctypes import c_void_p, cast, string_at

    gray = np.ascontiguousarray(gray, dtype=np.uint8)
    h, wd = gray.shape
    data = gray.tobytes()
    out: list[tuple[str, np.ndarray]] = []
    with pz._image_scanner() as scanner:
        for sym in pz.ZBarSymbol:
            w.zbar_image_scanner_set_config(scanner, sym, w.ZBarConfig.CFG_ENABLE,
                                            1 if sym == pz.ZBarSymbol.QRCODE else 0)
        with pz._image() as img:
            w.zbar_image_set_format(img, pz._FOURCC["L800"])
            w.zbar_image_set_size(img, wd, h)
            w.zbar_image_set_data(img, cast(data, c_void_p), len(data), None)
            if w.zbar_scan_image(scanner, img) <= 0:
                return []
            for s in pz._symbols_for_image(img):
                n = w.zbar_symbol_get_loc_size(s)
                if n != 4:
                    continue
                pts = np.array([(w.zbar_symbol_get_loc_x(s, i), w.zbar_symbol_get_loc_y(s, i))
                                for i in range(4)], dtype=float)
                raw = string_at(w.zbar_symbol_get_data(s), w.zbar_symbol_get_data_length(s))
                # zbar: TL, BL, BR, TR (code order); zbar's integer points sit half a pixel
                # right/below the edge in the pixel-centre convention.
                corners = pts[[0, 3, 2, 1]] - 0.5
                out.append((raw.decode("utf-8", errors="replace"), corners))
    return out


_CV_DETECTORS: dict[str, Any] = {}


def _cv_detector(kind: str) -> Any:
    if kind not in _CV_DETECTORS:
        if kind == "opencv-aruco":
            if not hasattr(cv2, "QRCodeDetectorAruco"):
                _CV_DETECTORS[kind] = None
            else:
                _CV_DETECTORS[kind] = cv2.QRCodeDetectorAruco()
        else:
            _CV_DETECTORS[kind] = cv2.QRCodeDetector()
    return _CV_DETECTORS[kind]


def _decode_opencv(gray: np.ndarray, kind: str) -> list[tuple[str, np.ndarray]]:
    det = _cv_detector(kind)
    if det is None:
        return []
    out = []
    try:
        ok, texts, pts, _ = det.detectAndDecodeMulti(gray)
    except cv2.error:
        ok = False
    if ok and pts is not None:
        for t, p in zip(texts, pts):
            if t:
                out.append((t, np.asarray(p, dtype=float).reshape(4, 2)))
    if not out:
        try:
            t, p, _ = det.detectAndDecode(gray)
        except cv2.error:
            t, p = "", None
        if t and p is not None:
            out.append((t, np.asarray(p, dtype=float).reshape(4, 2)))
    return out


def _variants(gray: np.ndarray):
    """Image variants tried in turn, made lazily: (name, image, scale from original to variant)."""
    yield "gray", gray, 1.0
    small = min(gray.shape) < 800
    if small:
        yield "up2", cv2.resize(gray, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC), 2.0
    yield "clahe", cv2.createCLAHE(clipLimit=2.0, tileGridSize=(8, 8)).apply(gray), 1.0
    _, otsu = cv2.threshold(cv2.GaussianBlur(gray, (3, 3), 0), 0, 255,
                            cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    yield "otsu", otsu, 1.0
    blk = max(15, (min(gray.shape) // 16) | 1)
    yield "adaptive", cv2.adaptiveThreshold(gray, 255, cv2.ADAPTIVE_THRESH_GAUSSIAN_C,
                                            cv2.THRESH_BINARY, blk, 5), 1.0
    if not small:
        yield "half", cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA), 0.5
    yield "sharpen", cv2.addWeighted(gray, 1.8, cv2.GaussianBlur(gray, (0, 0), 2), -0.8, 0), 1.0


def to_gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def decode_qr(image: np.ndarray, *, expected_text: str | None = None, refine: bool = True,
              backends: tuple[str, ...] = ("zbar", "opencv", "opencv-aruco"),
              try_harder: bool = True, fast: bool = True) -> list[QRDetection]:
    """Decode the QR codes in an image (BGR or gray).

    Tries zbar, then OpenCV's detectors, on the plain image and then (``try_harder``) on
    up-scaled, contrast-equalised and binarised variants until something is read — or, with
    ``expected_text``, until that text is read. Corners are refined to sub-pixel precision on the
    original grey image when ``refine``. ``fast`` lets large frames be decoded at half resolution
    first (the corners are refined at full resolution).
    """
    gray = to_gray(image)
    variants = _variants(gray) if try_harder else iter([("gray", gray, 1.0)])
    found: list[QRDetection] = []
    if fast and "zbar" in backends and min(gray.shape) >= 720:
        # large frames: a quick zbar pass at half resolution first (4x fewer pixels); the corners
        # are refined on the full-resolution image anyway
        half = cv2.resize(gray, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        for text, corners in _decode_zbar(half):
            c = (corners + 0.5) / 0.5 - 0.5
            found.append(QRDetection(text=text, corners=c.copy(), raw_corners=c.copy(),
                                     backend="zbar", variant="half"))
        if not found or (expected_text is not None and not any(d.text == expected_text for d in found)):
            found = []
    extra_after_other = 0
    for vname, vimg, scale in (variants if not found else ()):
        for backend in backends:
            if backend == "zbar":
                res = _decode_zbar(vimg)
            else:
                res = _decode_opencv(vimg, backend)
            for text, corners in res:
                # pixel-centre convention survives scaling with the half-pixel shift
                c = (corners + 0.5) / scale - 0.5 if scale != 1.0 else corners
                if any(d.text == text and np.linalg.norm(d.raw_corners.mean(0) - c.mean(0)) < 0.5 * max(d.side_px, 4)
                       for d in found):
                    continue
                found.append(QRDetection(text=text, corners=c.copy(), raw_corners=c.copy(),
                                         backend=backend, variant=vname))
            if found and (expected_text is None or any(d.text == expected_text for d in found)):
                break
        if found and (expected_text is None or any(d.text == expected_text for d in found)):
            break
        if found:
            # another code reads fine but not the expected one: two more variants at most (a
            # second, harder code in view), not the whole list
            extra_after_other += 1
            if extra_after_other > 2:
                break
    if refine:
        for d in found:
            rc, modules, ok = refine_corners(gray, d.raw_corners)
            d.modules = modules
            if ok:
                d.corners = rc
                d.refined = True
    return found


# ----------------------------------------------------------------------------------------------
# sub-pixel refinement

_MODEL_UNIT = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)  # TL TR BR BL, y down


def _apply_H(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.c_[p, np.ones(len(p))] @ H.T
    return q[:, :2] / q[:, 2:3]


def _sample(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at (…, 2) pixel positions."""
    shp = pts.shape[:-1]
    p = pts.reshape(-1, 1, 2).astype(np.float32)
    v = cv2.remap(img, p[..., 0], p[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return v.reshape(shp)


def estimate_modules(gray: np.ndarray, corners: np.ndarray) -> int | None:
    """Modules per side, from the black run of the finder patterns along the code's outer rows."""
    H = cv2.getPerspectiveTransform(_MODEL_UNIT, corners.astype(np.float32)).astype(float)
    img = gray.astype(np.float32)
    xs = np.linspace(0.0, 0.5, 600)
    box = _sample(img, _apply_H(H, np.stack(np.meshgrid(np.linspace(0.02, 0.98, 30),
                                                        np.linspace(0.02, 0.98, 30)), -1).reshape(-1, 2)))
    lo, hi = np.percentile(box, 10), np.percentile(box, 90)
    if hi - lo < 20:
        return None
    mid = 0.5 * (lo + hi)
    runs = []
    for off in (0.012, 0.018, 0.025):
        for along_x in (True, False):
            for start_end in (0, 1):  # top row from TL and from TR; left column from TL and BL
                t = xs if start_end == 0 else 1.0 - xs
                pts = np.c_[t, np.full_like(t, off)] if along_x else np.c_[np.full_like(t, off), t]
                prof = _sample(img, _apply_H(H, pts))
                dark = prof < mid
                if not dark[:20].mean() > 0.6:
                    continue
                # first sustained white after the initial black run
                idx = np.flatnonzero(~dark[5:])
                if idx.size == 0:
                    continue
                runs.append(xs[idx[0] + 5])
    if len(runs) < 3:
        return None
    r = float(np.median(runs))
    n_est = 7.0 / r
    n = int(round((n_est - 21) / 4.0)) * 4 + 21
    n = min(max(n, 21), 177)
    if abs(n - n_est) > max(2.0, 0.12 * n):
        return None
    return n


def refine_corners(gray: np.ndarray, corners: np.ndarray, modules: int | None = None,
                   iterations: int = 2) -> tuple[np.ndarray, int | None, bool]:
    """Sub-pixel corners (TL, TR, BR, BL) from edge lines fitted along the finder patterns.

    Returns ``(corners, modules, refined)``; when refinement is not possible (too small, low
    contrast, an edge out of the image) the input corners are returned with ``refined=False``.
    """
    corners = np.asarray(corners, dtype=float).reshape(4, 2)
    gray = to_gray(gray)
    H_full, W_full = gray.shape
    # work on a crop around the code: the float conversion and sampling stay cheap on big frames
    side0 = np.mean([np.linalg.norm(corners[i] - corners[(i + 1) % 4]) for i in range(4)])
    x0, y0 = np.maximum(np.floor(corners.min(0) - 0.4 * side0 - 4), 0).astype(int)
    x1, y1 = np.minimum(np.ceil(corners.max(0) + 0.4 * side0 + 4), [W_full - 1, H_full - 1]).astype(int)
    off = np.array([x0, y0], dtype=float)
    crop = gray[y0:y1 + 1, x0:x1 + 1]
    c_in = corners - off
    if modules is None:
        modules = estimate_modules(crop, c_in)
    if modules is None:
        return corners, None, False
    rc, ok = _refine_lines(crop, c_in, modules, iterations)
    if not ok:
        return corners, modules, False
    # an edge too close to the crop border means the code touches the image border
    if np.any(rc + off < 2) or np.any(rc[:, 0] + off[0] > W_full - 3) or np.any(rc[:, 1] + off[1] > H_full - 3):
        return corners, modules, False
    return rc + off, modules, True


def _refine_lines(gray: np.ndarray, corners: np.ndarray, modules: int,
                  iterations: int) -> tuple[np.ndarray, bool]:
    h, w = gray.shape
    N = float(modules)
    img = gray.astype(np.float32)
    c = corners.copy()
    side = np.mean([np.linalg.norm(c[i] - c[(i + 1) % 4]) for i in range(4)])
    if side / N < 1.2:  # modules under ~1 px: edges are not resolvable
        return corners, False
    f7 = 7.0 / N
    # (line name, fixed coordinate axis, fixed value, list of (start, end) along the other axis,
    #  outward normal in model coordinates)
    segs = {
        "top": (1, 0.0, [(0.0, f7), (1 - f7, 1.0)], (0.0, -1.0)),
        "left": (0, 0.0, [(0.0, f7), (1 - f7, 1.0)], (-1.0, 0.0)),
        "right": (0, 1.0, [(0.0, f7)], (1.0, 0.0)),
        "bottom": (1, 1.0, [(0.0, f7)], (0.0, 1.0)),
    }
    for _ in range(iterations):
        H = cv2.getPerspectiveTransform(_MODEL_UNIT, c.astype(np.float32)).astype(float)
        lines = {}
        for name, (axis, val, ranges, nrm) in segs.items():
            pts_model = []
            for a, b in ranges:
                m0, m1 = a + 0.6 / N, b - 0.6 / N
                npts = max(6, int(np.ceil((b - a) * side)))
                t = np.linspace(m0, m1, npts)
                p = np.empty((npts, 2))
                p[:, axis] = val
                p[:, 1 - axis] = t
                pts_model.append(p)
            pm = np.concatenate(pts_model)
            n_m = np.asarray(nrm)
            p_img = _apply_H(H, pm)
            p_out = _apply_H(H, pm + n_m / N)  # one module outward
            d = p_out - p_img
            mod_px = np.linalg.norm(d, axis=1)
            d /= mod_px[:, None]
            if np.any(p_img < 2) or np.any(p_img[:, 0] > w - 3) or np.any(p_img[:, 1] > h - 3):
                return corners, False
            s = np.linspace(-0.85, 1.6, 50)  # in modules: inside (black) -> outside (quiet zone)
            prof_pts = p_img[:, None, :] + (s[None, :, None] * mod_px[:, None, None]) * d[:, None, :]
            prof = _sample(img, prof_pts)
            inside = prof[:, s < -0.2]
            outside = prof[:, s > 0.5]
            # levels per line, not per profile: with modules of 2-3 px the blur of the white ring
            # inside the finder lifts each profile's own "black" and biases the edge outward
            black = np.full(len(pm), np.percentile(inside, 5))
            white = np.full(len(pm), np.percentile(outside, 60))
            good = (white - black) > 15
            mid = 0.5 * (black + white)
            above = prof > mid[:, None]
            # last black sample before the profile turns white for good (vectorised)
            below = ~above[:, :-1]
            k = np.where(below.any(axis=1), below.shape[1] - 1 - np.argmax(below[:, ::-1], axis=1), -1)
            kk = np.clip(k, 0, len(s) - 2)
            rows = np.arange(len(pm))
            v0, v1 = prof[rows, kk], prof[rows, kk + 1]
            with np.errstate(divide="ignore", invalid="ignore"):
                edge_s = s[kk] + (mid - v0) / (v1 - v0) * (s[1] - s[0])
            edge_s[(k < 0) | ~good | (v1 <= v0)] = np.nan
            ok = np.isfinite(edge_s) & (np.abs(edge_s) < 0.75)
            if ok.sum() < 4:
                return corners, False
            e = p_img[ok] + (edge_s[ok] * mod_px[ok])[:, None] * d[ok]
            lines[name] = _fit_line(e)
            if lines[name] is None:
                return corners, False
        new = np.array([_intersect(lines["top"], lines["left"]),
                        _intersect(lines["top"], lines["right"]),
                        _intersect(lines["bottom"], lines["right"]),
                        _intersect(lines["bottom"], lines["left"])])
        if not np.all(np.isfinite(new)):
            return corners, False
        c = new
    if np.max(np.linalg.norm(c - corners, axis=1)) > max(3.0, 1.0 * side / N):
        return corners, False
    return c, True


def _fit_line(pts: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Total-least-squares line n·p = d with one pass of outlier trimming."""
    keep = np.ones(len(pts), bool)
    n = dist = None
    for _ in range(2):
        p = pts[keep]
        if len(p) < 3:
            return None
        c = p.mean(0)
        q = p - c
        n = np.linalg.eigh(q.T @ q)[1][:, 0]  # normal: smallest-eigenvalue direction
        dist = float(n @ c)
        r = np.abs(pts @ n - dist)
        mad = np.median(r[keep]) + 1e-6
        keep = r < max(4.5 * mad, 0.05)
    return n, dist


def _intersect(l1: tuple[np.ndarray, float], l2: tuple[np.ndarray, float]) -> np.ndarray:
    A = np.array([l1[0], l2[0]])
    b = np.array([l1[1], l2[1]])
    if abs(np.linalg.det(A)) < 1e-9:
        return np.array([np.nan, np.nan])
    return np.linalg.solve(A, b)
