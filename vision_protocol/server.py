"""Asyncio server core of the vision protocol, serving a ``JobSet`` (the reference OpenCV
vision system of ``vision_protocol.jobs``) or anything with the same five methods.

Why asyncio + a worker pool: one event loop owns every socket, so a slow, malicious or vanished
client only ever costs its own coroutine; image work runs on threads (OpenCV releases the GIL)
so one long detection never delays another client's ping. Tiny images run inline because a
thread hop would cost more than the work (this keeps the round trip close to a raw echo).
The server never dies from input: every failure path ends in an error reply and/or closing
that one connection (docs/vision_protocol.md §3, §7).
"""

from __future__ import annotations

import asyncio
import ipaddress
import logging
import socket
import ssl
import struct
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from aimm.errors import AimmError
from vision_protocol import auth, messages
from vision_protocol.codec import (DEFAULT_MAX_FRAME, DEFAULT_MAX_HEADER, PRELUDE_SIZE,
                                   SUPPORTED_VERSIONS, encode_parts, parse_header, parse_prelude)
from vision_protocol.errors import CameraFailure, ErrorCode, FrameError, NotFound
from vision_protocol.messages import BadArgument, error_header

log = logging.getLogger("vision_protocol.server")
SERVER_NAME = "aimm-vision/0.1"


@dataclass
class Limits:
    """Every resource bound of the server (all configurable, all announced in hello_result)."""

    max_frame: int = DEFAULT_MAX_FRAME
    max_header: int = DEFAULT_MAX_HEADER
    max_in_flight: int = 32
    max_connections: int = 128
    max_image_pixels: int = 50_000_000
    hello_timeout_s: float = 10.0
    idle_timeout_s: float = 600.0
    frame_timeout_s: float = 30.0
    write_timeout_s: float = 10.0
    default_deadline_ms: float = 10_000.0
    max_deadline_ms: float = 60_000.0
    inline_pixels: int = 65_536
    workers: int = 2


def is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


class _Conn:
    __slots__ = ("writer", "peer", "hello_done", "established", "server_nonce", "client_nonce",
                 "version", "inflight", "closed")

    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self.writer = writer
        self.peer = writer.get_extra_info("peername")
        self.hello_done = False
        self.established = False
        self.server_nonce = ""
        self.client_nonce = ""
        self.version = 1
        self.inflight: dict[int, asyncio.Task] = {}
        self.closed = False

    def send(self, header: dict[str, Any], payload: bytes | memoryview = b"") -> None:
        if self.closed or self.writer.is_closing():
            return
        head, body = encode_parts(header, payload, version=self.version, max_frame=1 << 62)
        self.writer.write(head)
        if body:
            self.writer.write(body)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self.writer.close()
            except Exception:  # noqa: BLE001 - already broken transport
                pass

    def abort(self) -> None:
        """Drop the connection now, discarding unsent replies (a peer that does not read)."""
        self.closed = True
        try:  # RST instead of FIN: the kernel must not keep trickling queued replies out
            sock = self.writer.get_extra_info("socket")
            if sock is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        except (OSError, AttributeError, ValueError):
            pass
        try:
            self.writer.transport.abort()
        except Exception:  # noqa: BLE001
            pass


class VisionServer:
    """``VisionServer(config, host, port, token=None, tls=None, limits=None).start()``.

    ``config``: a job file path, a ``JobSet``, or None for the packaged example job file.
    ``tls``: an ``ssl.SSLContext`` (server side) or ``(certfile, keyfile)``.
    Binding a non-loopback host without a token raises ``AimmError`` (refuses to start).
    """

    def __init__(self, config: Any = None, host: str = "127.0.0.1", port: int = 5555,
                 token: str | None = None, tls: ssl.SSLContext | tuple[str, str] | None = None,
                 limits: Limits | None = None, cell: str | None = None) -> None:
        if not is_loopback(host) and not token:
            raise AimmError(f"refusing to serve on non-loopback address {host!r} without a token "
                            "(set one with --token-env VAR; see docs/vision_protocol.md §10)")
        self.host = host
        self._port = port
        self.token = token or None
        self.limits = limits or Limits()
        if isinstance(tls, tuple):
            ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
            ctx.minimum_version = ssl.TLSVersion.TLSv1_2
            ctx.load_cert_chain(*tls)
            tls = ctx
        self.tls = tls
        if config is None or isinstance(config, (str, Path)):
            from vision_protocol.jobs import example_job_file, load_jobs

            self.jobs = load_jobs(config or example_job_file(), cell=cell)
        else:
            self.jobs = config
        self._pool = ThreadPoolExecutor(max_workers=self.limits.workers,
                                        thread_name_prefix="vision-worker")
        self._conns: set[_Conn] = set()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop_event: asyncio.Event | None = None
        self._ready = threading.Event()
        self._startup_error: BaseException | None = None
        self._server: asyncio.base_events.Server | None = None
        self.stats = {"connections": 0, "requests": 0, "errors": 0, "bad_frames": 0}

    # ----------------------------------------------------------------------- lifecycle

    @property
    def port(self) -> int:
        return self._port

    @property
    def connection_count(self) -> int:
        return len(self._conns)

    async def serve(self, ready: Callable[[], None] | None = None) -> None:
        """Run until ``stop()`` (or cancellation) in the current event loop."""
        self._loop = asyncio.get_running_loop()
        self._stop_event = asyncio.Event()
        self._server = await asyncio.start_server(
            self._handle, self.host, self._port, ssl=self.tls, limit=4 * 1024 * 1024,
            ssl_handshake_timeout=self.limits.hello_timeout_s if self.tls else None,
            reuse_address=True)
        self._port = self._server.sockets[0].getsockname()[1]
        if ready:
            ready()
        try:
            await self._stop_event.wait()
        finally:
            self._server.close()
            for c in list(self._conns):
                for t in list(c.inflight.values()):
                    t.cancel()
                c.close()
            await self._server.wait_closed()

    def run(self, ready: Callable[[], None] | None = None) -> None:
        """Serve in the calling thread until ``stop()``/SIGINT (the CLI's entry point)."""

        def on_ready() -> None:
            self._ready.set()
            if ready:
                ready()

        try:
            asyncio.run(self.serve(ready=on_ready))
        finally:
            self._pool.shutdown(wait=False, cancel_futures=True)
            close = getattr(self.jobs, "close", None)
            if close:
                close()

    def stop_from_signal(self) -> None:
        if self._loop is not None and self._stop_event is not None:
            self._loop.call_soon_threadsafe(self._stop_event.set)

    def serve_forever(self) -> None:
        try:
            asyncio.run(self.serve(ready=self._ready.set))
        finally:
            self._pool.shutdown(wait=False, cancel_futures=True)
            close = getattr(self.jobs, "close", None)
            if close:
                close()

    def start(self, timeout: float = 10.0) -> "VisionServer":
        """Serve in a background thread; returns once the socket is bound (``.port`` valid)."""

        def run() -> None:
            try:
                self.serve_forever()
            except BaseException as e:  # noqa: BLE001 - reported to start()
                self._startup_error = e
                self._ready.set()

        self._thread = threading.Thread(target=run, name="vision-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise AimmError("vision server did not start in time")
        if self._startup_error is not None:
            e = self._startup_error
            raise AimmError(f"vision server could not start on {self.host}:{self._port}: {e}") from e
        return self

    def stop(self, timeout: float = 5.0) -> None:
        if self._loop is not None and self._stop_event is not None:
            try:
                self._loop.call_soon_threadsafe(self._stop_event.set)
            except RuntimeError:
                pass
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def __enter__(self) -> "VisionServer":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # ---------------------------------------------------------------------- connection

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        conn = _Conn(writer)
        lim = self.limits
        if len(self._conns) >= lim.max_connections:
            conn.send(error_header(0, ErrorCode.BUSY, "too many connections, retry later"))
            await self._drain(conn)
            conn.close()
            return
        self._conns.add(conn)
        self.stats["connections"] += 1
        try:
            while not conn.closed:
                timeout = lim.idle_timeout_s if conn.established else lim.hello_timeout_s
                try:
                    pre = await asyncio.wait_for(reader.readexactly(PRELUDE_SIZE), timeout)
                except asyncio.TimeoutError:
                    if not conn.established:
                        conn.send(error_header(0, ErrorCode.NOT_AUTHORISED,
                                               f"no hello/auth within {timeout:g} s"))
                    break
                except asyncio.IncompleteReadError as e:
                    if e.partial:
                        self._bad_frame(conn, FrameError("truncated frame prelude"))
                    break
                try:
                    p = parse_prelude(pre, max_frame=lim.max_frame, max_header=lim.max_header,
                                      versions=SUPPORTED_VERSIONS)
                except FrameError as e:
                    self._bad_frame(conn, e)
                    break
                try:
                    body = await asyncio.wait_for(reader.readexactly(p.body_len), lim.frame_timeout_s)
                except asyncio.TimeoutError:
                    self._bad_frame(conn, FrameError(
                        f"frame not completed within {lim.frame_timeout_s:g} s"))
                    break
                except asyncio.IncompleteReadError:
                    break  # peer vanished mid-frame: nobody to answer
                try:
                    header = parse_header(memoryview(body)[:p.header_len])
                except FrameError as e:
                    self._bad_frame(conn, e)
                    break
                self.stats["requests"] += 1
                self._dispatch(conn, header, memoryview(body)[p.header_len:])
                if writer.transport.get_write_buffer_size() > 8 * 1024 * 1024:
                    if not await self._drain(conn):
                        break  # client does not read its replies
        except (ConnectionError, OSError, ssl.SSLError):
            pass
        except asyncio.CancelledError:
            pass  # server shutting down: this handler ends quietly
        except Exception:  # noqa: BLE001 - never let one connection kill the server
            log.exception("connection handler failed")
        finally:
            for t in list(conn.inflight.values()):
                t.cancel()
            try:
                await self._drain(conn)
            except asyncio.CancelledError:
                conn.abort()
            conn.close()
            self._conns.discard(conn)

    def _bad_frame(self, conn: _Conn, e: FrameError) -> None:
        self.stats["bad_frames"] += 1
        conn.send(messages.frame_error_header(e))

    async def _drain(self, conn: _Conn) -> bool:
        if conn.closed:
            return False
        try:
            await asyncio.wait_for(conn.writer.drain(), self.limits.write_timeout_s)
            return True
        except (asyncio.TimeoutError, ConnectionError, OSError, RuntimeError, ssl.SSLError):
            conn.abort()
            return False

    def _error(self, conn: _Conn, rid: int, code: int, message: str, **details: Any) -> None:
        self.stats["errors"] += 1
        conn.send(error_header(rid, code, message, **details))

    # ------------------------------------------------------------------------ dispatch

    def _dispatch(self, conn: _Conn, h: dict[str, Any], payload: memoryview) -> None:
        try:
            rid = messages.check_id(h)
        except BadArgument as e:
            self._error(conn, 0, ErrorCode.BAD_ARGUMENT, str(e))
            return
        t = h.get("type")
        if not isinstance(t, str):
            self._error(conn, rid, ErrorCode.BAD_ARGUMENT, "'type' must be a string")
            return
        if t == messages.HELLO:
            self._hello(conn, rid, h)
        elif t == messages.AUTH:
            self._auth(conn, rid, h)
        elif t not in messages.REQUEST_TYPES:
            self._error(conn, rid, ErrorCode.UNKNOWN_TYPE, f"unknown message type {t[:60]!r}",
                        supported=list(messages.REQUEST_TYPES))
        elif not conn.established:
            self._error(conn, rid, ErrorCode.NOT_AUTHORISED,
                        "send hello first" if not conn.hello_done else "auth required")
        elif t == messages.PING:
            conn.send({"type": "ping_result", "id": rid, "data": h.get("data"),
                       "server_time": time.time()})
        elif t == messages.LIST_JOBS:
            conn.send({"type": "list_jobs_result", "id": rid, **self.jobs.describe()})
        else:
            if rid in conn.inflight:
                self._error(conn, rid, ErrorCode.BAD_ARGUMENT, f"id {rid} is already in flight")
                return
            if len(conn.inflight) >= self.limits.max_in_flight:
                self._error(conn, rid, ErrorCode.BUSY,
                            f"{self.limits.max_in_flight} requests already in flight")
                return
            # Validate and run small work inline; big work goes to the pool.
            try:
                deadline_ms = messages.check_deadline_ms(h, self.limits.default_deadline_ms,
                                                         self.limits.max_deadline_ms)
                work, inline = self._prepare(t, h, payload)
            except BadArgument as e:
                self._error(conn, rid, e.code, str(e))
                return
            except NotFound as e:
                self._error(conn, rid, ErrorCode.NOT_FOUND, str(e))
                return
            if inline:
                self._finish(conn, rid, t, work, time.perf_counter(), deadline_ms)
            else:
                task = asyncio.get_running_loop().create_task(
                    self._run_pooled(conn, rid, t, work, deadline_ms))
                conn.inflight[rid] = task

    def _hello(self, conn: _Conn, rid: int, h: dict[str, Any]) -> None:
        if conn.hello_done:
            self._error(conn, rid, ErrorCode.BAD_ARGUMENT, "hello already done on this connection")
            return
        versions = h.get("versions", [1])
        if not isinstance(versions, list) or not all(isinstance(v, int) and not isinstance(v, bool)
                                                     for v in versions):
            self._error(conn, rid, ErrorCode.BAD_ARGUMENT, "'versions' must be a list of integers")
            return
        common = set(versions) & set(SUPPORTED_VERSIONS)
        if not common:
            self._error(conn, rid, ErrorCode.UNSUPPORTED_VERSION,
                        f"no common protocol version (server speaks {list(SUPPORTED_VERSIONS)})",
                        supported_versions=list(SUPPORTED_VERSIONS))
            conn.closed = True  # reply already queued; handler loop closes
            conn.writer.close()
            return
        cn = h.get("client_nonce")
        if self.token and not auth.valid_nonce(cn):
            self._error(conn, rid, ErrorCode.BAD_ARGUMENT,
                        "this server requires hmac-sha256 auth: hello needs 'client_nonce' "
                        "(32..128 lowercase hex characters)")
            return
        conn.version = max(common)
        conn.hello_done = True
        conn.server_nonce = auth.new_nonce()
        conn.client_nonce = cn if isinstance(cn, str) else ""
        lim = self.limits
        reply: dict[str, Any] = {
            "type": "hello_result", "id": rid, "version": conn.version, "server": SERVER_NAME,
            "auth": auth.SCHEME if self.token else "none", "server_nonce": conn.server_nonce,
            "capabilities": {
                "messages": list(messages.REQUEST_TYPES), "encodings": list(messages.ENCODINGS),
                "max_frame": lim.max_frame, "max_header": lim.max_header,
                "max_in_flight": lim.max_in_flight, "max_image_pixels": lim.max_image_pixels,
                "max_deadline_ms": lim.max_deadline_ms, "pose3d": True}}
        if self.token:
            reply["server_proof"] = auth.server_proof(self.token, conn.server_nonce, conn.client_nonce)
        else:
            conn.established = True
        conn.send(reply)

    def _auth(self, conn: _Conn, rid: int, h: dict[str, Any]) -> None:
        if not conn.hello_done:
            self._error(conn, rid, ErrorCode.NOT_AUTHORISED, "send hello first")
            return
        if not self.token:
            conn.send({"type": "auth_result", "id": rid, "authenticated": True})
            return
        expected = auth.client_proof(self.token, conn.server_nonce, conn.client_nonce)
        if not auth.verify(expected, h.get("client_proof")):
            self._error(conn, rid, ErrorCode.NOT_AUTHORISED, "wrong client_proof")
            conn.closed = True
            conn.writer.close()
            return
        conn.established = True
        conn.send({"type": "auth_result", "id": rid, "authenticated": True})

    # ------------------------------------------------------------------------- work

    def _prepare(self, t: str, h: dict[str, Any], payload: memoryview) -> tuple[Callable[[], tuple[dict, Any]], bool]:
        """Validate a detect/run_test/capture request; return (work() -> (reply fields, payload),
        run_inline)."""
        jobs = self.jobs
        lim = self.limits
        if t == messages.CAPTURE:
            cam = messages.check_name(h, "camera")
            enc = h.get("encoding", "png")
            if enc not in messages.ENCODINGS:
                raise BadArgument(f"unknown encoding {enc!r}; supported: {', '.join(messages.ENCODINGS)}")
            if not jobs.has_camera(cam):
                raise NotFound(f"unknown camera {cam!r}")

            def capture() -> tuple[dict, Any]:
                img, intr, stamp = jobs.capture(cam)
                if enc == "mono8" and img.ndim == 3:
                    import cv2

                    img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                elif enc == "bgr8" and img.ndim == 2:
                    import cv2

                    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
                meta, data = messages.encode_image(img, enc)
                return ({"camera": cam, "image": meta, "timestamp": stamp,
                         "intrinsics": messages.intrinsics_to_dict(intr) if intr is not None else None},
                        data)

            return capture, False

        key = "job" if t == messages.DETECT else "test"
        name = messages.check_name(h, key)
        if not (jobs.has_detector(name) if t == messages.DETECT else jobs.has_test(name)):
            raise NotFound(f"unknown {'detector' if t == messages.DETECT else 'test'} {name!r}")
        meta = h.get("image")
        cam = messages.check_name(h, "camera", required=False)
        if meta is not None and cam is not None:
            raise BadArgument("give either 'image' (uploaded) or 'camera', not both")
        intr = None
        if h.get("intrinsics") is not None:
            intr = messages.intrinsics_from_dict(h["intrinsics"])
        cam_name = messages.check_name(h, "camera_name", required=False)
        if cam_name is not None:
            if not jobs.has_camera(cam_name):
                raise NotFound(f"unknown camera {cam_name!r}")
            intr = intr or jobs.camera_intrinsics(cam_name)
        max_results = h.get("max_results")
        if max_results is not None and (not isinstance(max_results, int) or isinstance(max_results, bool)
                                        or max_results < 1):
            raise BadArgument("'max_results' must be a positive integer")
        inline = False
        if meta is None:
            if len(payload):
                raise BadArgument("payload given without an 'image' header")
            cam = cam or jobs.default_camera(t, name)
            if cam is None:
                raise BadArgument(f"{name!r} has no default camera: send an 'image' or name a 'camera'")
            if not jobs.has_camera(cam):
                raise NotFound(f"unknown camera {cam!r}")
        else:
            if not isinstance(meta, dict):
                raise BadArgument("'image' must be an object")
            enc = meta.get("encoding")
            if enc in messages.ENCODINGS_RAW:
                w, hh = meta.get("width"), meta.get("height")
                inline = isinstance(w, int) and isinstance(hh, int) and w * hh <= lim.inline_pixels
            else:
                inline = len(payload) <= lim.inline_pixels // 4
            if inline:  # decode now so bad images fail fast and cheaply
                img_small = messages.decode_image(meta, payload, lim.max_image_pixels)

        def work() -> tuple[dict, Any]:
            if meta is None:
                img, cintr, _ = jobs.capture(cam)
                use_intr = intr or cintr
            else:
                img = img_small if inline else messages.decode_image(meta, payload, lim.max_image_pixels)
                use_intr = intr
            if t == messages.DETECT:
                res = jobs.detect(name, img, use_intr, max_results=max_results)
                res.camera = cam
                return res.to_dict(), b""
            res = jobs.run_test(name, img, use_intr)
            d = res.to_dict()
            if cam:
                d["camera"] = cam
            return d, b""

        return work, inline

    def _finish(self, conn: _Conn, rid: int, t: str, work: Callable[[], tuple[dict, Any]],
                t0: float, deadline_ms: float) -> None:
        try:
            fields, data = work()
        except Exception as e:  # noqa: BLE001
            self._work_error(conn, rid, e)
            return
        if (time.perf_counter() - t0) * 1000.0 > deadline_ms:
            self._error(conn, rid, ErrorCode.DEADLINE_EXCEEDED, f"result not ready within {deadline_ms:g} ms")
            return
        conn.send({"type": messages.reply_type(t), "id": rid, **fields}, data)

    async def _run_pooled(self, conn: _Conn, rid: int, t: str, work: Callable[[], tuple[dict, Any]],
                          deadline_ms: float) -> None:
        try:
            loop = asyncio.get_running_loop()
            try:
                fields, data = await asyncio.wait_for(loop.run_in_executor(self._pool, work),
                                                      deadline_ms / 1000.0)
            except asyncio.TimeoutError:
                self._error(conn, rid, ErrorCode.DEADLINE_EXCEEDED,
                            f"result not ready within {deadline_ms:g} ms")
            except asyncio.CancelledError:
                raise
            except Exception as e:  # noqa: BLE001
                self._work_error(conn, rid, e)
            else:
                conn.send({"type": messages.reply_type(t), "id": rid, **fields}, data)
            await self._drain(conn)
        except asyncio.CancelledError:
            pass
        finally:
            conn.inflight.pop(rid, None)

    def _work_error(self, conn: _Conn, rid: int, e: Exception) -> None:
        if isinstance(e, BadArgument):
            self._error(conn, rid, e.code, str(e))
        elif isinstance(e, NotFound):
            self._error(conn, rid, ErrorCode.NOT_FOUND, str(e))
        elif isinstance(e, CameraFailure):
            self._error(conn, rid, ErrorCode.CAMERA_ERROR, str(e))
        else:
            log.exception("request %s failed", rid)
            self._error(conn, rid, ErrorCode.INTERNAL, f"{type(e).__name__}: {e}")
