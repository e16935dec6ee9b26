"""The teaching page's HTTP API over a real loopback socket, on a fused map of the analytic scene."""

from __future__ import annotations

import http.client
import json
import sys
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import fusion_synth as fs  # noqa: E402

from aimm.errors import AimmError  # noqa: E402
from aimm.fusion import FusedScan, PixelStatus, fuse  # noqa: E402
from aimm.teach_ui import PathError, TeachServer, build_path, tool_poses  # noqa: E402


@pytest.fixture(scope="module")
def fused(tmp_path_factory) -> FusedScan:
    scan = fs.make_scan(seed=5)
    intr = fs.make_camera()
    T = fs.default_T_camera_laser()
    img, *_ = fs.render(intr, T)
    f = fuse(scan, img, intr, T, T_base_camera=np.array(
        [[0, 0, 1, 0.1], [-1, 0, 0, 0.0], [0, -1, 0, 0.4], [0, 0, 0, 1.0]]))
    # the server works from a fused map on disk, as `aimm teach-ui --fused FILE` does
    p = f.save(tmp_path_factory.mktemp("fused") / "scan.npz")
    return FusedScan.load(p)


def _get(url: str):
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.status, r.headers.get("Content-Type"), r.read()


def _post(url: str, body: dict, token: str | None):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json",
                                          **({"X-AIMM-Token": token} if token else {})})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def _ok_pixels(f: FusedScan, n: int) -> list[dict]:
    ok = np.argwhere(f.status == PixelStatus.OK)
    return [{"u": int(ok[(k + 1) * len(ok) // (n + 2)][1]), "v": int(ok[(k + 1) * len(ok) // (n + 2)][0])}
            for k in range(n)]


def test_api_pick_save_and_refusals(fused):
    saved = []

    def on_save(rec, name, overwrite):
        if saved and not overwrite and saved[-1][1] == name:
            raise AimmError(f"taught instance '{name}' already exists")
        saved.append((rec, name, overwrite))
        return {"path": f"/store/{name}.yaml"}

    with TeachServer(fused, on_save, name="edge1") as srv:
        assert srv.url.startswith("http://127.0.0.1:")
        st, ctype, body = _get(srv.url)
        assert st == 200 and "text/html" in ctype and b"view" in body
        st, _, body = _get(srv.url + "app.js")
        assert st == 200 and b"api/pick" in body
        s = json.loads(_get(srv.url + "api/session")[2])
        assert s["width"] == 640 and s["frame"] == "base" and s["token"] == srv.token
        img = cv2.imdecode(np.frombuffer(_get(srv.url + "api/image.png")[2], np.uint8), cv2.IMREAD_COLOR)
        assert np.array_equal(img, fused.image)
        codes = cv2.imdecode(np.frombuffer(_get(srv.url + "api/status.png")[2], np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(codes, fused.status)

        clicks = _ok_pixels(fused, 5)
        r = json.loads(_get(srv.url + f"api/pick?u={clicks[0]['u']}&v={clicks[0]['v']}")[2])
        assert r["ok"] and r["frame"] == "base" and len(r["position"]) == 3
        exp_p, _ = fused.to_base(*(lambda s: (s.point, s.normal))(fused.sample(clicks[0]["u"], clicks[0]["v"])))
        assert np.allclose(r["position"], exp_p, atol=1e-6)
        dark = np.argwhere(fused.status == PixelStatus.DARK_SURFACE)[0]
        r = json.loads(_get(srv.url + f"api/pick?u={dark[1]}&v={dark[0]}")[2])
        assert not r["ok"] and r["status"] == "dark_surface" and "suggestion" in r
        for q in ("u=abc&v=1", "u=inf&v=1", "u=nan&v=1", "u=1e999&v=1"):
            with pytest.raises(urllib.error.HTTPError) as e:
                _get(srv.url + "api/pick?" + q)
            assert e.value.code == 400
        # DNS rebinding: another site's name pointed at 127.0.0.1 gets no token
        host, port = srv.url.split("/")[2].split(":")
        conn = http.client.HTTPConnection(host, int(port), timeout=5)
        conn.request("GET", "/api/session", headers={"Host": f"evil.example:{port}"})
        r = conn.getresponse()
        assert r.status == 421 and srv.token.encode() not in r.read()
        conn.close()

        body = {"points": clicks, "approach_offset": 0.04, "standoff": 0.0, "mode": "points"}
        assert _post(srv.url + "api/save", body, None)[0] == 403  # no token: refused
        assert _post(srv.url + "api/save", body, "wrong")[0] == 403
        # a point without laser data is refused with its reason; nothing is saved
        st, res = _post(srv.url + "api/save", dict(body, points=clicks + [{"u": int(dark[1]), "v": int(dark[0])}]),
                        srv.token)
        assert st == 400 and "point 6" in res["error"] and "dark surface" in res["error"] and not saved
        st, res = _post(srv.url + "api/save", dict(body, approach_offset=-1), srv.token)
        assert st == 400 and "approach offset" in res["error"]
        st, res = _post(srv.url + "api/save", body, srv.token)
        assert st == 200 and res["name"] == "edge1" and res["points"] == 5
        assert srv.wait_saved(1) == res
        rec = saved[0][0]
        assert rec["frame"] == "base" and rec["approach_offset"] == 0.04 and len(rec["points"]) == 5
        assert [p["pixel"] for p in rec["points"]] == [[c["u"], c["v"]] for c in clicks]
        # saving again under the same name is refused (conflict) unless overwrite is asked for
        st, res = _post(srv.url + "api/save", body, srv.token)
        assert st == 409 and "exists" in res["error"]
        st, res = _post(srv.url + "api/save", dict(body, overwrite=True), srv.token)
        assert st == 200 and saved[-1][2] is True


def test_server_refuses_non_loopback(fused):
    with pytest.raises(AimmError, match="loopback"):
        TeachServer(fused, lambda *a: {}, host="0.0.0.0")


def test_build_path_checks_and_tool_poses(fused):
    clicks = [{"u": 280, "v": 200}, {"u": 300, "v": 230}, {"u": 300, "v": 260}]  # on the box front face
    assert all(fused.status[c["v"], c["u"]] == PixelStatus.OK for c in clicks)
    rec = build_path(fused, clicks, approach_offset=0.05, standoff=0.002, mode="trace")
    assert rec["mode"] == "trace" and rec["standoff"] == 0.002
    # a straight trace from the box face to the wall behind it would cut through the box
    with pytest.raises(PathError, match="from point 1 to 2 passes .* under the surface"):
        build_path(fused, [{"u": 300, "v": 260}, {"u": 600, "v": 260}], mode="trace")
    # the same clicks as separate points (approach and retreat at each) are fine
    assert len(build_path(fused, [{"u": 300, "v": 260}, {"u": 600, "v": 260}], mode="points")["points"]) == 2
    for bad in ({"mode": "zigzag"}, {"standoff": 0.06}, {"speed": 0.0}):
        with pytest.raises(PathError):
            build_path(fused, clicks, **bad)
    with pytest.raises(PathError, match="empty"):
        build_path(fused, [])
    P = np.array([p["position"] for p in rec["points"]])
    N = np.array([p["normal"] for p in rec["points"]])
    poses = tool_poses(P, N, 0.05)
    for T, p, n in zip(poses, P, N):
        R = T[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1.0)
        assert np.allclose(R[:, 2], -n / np.linalg.norm(n), atol=1e-6)  # tool z into the surface
        assert np.allclose(T[:3, 3], p + 0.05 * n / np.linalg.norm(n), atol=1e-9)
    # x axis kept continuous between neighbouring points
    assert all(poses[i][:3, 0] @ poses[i + 1][:3, 0] > 0.9 for i in range(len(poses) - 1))
