"""Nobody from elsewhere (server/guard.py): foreign Host names, cross-origin writes and websockets,
the token, the live-view ports, the headers on the page. In-process (TestClient) except where a
real socket is the point."""

from __future__ import annotations

import subprocess
import sys

import httpx
import pytest

from server_util import BASE, TINY_OPTIONS, tiny_pattern

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402
from starlette.websockets import WebSocketDisconnect  # noqa: E402

from server import Settings, create_app  # noqa: E402

TOKEN = "a-test-token-of-some-length"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("sec"), start_worker=False))
    with TestClient(app, base_url=BASE) as c:
        yield c


def test_foreign_host_is_refused(client):
    for host in ("evil.example", "127.0.0.1.evil.example", "localhost.attacker.net"):
        r = client.get("/api/jobs", headers={"host": host})
        assert r.status_code == 421 and "does not name this service" in r.json()["detail"], host
    for host in ("127.0.0.1:8000", "localhost:8000", "[::1]:8000", "LOCALHOST"):
        assert client.get("/api/jobs", headers={"host": host}).status_code == 200, host


def test_cross_origin_writes_are_refused(client):
    pat = {"pattern": tiny_pattern(), "options": TINY_OPTIONS}
    for origin in ("http://evil.example", "http://127.0.0.1:9999", "null", "https://127.0.0.1"):
        r = client.post("/api/jobs", json=pat, headers={"origin": origin})
        assert r.status_code == 403 and "cross-origin" in r.json()["detail"], origin
        assert client.delete("/api/jobs/x", headers={"origin": origin}).status_code == 403
    assert client.get("/api/jobs").json()["total"] == 0  # nothing was created
    r = client.post("/api/jobs", json=pat, headers={"origin": "http://127.0.0.1"})  # the page itself
    assert r.status_code == 202, r.text
    assert client.post("/api/validate", json=pat).status_code == 200  # tools without Origin (curl)


def test_cross_origin_websocket_is_refused(client):
    job = client.get("/api/jobs").json()["items"]
    job_id = job[0]["id"] if job else "none"
    with pytest.raises(WebSocketDisconnect) as e:
        with client.websocket_connect(f"ws://127.0.0.1/view/{job_id}", headers={"origin": "http://evil.example"}):
            pass
    assert e.value.code == 1008


def test_security_headers(client):
    page = client.get("/")
    assert page.headers["x-content-type-options"] == "nosniff" and page.headers["x-frame-options"] == "SAMEORIGIN"
    csp = page.headers["content-security-policy"]
    assert "script-src 'self';" in csp and "frame-ancestors 'self'" in csp and "unsafe-eval" not in csp
    view = client.get("/view/none/")  # viser's client unpacks its own script and WebAssembly: its own policy
    assert "'wasm-unsafe-eval'" in view.headers["content-security-policy"] and view.headers["x-frame-options"]
    api = client.get("/api/jobs")
    assert api.headers["x-content-type-options"] == "nosniff"


def test_healthz_shows_no_pids_threads_or_ports(client):
    h = client.get("/healthz").json()
    text = str(h)
    assert "pid" not in text and "threads" not in h and "port" not in text


def test_token_is_enforced_when_set(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, start_worker=False, token=TOKEN))
    with TestClient(app, base_url=BASE) as c:
        assert c.get("/").status_code == 200  # the page shell loads, its API calls need the token
        for url in ("/api/jobs", "/healthz", "/api/patterns", "/view/x/", "/openapi.json"):
            r = c.get(url)
            assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer"), url
        assert c.get("/api/jobs", headers={"authorization": "Bearer wrong-token-wrong-token"}).status_code == 401
        assert c.get("/api/jobs", headers={"authorization": f"Bearer {TOKEN}"}).status_code == 200
        r = c.get(f"/?token={TOKEN}")  # a first visit with the token sets the cookie for the page and the view
        assert r.status_code == 200 and "HttpOnly" in r.headers["set-cookie"] and "SameSite=Strict" in r.headers["set-cookie"]
        assert c.get("/api/jobs").status_code == 200  # the cookie now carries it
        with pytest.raises(WebSocketDisconnect):
            with TestClient(app, base_url=BASE).websocket_connect("ws://127.0.0.1/view/x"):
                pass


def test_non_loopback_bind_needs_a_token(tmp_path):
    with pytest.raises(ValueError, match="needs a token"):
        Settings(data_dir=tmp_path, host="0.0.0.0", token=None)
    Settings(data_dir=tmp_path, host="0.0.0.0", token=TOKEN)  # fine with one
    r = subprocess.run([sys.executable, "-m", "seamsim.cli", "serve", "--host", "0.0.0.0", "--port", "0",
                        "--data-dir", str(tmp_path / "d")], capture_output=True, text=True, timeout=60,
                       env={"PATH": "/usr/bin:/bin"})
    assert r.returncode == 2 and "needs a token" in r.stderr and "Traceback" not in r.stderr


def test_live_view_port_refuses_direct_connections(client):
    """viser's own port (loopback) answers 403 to anyone but the service's proxy."""
    from server.viewer import guard_viser
    import viser
    assert guard_viser()
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        r = httpx.get(f"http://127.0.0.1:{srv.get_port()}/", timeout=10)
        assert r.status_code == 403
        from websockets.sync.client import connect
        from websockets.exceptions import InvalidStatus
        with pytest.raises(InvalidStatus) as e:
            connect(f"ws://127.0.0.1:{srv.get_port()}", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)
        assert e.value.response.status_code == 403
    finally:
        srv.stop()
