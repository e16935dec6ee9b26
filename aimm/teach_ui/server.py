"""The point-and-click teaching page: a small HTTP server on 127.0.0.1 around one fused scan.

Why stdlib ``http.server`` and a static page: the page is one image, a few buttons and a table;
a framework would add install weight and attack surface for nothing. The server binds loopback
only, answers only to a loopback Host header (no DNS rebinding), and every POST must carry the
per-session token embedded in the page, so another web site open in the operator's browser cannot
save paths through it.

The server does not know the taught store: ``on_save(record, name, overwrite)`` is given by the
caller (``aimm teach-ui`` writes through the taught store; the ``fused_path`` skill's teach returns
the parameters) and returns a JSON-able dict, or raises an AimmError whose message the page shows.
"""

from __future__ import annotations

import json
import secrets
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlparse

import cv2
import numpy as np

from aimm.errors import AimmError
from aimm.fusion import REASONS, FusedScan, PixelStatus
from aimm.teach_ui.path import build_path, pick

SaveFn = Callable[[dict, str, bool], dict]

STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
          "/index.html": ("index.html", "text/html; charset=utf-8"),
          "/app.js": ("app.js", "text/javascript; charset=utf-8"),
          "/style.css": ("style.css", "text/css; charset=utf-8")}

# overlay colours (RGBA) per status, drawn over the image where there is no laser data
OVERLAY_RGBA = {PixelStatus.OUTSIDE_SCAN: (90, 90, 90, 150), PixelStatus.DARK_SURFACE: (230, 40, 200, 150),
                PixelStatus.NO_RETURN: (240, 160, 0, 150), PixelStatus.EDGE: (250, 240, 0, 170)}


class TeachServer:
    """Serve one fused scan for point-and-click teaching. ``start()`` returns at once."""

    def __init__(self, fused: FusedScan, on_save: SaveFn, *, host: str = "127.0.0.1", port: int = 0,
                 name: str = "", skill: str = "fused_path", title: str = "AIMM path teaching",
                 defaults: dict | None = None, name_from_caller: bool = False) -> None:
        if host not in ("127.0.0.1", "localhost"):
            raise AimmError(f"the teaching page serves loopback only, not '{host}'")
        self.fused = fused
        self.on_save = on_save
        self.name = name
        # True when the caller names the instance (``aimm teach --as NAME``): the page's name
        # field is then read-only and an empty name is fine
        self.name_from_caller = name_from_caller
        self.skill = skill
        self.title = title
        self.defaults = {"approach_offset": 0.05, "standoff": 0.0, "mode": "points", "speed": 0.1}
        self.defaults.update(defaults or {})
        self.token = secrets.token_urlsafe(16)
        self.saved: dict | None = None
        self._saved_event = threading.Event()
        self._png_image = _png(fused.image)
        self._png_status = _png(fused.status.astype(np.uint8))
        self._png_overlay = _png(_overlay(fused.status), rgba=True)
        self._httpd = ThreadingHTTPServer((host, port), _make_handler(self))
        self._httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def start(self) -> "TeachServer":
        self._thread = threading.Thread(target=self._httpd.serve_forever, name="teach-ui", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def wait_saved(self, timeout: float | None = None) -> dict | None:
        """Block until the operator saved (returns the on_save result) or timeout (None)."""
        self._saved_event.wait(timeout)
        return self.saved

    def __enter__(self) -> "TeachServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------------ API bodies

    def session(self) -> dict:
        f = self.fused
        return {"title": self.title, "skill": self.skill, "name": self.name, "token": self.token,
                "name_from_caller": self.name_from_caller,
                "width": f.intrinsics.width, "height": f.intrinsics.height,
                "frame": "base" if f.T_base_camera is not None else "camera",
                "coverage": f.coverage(), "defaults": self.defaults,
                "statuses": [{"code": int(s), "name": s.name.lower(), "reason": REASONS[s],
                              "rgba": list(OVERLAY_RGBA.get(s, (0, 0, 0, 0)))} for s in PixelStatus],
                "saved": self.saved}

    def save(self, body: dict) -> dict:
        name = self.name if self.name_from_caller else str(body.get("name") or self.name or "").strip()
        if not name and not self.name_from_caller:
            raise AimmError("give the taught instance a name")
        record = build_path(self.fused, body.get("points") or [],
                            approach_offset=float(body.get("approach_offset", self.defaults["approach_offset"])),
                            standoff=float(body.get("standoff", self.defaults["standoff"])),
                            mode=str(body.get("mode", self.defaults["mode"])),
                            speed=float(body.get("speed", self.defaults["speed"])))
        result = self.on_save(record, name, bool(body.get("overwrite", False)))
        self.saved = dict(result, name=name, points=len(record["points"]))
        self._saved_event.set()
        return self.saved


def _png(img: np.ndarray, rgba: bool = False) -> bytes:
    if rgba:
        img = cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 images
        raise AimmError("could not encode PNG")
    return buf.tobytes()


def _overlay(status: np.ndarray) -> np.ndarray:
    out = np.zeros(status.shape + (4,), np.uint8)
    for s, rgba in OVERLAY_RGBA.items():
        out[status == s] = rgba
    return out


def _make_handler(app: TeachServer):
    class Handler(BaseHTTPRequestHandler):
        server_version = "aimm-teach-ui"

        def log_message(self, fmt: str, *args: Any) -> None:  # quiet: the CLI prints the URL only
            pass

        def _send(self, code: int, body: bytes, ctype: str) -> None:
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            self.wfile.write(body)

        def _json(self, code: int, obj: Any) -> None:
            self._send(code, json.dumps(obj).encode(), "application/json")

        def _host_ok(self) -> bool:
            """Refuse a Host other than loopback: a page of another site that re-points its own
            domain name at 127.0.0.1 (DNS rebinding) must not read the session token."""
            port = self.server.server_address[1]
            if self.headers.get("Host", "") in {f"{h}:{port}" for h in ("127.0.0.1", "localhost")}:
                return True
            self._json(421, {"error": "the teaching page answers only to http://127.0.0.1:PORT/"})
            return False

        def do_GET(self) -> None:  # noqa: N802 - http.server API
            if not self._host_ok():
                return
            url = urlparse(self.path)
            if url.path in STATIC:
                fname, ctype = STATIC[url.path]
                body = resources.files("aimm.teach_ui").joinpath("static", fname).read_bytes()
                return self._send(200, body, ctype)
            if url.path == "/favicon.ico":
                return self._send(204, b"", "image/x-icon")
            if url.path == "/api/session":
                return self._json(200, app.session())
            if url.path == "/api/image.png":
                return self._send(200, app._png_image, "image/png")
            if url.path == "/api/status.png":
                return self._send(200, app._png_status, "image/png")
            if url.path == "/api/overlay.png":
                return self._send(200, app._png_overlay, "image/png")
            if url.path == "/api/pick":
                q = parse_qs(url.query)
                try:
                    return self._json(200, pick(app.fused, float(q["u"][0]), float(q["v"][0])))
                except (KeyError, ValueError):
                    return self._json(400, {"error": "pick needs numeric u and v"})
                except AimmError as e:
                    return self._json(400, {"error": str(e)})
            return self._json(404, {"error": f"no such page {url.path}"})

        def do_POST(self) -> None:  # noqa: N802
            if not self._host_ok():
                return
            url = urlparse(self.path)
            if url.path != "/api/save":
                return self._json(404, {"error": f"no such endpoint {url.path}"})
            if self.headers.get("X-AIMM-Token") != app.token:
                return self._json(403, {"error": "missing or wrong session token: reload the page"})
            try:
                n = int(self.headers.get("Content-Length", "0"))
                if n > 1_000_000:
                    return self._json(413, {"error": "request too large"})
                body = json.loads(self.rfile.read(n) or b"{}")
                if not isinstance(body, dict):
                    raise ValueError("expected a JSON object")
            except ValueError as e:
                return self._json(400, {"error": f"bad request body: {e}"})
            try:
                return self._json(200, app.save(body))
            except AimmError as e:
                code = 409 if "exists" in str(e) else 400
                return self._json(code, {"error": " ".join(str(e).split())})
            except Exception as e:  # never leave the page hanging; report the reason
                return self._json(int(HTTPStatus.INTERNAL_SERVER_ERROR), {"error": f"{type(e).__name__}: {e}"})

    return Handler
