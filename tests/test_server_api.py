"""The REST API through FastAPI's TestClient: every endpoint, each error status, the live-view proxy."""

from __future__ import annotations

import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from conftest import PATTERNS_DIR, pattern, rect, seam, side
from seamsim import cli
from engine.pattern import check_pattern
from server_util import BASE, LONG_OPTIONS, TINY_OPTIONS, final, running, tiny_pattern, wait_job

fastapi = pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from server import Settings, create_app  # noqa: E402

BROKEN = pattern([{"name": "bowtie", "outline": [[0, 0], [10, 10], [10, 0], [0, 10]]}, rect("ok", 10, 10),
                  rect("silk", 10, 10, fabric="silkk")],
                 [seam("ghost seam", side("ok", 0, 1), side("ghost", 0, 1))])


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    d = tmp_path_factory.mktemp("seamsim-data")
    app = create_app(Settings(data_dir=d, concurrency=1, max_particles=20_000, wall_cap_s=120,
                              max_pattern_bytes=200_000, viewer_idle_s=5))
    with TestClient(app, base_url=BASE) as c:
        c.data_dir = d
        yield c


def get(client):
    return lambda url: client.get(url).json()


def submit(client, pat=None, **opts) -> dict:
    r = client.post("/api/jobs", json={"pattern": pat or tiny_pattern(), "options": {**TINY_OPTIONS, **opts}})
    assert r.status_code == 202, r.text
    return r.json()


def finished(client, job_id: str, timeout: float = 60) -> dict:
    return wait_job(get(client), job_id, final, timeout, "finished")


# ------------------------------------------------------------------------------------- meta, catalogue
def test_healthz(client):
    r = client.get("/healthz")
    assert r.status_code == 200
    h = r.json()
    assert h["status"] == "ok" and h["queue"]["workers_alive"] == 1 and h["queue"]["concurrency"] == 1
    assert h["problems"] == [] and "threads" not in h and "pid" not in h["queue"]  # nothing to aim at


def test_openapi_docs_list_every_endpoint(client):
    docs = client.get("/docs")
    assert docs.status_code == 200 and "/openapi.json" in docs.text
    assert "cdn" not in docs.text.lower()  # the Swagger UI assets are served locally (works offline)
    for url in ("/docs-static/swagger-ui-bundle.js", "/docs-static/swagger-ui.css"):
        assert client.get(url).status_code == 200
    assert client.get("/redoc").status_code == 200
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for p in ("/api/jobs", "/api/jobs/{job_id}", "/api/jobs/{job_id}/result.{fmt}", "/api/jobs/{job_id}/metrics.json",
              "/api/patterns", "/api/patterns/{name}", "/api/bodies", "/api/fabrics", "/api/validate", "/healthz"):
        assert p in paths, p
    assert {"get", "post"} <= set(paths["/api/jobs"]) and "delete" in paths["/api/jobs/{job_id}"]
    body = paths["/api/jobs"]["post"]["requestBody"]["content"]
    assert set(body) == {"application/json", "multipart/form-data"}
    assert "pattern" in body["multipart/form-data"]["schema"]["properties"]
    assert "Pattern" in spec["components"]["schemas"] and "JobRequest" in spec["components"]["schemas"]


def test_patterns(client):
    r = client.get("/api/patterns")
    assert r.status_code == 200
    names = {p["name"]: p for p in r.json()}
    assert {"tshirt", "tube"} <= set(names) and names["tshirt"]["valid"] and names["tshirt"]["pieces"] >= 4
    r = client.get("/api/patterns/tube")
    assert r.status_code == 200 and r.json() == json.loads((PATTERNS_DIR / "tube.json").read_text())
    r = client.get("/api/patterns/nope")
    assert r.status_code == 404 and "tshirt" in r.json()["detail"]


def test_bodies_and_fabrics(client):
    bodies = {b["name"]: b for b in client.get("/api/bodies").json()}
    assert {"default", "none", "upload"} <= set(bodies)
    assert bodies["default"]["vertices"] > 10_000 and 1.5 < bodies["default"]["height_m"] < 1.9
    fabrics = {f["name"]: f for f in client.get("/api/fabrics").json()}
    assert "cotton" in fabrics and len(fabrics) >= 10
    assert 0.1 < fabrics["cotton"]["areal_density_kg_m2"] < 0.2 and fabrics["cotton"]["stretch_warp_n_m"] > 0


def test_page_and_static_files_are_self_contained(client):
    r = client.get("/")
    assert r.status_code == 200 and "/static/app.js" in r.text
    for name in ("app.js", "style.css"):
        assert client.get(f"/static/{name}").status_code == 200
    root = Path(__file__).resolve().parent.parent / "static"
    for f in root.iterdir():
        text = f.read_text()
        assert "http://" not in text and "https://" not in text.replace("http://www.w3.org", ""), f


# ------------------------------------------------------------------------------------- validation
def _validate_cli_lines(tmp_path, data) -> list[str]:
    import contextlib
    f = tmp_path / "p.json"
    f.write_text(json.dumps(data))
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        cli.main(["validate", str(f)])
    return [ln for ln in (out.getvalue() + err.getvalue()).splitlines() if ln.startswith(("error:", "warning:"))]


def test_validate_valid_pattern(client):
    r = client.post("/api/validate", json={"pattern": tiny_pattern(), "options": TINY_OPTIONS})
    assert r.status_code == 200, r.text
    v = r.json()
    assert v["valid"] and "piece 'front'" in v["summary"] and v["particles_estimate"] > 0


def test_validate_invalid_pattern_gives_the_cli_problem_list(client, tmp_path):
    expected = _validate_cli_lines(tmp_path, BROKEN)
    assert len(expected) >= 3
    for route in ("/api/validate", "/api/jobs"):
        r = client.post(route, json={"pattern": BROKEN})
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["valid"] is False
        assert [p["text"] for p in body["problems"]] == expected
        assert all(p["field"] == "pattern" for p in body["problems"])
    # multipart upload: the same list
    r = client.post("/api/jobs", files={"pattern": ("broken.json", json.dumps(BROKEN), "application/json")})
    assert r.status_code == 422 and [p["text"] for p in r.json()["problems"]] == expected


def test_validate_broken_json_file(client):
    r = client.post("/api/jobs", files={"pattern": ("x.json", b'{"units": "cm", "pieces": [}', "application/json")})
    assert r.status_code == 422
    [p] = r.json()["problems"]
    assert p["field"] == "pattern" and "JSON" in p["text"] and "line 1" in p["text"]


@pytest.mark.parametrize("opts, field, words", [
    ({"fabric": "silkk"}, "fabric", "unknown fabric 'silkk'"),
    ({"cell_cm": 0.01}, "cell_cm", "greater than or equal to 0.1"),
    ({"join": "glue"}, "join", "'bonding' or 'naive'"),
    ({"body": "giant"}, "body", "unknown body 'giant'"),
    ({"body": "upload"}, "body_mesh", "needs a mesh file"),
    ({"colour": "red"}, "colour", "Extra inputs are not permitted"),
    ({"seed": -1}, "seed", "greater than or equal to 0"),
])
def test_bad_options_are_422_with_the_field_at_fault(client, opts, field, words):
    r = client.post("/api/jobs", json={"pattern": tiny_pattern(), "options": opts})
    assert r.status_code == 422, r.text
    probs = [p for p in r.json()["problems"] if p["level"] == "error"]
    assert any(p["field"] == field and words in p["text"] for p in probs), probs


def test_bad_option_does_not_hide_other_problems(client):
    r = client.post("/api/jobs", data={"join": "glue", "fabric": "silkk"},
                    files={"pattern": ("t.json", json.dumps(tiny_pattern()), "application/json")})
    assert r.status_code == 422
    fields = {p["field"] for p in r.json()["problems"]}
    assert {"join", "fabric"} <= fields


def test_particle_cap_is_422(client):
    r = client.post("/api/jobs", json={"pattern": tiny_pattern(w=200, cell=1.0), "options": {"body": "none"}})
    assert r.status_code == 422
    [p] = r.json()["problems"]
    assert "over the cap of 20,000" in p["text"] and p["field"] == "pattern"
    r = client.post("/api/jobs", json={"pattern": tiny_pattern(w=100, cell=5.0), "options": {"cell_cm": 0.5}})
    assert r.status_code == 422 and r.json()["problems"][0]["field"] == "cell_cm"


def test_no_pattern_is_422(client):
    r = client.post("/api/jobs", data={"body": "none"}, files={"nothing": ("a.txt", b"x")})
    assert r.status_code == 422 and r.json()["problems"][0]["field"] == "pattern"
    r = client.post("/api/jobs", json={"pattern_name": "nope"})
    assert r.status_code == 422 and "no bundled pattern 'nope'" in r.json()["problems"][0]["text"]


def test_unsupported_media_type_is_415(client):
    r = client.post("/api/jobs", content=b"units: cm", headers={"content-type": "text/yaml"})
    assert r.status_code == 415 and "multipart/form-data" in r.json()["detail"]
    assert client.post("/api/validate", content=b"x", headers={"content-type": "text/plain"}).status_code == 415


def test_too_large_is_413(client):
    big = tiny_pattern()
    big["name"] = "x" * 300_000
    r = client.post("/api/jobs", files={"pattern": ("big.json", json.dumps(big), "application/json")})
    assert r.status_code == 413 and "over the limit" in r.json()["detail"]


def test_bad_body_mesh_upload_is_422(client):
    files = {"pattern": ("t.json", json.dumps(tiny_pattern()), "application/json"),
             "body_mesh": ("body.obj", b"this is not a mesh\n", "text/plain")}
    r = client.post("/api/jobs", files=files)
    assert r.status_code == 422
    assert any(p["field"] == "body_mesh" for p in r.json()["problems"])
    files["body_mesh"] = ("body.docx", b"x", "application/octet-stream")
    r = client.post("/api/jobs", files=files)
    assert r.status_code == 422 and "unsupported mesh format .docx" in r.json()["problems"][0]["text"]
    assert not list((client.data_dir / "uploads").iterdir())  # rejected uploads are not kept


# ------------------------------------------------------------------------------------- jobs
def test_submit_run_and_download(client):
    r = client.post("/api/jobs", json={"pattern": tiny_pattern("shirtlet"), "options": TINY_OPTIONS})
    assert r.status_code == 202
    job = r.json()
    assert r.headers["location"] == f"/api/jobs/{job['id']}" == job["urls"]["self"]
    assert job["state"] in ("queued", "running") and job["name"] == "shirtlet"
    assert job["urls"]["view"] == f"/view/{job['id']}/"
    done = finished(client, job["id"])
    assert done["state"] == "done", done
    assert done["progress"] == 1.0 and done["sim_time_s"] > 0 and done["steps"] > 0 and done["steps_per_s"] > 0
    assert done["metrics"]["particles"] > 0 and done["error"] is None and done["attempts"] == 1
    assert done["started_at"] and done["finished_at"] and done["finished_at"] >= done["started_at"]
    m = client.get(done["urls"]["metrics"])
    assert m.status_code == 200 and m.json() == done["metrics"]
    glb = client.get(done["urls"]["result_glb"])
    assert glb.status_code == 200 and glb.headers["content-type"] == "model/gltf-binary"
    assert "attachment" in glb.headers["content-disposition"]
    mesh = trimesh.load(io.BytesIO(glb.content), file_type="glb", force="mesh")
    assert len(mesh.faces) > 0 and np.isfinite(mesh.vertices).all()
    for fmt in ("obj", "ply"):
        r = client.get(done["urls"][f"result_{fmt}"])
        assert r.status_code == 200
        m2 = trimesh.load(io.BytesIO(r.content), file_type=fmt, force="mesh", process=False)
        assert len(m2.faces) == len(mesh.faces)
    assert client.get(f"/api/jobs/{job['id']}/result.stl").status_code == 404


def test_multipart_submit_with_uploaded_body_mesh(client, tmp_path):
    box = trimesh.creation.box(extents=(0.3, 0.3, 0.3))
    box.apply_translation((0.05, 0.05, -0.2))
    data = box.export(file_type="obj")
    files = {"pattern": ("panels.json", json.dumps(tiny_pattern("on-a-box")), "application/json"),
             "body_mesh": ("box.obj", data.encode() if isinstance(data, str) else data, "model/obj")}
    form = {"sew_time_max": "0.1", "drape_time_max": "0.2", "fabric": "royal-target", "join": "bonding"}
    r = client.post("/api/jobs", files=files, data=form)
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["options"]["body"] == "upload" and job["body_mesh"] == "body.obj"
    assert job["options"]["fabric"] == "royal-target" and job["options"]["sew_time_max"] == 0.1
    done = finished(client, job["id"])
    assert done["state"] == "done", done
    assert "body_collision" in done["metrics"]["passes"]


def test_bundled_pattern_by_name(client):
    r = client.post("/api/validate", json={"pattern_name": "tube", "options": {"cell_cm": 3}})
    assert r.status_code == 200 and "tube" in r.json()["summary"]


def test_list_jobs_paged(client):
    ids = [submit(client, tiny_pattern(f"page{i}"))["id"] for i in range(3)]
    for i in ids:
        finished(client, i)
    r = client.get("/api/jobs?limit=2")
    assert r.status_code == 200
    page = r.json()
    assert page["total"] >= 3 and len(page["items"]) == 2 and page["next"] == "/api/jobs?offset=2&limit=2"
    assert [j["id"] for j in page["items"]] == ids[::-1][:2]  # newest first
    page2 = client.get(page["next"]).json()
    assert page2["items"][0]["id"] == ids[0] and page2["offset"] == 2
    done = client.get("/api/jobs?state=done&limit=200").json()
    assert all(j["state"] == "done" for j in done["items"]) and set(ids) <= {j["id"] for j in done["items"]}
    assert client.get("/api/jobs?state=sleeping").status_code == 422
    assert client.get("/api/jobs?limit=0").status_code == 422
    assert client.get("/api/jobs?offset=-1").status_code == 422


def test_unknown_job_is_404_everywhere(client):
    for method, url in (("get", "/api/jobs/nope"), ("delete", "/api/jobs/nope"), ("get", "/api/jobs/nope/result.glb"),
                        ("get", "/api/jobs/nope/metrics.json"), ("post", "/api/jobs/nope/pause"),
                        ("post", "/api/jobs/nope/resume"), ("get", "/view/nope/")):
        r = getattr(client, method)(url)
        assert r.status_code == 404, (method, url, r.status_code)


def test_cancel_running_job_stops_the_simulation(client):
    job = submit(client, tiny_pattern("forever", w=20, cell=1.0), **LONG_OPTIONS)
    wait_job(get(client), job["id"], running, 60, "running")
    assert client.get(job["urls"]["result_glb"]).status_code == 409  # not done yet
    r = client.delete(f"/api/jobs/{job['id']}")
    assert r.status_code == 200, r.text
    j = r.json()
    assert j["state"] == "cancelled" and "cancelled at t =" in j["error"]
    steps = j["steps"]
    # the worker is free again: a new job runs to the end
    nxt = submit(client, tiny_pattern("after-cancel"))
    assert finished(client, nxt["id"])["state"] == "done"
    assert client.get(f"/api/jobs/{job['id']}").json()["steps"] == steps  # it never ran on
    r = client.get(job["urls"]["result_glb"])
    assert r.status_code == 409 and "cancelled" in r.json()["detail"]
    assert client.delete(f"/api/jobs/{job['id']}").status_code == 409  # already finished


def test_cancel_queued_job(client):
    blocker = submit(client, tiny_pattern("blocker", w=20, cell=1.0), **LONG_OPTIONS)
    queued = submit(client, tiny_pattern("waiting"))
    wait_job(get(client), blocker["id"], running, 60, "running")
    j = client.get(f"/api/jobs/{queued['id']}").json()
    assert j["state"] == "queued" and j["queue_position"] == 0
    r = client.delete(f"/api/jobs/{queued['id']}")
    assert r.status_code == 200 and r.json()["state"] == "cancelled"
    assert client.delete(f"/api/jobs/{blocker['id']}").json()["state"] == "cancelled"
    assert client.get(f"/api/jobs/{queued['id']}").json()["steps"] == 0


def test_pause_and_resume(client):
    job = submit(client, tiny_pattern("pausable", w=20, cell=1.0), **LONG_OPTIONS)
    wait_job(get(client), job["id"], running, 60, "running")
    r = client.post(f"/api/jobs/{job['id']}/pause")
    assert r.status_code == 200 and r.json()["paused"] is True
    time.sleep(0.3)
    s0 = client.get(f"/api/jobs/{job['id']}").json()["steps"]
    time.sleep(0.5)
    s1 = client.get(f"/api/jobs/{job['id']}").json()
    assert s1["steps"] == s0 and s1["state"] == "running" and s1["paused"]
    r = client.post(f"/api/jobs/{job['id']}/resume")
    assert r.status_code == 200 and r.json()["paused"] is False
    wait_job(get(client), job["id"], lambda j: j["steps"] > s0, 30, "moving again")
    client.post(f"/api/jobs/{job['id']}/pause")
    assert client.delete(f"/api/jobs/{job['id']}").json()["state"] == "cancelled"  # a paused job cancels too
    assert client.post(f"/api/jobs/{job['id']}/resume").status_code == 409


def test_wall_time_cap_ends_the_job_with_the_metrics_of_where_it_stopped(client):
    job = submit(client, tiny_pattern("capped", w=20, cell=1.0), **{**LONG_OPTIONS, "wall_time_cap_s": 1.0})
    j = finished(client, job["id"], 60)
    assert j["state"] == "done", j
    m = client.get(job["urls"]["metrics"]).json()
    assert m["converged"] is False and m["stop_reason"].startswith("wall-time cap of 1 s reached at t = "), m
    assert m["seam_gap_max_mm"] > 0 and m["steps"] >= 0  # the cap counts the whole job: the build too


def test_full_queue_is_429_with_retry_after(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, max_queued=2, start_worker=False))
    with TestClient(app, base_url=BASE) as c:
        for i in range(2):
            assert c.post("/api/jobs", json={"pattern": tiny_pattern(f"q{i}")}).status_code == 202
        r = c.post("/api/jobs", json={"pattern": tiny_pattern("q3")})
        assert r.status_code == 429
        assert int(r.headers["retry-after"]) >= 1 and r.json()["max_queued"] == 2
        assert "queue is full" in r.json()["detail"]
        # a cancelled job frees its place
        first = c.get("/api/jobs").json()["items"][-1]
        assert c.delete(f"/api/jobs/{first['id']}").status_code == 200
        assert c.post("/api/jobs", json={"pattern": tiny_pattern("q3")}).status_code == 202


# ------------------------------------------------------------------------------------- live view
def _listening_addresses(port: int) -> set[str]:
    addrs = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        ip, p = local.split(":")
        if int(p, 16) == port and state == "0A":  # LISTEN
            addrs.add(".".join(str(int(ip[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return addrs


def test_view_page_and_proxied_live_stream(client):
    import viser
    from server.viewclient import camera_message

    job = submit(client, tiny_pattern("watched", w=20, cell=1.0), **LONG_OPTIONS)
    wait_job(get(client), job["id"], running, 60, "running")
    page = client.get(job["urls"]["view"])
    assert page.status_code == 200 and "<html" in page.text.lower() and len(page.content) > 100_000
    assert client.get(f"/view/{job['id']}").status_code == 200
    with client.websocket_connect(f"ws://127.0.0.1/view/{job['id']}", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        assert ws.accepted_subprotocol == f"viser-v{viser.__version__}"
        ws.send_bytes(camera_message())
        sizes = [len(ws.receive_bytes()) for _ in range(12)]
    assert sum(sizes) > 20_000, sizes  # scene, GUI and garment frames arrived
    viewer = client.app.state.viewers.get(job["id"])
    assert viewer is not None and viewer.frames_sent >= 1
    if Path("/proc/net/tcp").exists():
        assert _listening_addresses(viewer.port) == {"127.0.0.1"}
    themes = [m for m in viewer.server._websock_server._broadcast_buffer.message_from_id.values()
              if type(m).__name__ == "ThemeConfigurationMessage"]
    assert themes and themes[-1].show_share_button is False
    assert client.delete(f"/api/jobs/{job['id']}").json()["state"] == "cancelled"


def test_running_job_view_shows_the_mannequin_before_the_garment(client):
    """engine.assemble's on_prepared hands the run's Model and Body to the view: the mannequin is in
    the scene before the first garment frame, and the view draws the run's own Model (not a rebuilt one)."""
    import viser
    from server.viewclient import camera_message

    pat = tiny_pattern("in front of the mannequin", w=20, cell=2.0)
    for piece, x in zip(pat["pieces"], (-20, 0)):
        piece["placement"] = {"translation": [x, 100, 40]}  # cm: a sheet 40 cm in front of the chest
    job = submit(client, pat, **{**LONG_OPTIONS, "body": "default"})
    wait_job(get(client), job["id"], running, 120, "running")
    assert client.get(job["urls"]["view"]).status_code == 200
    with client.websocket_connect(f"ws://127.0.0.1/view/{job['id']}", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        ws.send_bytes(camera_message())
        for _ in range(12):
            ws.receive_bytes()
    viewer = client.app.state.viewers.get(job["id"])
    deadline = time.monotonic() + 30
    while viewer.frames_sent < 1 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert viewer.frames_sent >= 1
    ids = {(type(m).__name__, getattr(m, "name", None)): i
           for i, m in viewer.server._websock_server._broadcast_buffer.message_from_id.items()}
    body, garment = ids.get(("MeshMessage", "/body")), ids.get(("GlbMessage", "/garment/tension0"))
    assert body is not None and garment is not None and body < garment
    live = viewer.live
    assert live is not None and live.model is not None and live.body is not None
    assert viewer._model is live.model  # nothing built twice
    assert client.delete(f"/api/jobs/{job['id']}").json()["state"] == "cancelled"


def test_view_socket_for_unknown_job_is_refused(client):
    from starlette.websockets import WebSocketDisconnect
    with pytest.raises(WebSocketDisconnect) as e:
        with client.websocket_connect("ws://127.0.0.1/view/nope", subprotocols=["viser-v1"]) as ws:
            ws.receive_bytes()
    assert e.value.code == 4404


def test_check_pattern_is_the_validator():
    """The API's 422 list is check_pattern's, item for item (the CLI prints the same list)."""
    geom, probs = check_pattern(BROKEN)
    assert geom is None and [str(p) for p in probs if p.level == "error"]


def test_one_job_at_a_time_by_default(client):
    a = submit(client, tiny_pattern("first", w=20, cell=1.0), **LONG_OPTIONS)
    b = submit(client, tiny_pattern("second", w=20, cell=1.0), **LONG_OPTIONS)
    wait_job(get(client), a["id"], running, 60, "running")
    assert client.get(f"/api/jobs/{b['id']}").json()["state"] == "queued"
    assert client.get("/healthz").json()["queue"]["running"] == 1
    for j in (b, a):
        assert client.delete(f"/api/jobs/{j['id']}").json()["state"] == "cancelled"


def test_finished_job_reopens_in_the_viewer(client):
    import viser
    from server.viewclient import camera_message
    job = submit(client, tiny_pattern("reopened"))
    assert finished(client, job["id"])["state"] == "done"
    with client.websocket_connect(f"ws://127.0.0.1/view/{job['id']}", subprotocols=[f"viser-v{viser.__version__}"]) as ws:
        ws.send_bytes(camera_message())
        total = sum(len(ws.receive_bytes()) for _ in range(2))
        viewer = client.app.state.viewers.get(job["id"])
        for _ in range(200):
            if viewer._result_shown:
                break
            time.sleep(0.05)
    assert viewer._result_shown and total > 0  # the result.glb is on show
    assert viewer._glb_nodes[0] is not None and viewer._plain_node is not None


def test_demo_job_is_queued_once(tmp_path):
    for _ in range(2):  # a second start on the same data dir does not queue it again
        with TestClient(create_app(Settings(data_dir=tmp_path, demo="tube", start_worker=False)), base_url=BASE) as c:
            jobs = c.get("/api/jobs").json()
            assert jobs["total"] == 1 and jobs["items"][0]["name"] == "tube"
            assert jobs["items"][0]["state"] == "queued" and jobs["items"][0]["options"]["body"] == "default"


def test_cli_has_serve():
    args = cli.build_parser().parse_args(["serve", "--data-dir", "d", "--demo", "tshirt"])
    assert args.fn is cli.cmd_serve and args.host == "127.0.0.1" and args.port == 8000 and args.demo == "tshirt"


def test_api_stays_responsive_while_a_job_runs(client):
    job = submit(client, tiny_pattern("busy", w=20, cell=1.0), **LONG_OPTIONS)
    wait_job(get(client), job["id"], running, 60, "running")
    worst = 0.0
    for _ in range(20):
        t = time.perf_counter()
        assert client.get("/healthz").status_code == 200
        worst = max(worst, time.perf_counter() - t)
    assert worst < 1.0, f"an API call took {worst:.2f} s while a job ran"
    assert client.delete(f"/api/jobs/{job['id']}").json()["state"] == "cancelled"


def test_one_service_per_data_dir(tmp_path):
    with TestClient(create_app(Settings(data_dir=tmp_path, start_worker=False)), base_url=BASE):
        with pytest.raises(RuntimeError, match="in use by another seamsim service"):
            with TestClient(create_app(Settings(data_dir=tmp_path, start_worker=False)), base_url=BASE):
                pass
    with TestClient(create_app(Settings(data_dir=tmp_path, start_worker=False)), base_url=BASE) as c:  # released on stop
        assert c.get("/healthz").status_code == 200


def test_user_text_is_escaped_in_the_view():
    from server.viewer import md_text
    out = md_text("<img src=x onerror=alert(1)> *x* [l](u)")
    assert "<" not in out and ">" not in out and "\\*x\\*" in out and "\\[l\\]" in out
