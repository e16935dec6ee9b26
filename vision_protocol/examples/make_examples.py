"""Regenerate the example images of jobs.yaml (seeded, so the files are reproducible):
a light conveyor seen from above with dark rotor caps, a template, and an ArUco marker.

Run: python -m vision_protocol.examples.make_examples
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).parent
W, H = 640, 480
#: Ground truth of the example images: file -> [(u, v, radius_px)]
CAPS = {
    "caps_01.png": [(320.0, 240.0, 28.0), (150.5, 120.25, 28.0), (500.0, 380.0, 28.0)],
    "caps_02.png": [(210.0, 330.0, 28.0)],
    "caps_03_empty.png": [],
}


def conveyor(rng: np.random.Generator) -> np.ndarray:
    img = np.full((H, W, 3), (178, 182, 185), np.float32)
    img += np.round(np.linspace(-8, 8, W, dtype=np.float32))[None, :, None]  # uneven light
    for x in range(0, W, 80):  # belt seams
        img[:, x:x + 2] -= 25
    return img


def draw_cap(img: np.ndarray, u: float, v: float, r: float, ss: int = 8) -> None:
    """Anti-aliased dark cap (supersampled), slightly lighter ring = the cap rim."""
    x0, x1 = int(u - r - 3), int(u + r + 4)
    y0, y1 = int(v - r - 3), int(v + r + 4)
    ys, xs = np.mgrid[y0:y1, x0:x1]
    cover = np.zeros(xs.shape, np.float32)
    rim = np.zeros(xs.shape, np.float32)
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    for dy in offs:
        for dx in offs:
            d = np.hypot(xs + dx - u, ys + dy - v)
            cover += d <= r
            rim += (d <= r) & (d > 0.8 * r)
    cover /= ss * ss
    rim /= ss * ss
    cap = np.array([52, 55, 60], np.float32)
    rimc = np.array([80, 82, 88], np.float32)
    patch = img[y0:y1, x0:x1]
    col = cap * (cover - rim)[..., None] + rimc * rim[..., None]
    img[y0:y1, x0:x1] = patch * (1 - cover[..., None]) + col


def main() -> None:
    rng = np.random.default_rng(3)
    for name, caps in CAPS.items():
        img = conveyor(rng)
        for u, v, r in caps:
            draw_cap(img, u, v, r)
        # no per-pixel noise: keeps the packaged PNGs small; tests add their own noise
        cv2.imwrite(str(HERE / "images" / name), np.clip(img, 0, 255).astype(np.uint8))
    # template: one cap on belt, 73x73 crop centred on the cap (odd: centre = pixel 36)
    img = conveyor(np.random.default_rng(5))
    draw_cap(img, 36.0 + 100, 36.0 + 100, 28.0)
    cv2.imwrite(str(HERE / "templates" / "rotor_cap.png"),
                np.clip(img[100:173, 100:173], 0, 255).astype(np.uint8))


if __name__ == "__main__":
    main()
