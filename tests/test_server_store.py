"""Robust against its own store and its own queue, with real processes: a SQLite lock held by
another process (the queue waits, says so on /healthz, and recovers: 0 lost), a truncated or
foreign database (a clear refusal at start, exit 2, no traceback), an emptied database (the jobs
rebuilt from their folders), a paused job (the queued one runs meanwhile)."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import time

import pytest

from server_util import BASE, LONG_OPTIONS, TINY_OPTIONS, final, running, tiny_pattern, wait_job

pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402

from server import Settings, create_app  # noqa: E402
from server.store import StoreCorrupt  # noqa: E402

LOCKER = """
import sqlite3, sys, time
db = sqlite3.connect(sys.argv[1], isolation_level=None, timeout=30)
db.execute("BEGIN EXCLUSIVE")
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
db.execute("COMMIT")
"""


def _get(c):
    return lambda url: c.get(url).json()


def _submit(c, name, opts=TINY_OPTIONS, **kw) -> str:
    r = c.post("/api/jobs", json={"pattern": tiny_pattern(name, **kw), "options": opts})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def test_lock_held_by_another_process_then_the_queue_recovers(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, concurrency=1, db_timeout_s=0.2, max_particles=20_000))
    with TestClient(app, base_url=BASE) as c:
        first = _submit(c, "before-lock", {"body": "none", "sew_time_max": 0.3, "drape_time_max": 0.6}, w=16, cell=1.0)
        second = _submit(c, "waiting")
        wait_job(_get(c), first, running, 90, "running")
        locker = subprocess.Popen([sys.executable, "-c", LOCKER, str(tmp_path / "seamsim.db"), "5"],
                                  stdout=subprocess.PIPE, text=True)
        try:
            assert locker.stdout.readline().strip() == "locked"
            unhealthy = None
            t0 = time.monotonic()
            while locker.poll() is None and time.monotonic() - t0 < 10:
                h = c.get("/healthz")
                if h.status_code == 503:
                    unhealthy = h.json()
                    break
                time.sleep(0.1)
            r = c.post("/api/jobs", json={"pattern": tiny_pattern("during-lock"), "options": TINY_OPTIONS})
            during = r.status_code, r.headers.get("retry-after")
        finally:
            locker.wait(30)
        assert unhealthy is not None and "database" in " ".join(unhealthy["problems"]), unhealthy
        assert during[0] in (202, 503) and (during[0] == 202 or during[1])  # refused with Retry-After, or in after a wait
        for jid in (first, second):
            j = wait_job(_get(c), jid, final, 120, "finished")
            assert j["state"] == "done", j  # the worker outlived the lock: nothing lost
        assert c.get("/healthz").status_code == 200


def _make_jobs(d, n=2) -> list[str]:
    with TestClient(create_app(Settings(data_dir=d, start_worker=False)), base_url=BASE) as c:
        return [_submit(c, f"kept{i}") for i in range(n)]


def _serve(d, timeout=90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "seamsim.cli", "serve", "--port", "0", "--data-dir", str(d)],
                          capture_output=True, text=True, timeout=timeout)


def test_truncated_database_is_refused_with_a_clear_message(tmp_path):
    _make_jobs(tmp_path)
    db = tmp_path / "seamsim.db"
    data = db.read_bytes()
    db.write_bytes(data[: len(data) // 2 + 100])
    r = _serve(tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "cannot start" in r.stderr and "seamsim.db" in r.stderr and "Traceback" not in r.stderr
    assert "Move it away" in r.stderr


def test_foreign_database_is_refused(tmp_path):
    other = sqlite3.connect(tmp_path / "seamsim.db")
    other.execute("CREATE TABLE photos (id INTEGER)")
    other.commit()
    other.close()
    with pytest.raises(StoreCorrupt, match="not seamsim's"):
        create_app(Settings(data_dir=tmp_path, start_worker=False)).state.queue.open()


def test_emptied_database_is_rebuilt_from_the_job_folders(tmp_path):
    ids = _make_jobs(tmp_path, 3)
    (tmp_path / "seamsim.db").write_bytes(b"")  # emptied
    for extra in ("seamsim.db-wal", "seamsim.db-shm"):
        (tmp_path / extra).unlink(missing_ok=True)
    with TestClient(create_app(Settings(data_dir=tmp_path, start_worker=False)), base_url=BASE) as c:
        jobs = c.get("/api/jobs").json()
        assert jobs["total"] == 3 and {j["id"] for j in jobs["items"]} == set(ids)  # never silently empty
        assert all(j["state"] == "queued" for j in jobs["items"])
        assert [j["name"] for j in jobs["items"]] == ["kept2", "kept1", "kept0"]  # order kept


def test_job_folders_that_cannot_be_rebuilt_refuse_the_start(tmp_path):
    ids = _make_jobs(tmp_path, 1)
    (tmp_path / "jobs" / ids[0] / "job.json").unlink()
    (tmp_path / "jobs" / ids[0] / "result.glb").write_bytes(b"x")
    (tmp_path / "seamsim.db").write_bytes(b"")
    for extra in ("seamsim.db-wal", "seamsim.db-shm"):
        (tmp_path / extra).unlink(missing_ok=True)
    with pytest.raises(StoreCorrupt, match="no row in the job database and no job.json"):
        create_app(Settings(data_dir=tmp_path, start_worker=False)).state.queue.open()


def test_paused_job_gives_its_worker_to_the_queue(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, concurrency=1, max_paused=1, max_particles=20_000))
    with TestClient(app, base_url=BASE) as c:
        long = _submit(c, "paused-one", LONG_OPTIONS, w=20, cell=1.0)
        wait_job(_get(c), long, running, 90, "running")
        assert c.post(f"/api/jobs/{long}/pause").json()["paused"] is True
        queued = _submit(c, "runs-meanwhile")
        j = wait_job(_get(c), queued, final, 120, "finished")
        assert j["state"] == "done", j  # the only worker slot went to the queued job
        paused = c.get(f"/api/jobs/{long}").json()
        assert paused["state"] == "running" and paused["paused"]
        steps = paused["steps"]
        another = _submit(c, "second-long", LONG_OPTIONS, w=20, cell=1.0)
        wait_job(_get(c), another, running, 90, "running")
        r = c.post(f"/api/jobs/{another}/pause")
        assert r.status_code == 409 and "paused already" in r.json()["detail"]  # max_paused
        assert c.delete(f"/api/jobs/{another}").json()["state"] == "cancelled"
        assert c.post(f"/api/jobs/{long}/resume").json()["paused"] is False
        wait_job(_get(c), long, lambda j: j["steps"] > steps, 60, "stepping again")  # resumed from its state
        assert c.get(f"/api/jobs/{long}").json()["attempts"] == 1
        assert c.delete(f"/api/jobs/{long}").json()["state"] == "cancelled"
        meta = json.loads((tmp_path / "jobs" / long / "job.json").read_text())
        assert meta["id"] == long and meta["pattern"]["name"] == "paused-one"


def test_a_dead_worker_is_reported_and_restarted(tmp_path):
    app = create_app(Settings(data_dir=tmp_path, concurrency=1, max_particles=20_000))
    with TestClient(app, base_url=BASE) as c:
        q = app.state.queue
        q._retire.set()  # the dispatcher ends as a crashed one would
        q._dispatcher.join(10)
        h = c.get("/healthz")
        assert h.status_code == 503 and "no worker is running" in h.json()["problems"][0]
        job = _submit(c, "after-restart")
        q._retire.clear()  # the supervisor now sees a dead dispatcher and starts another
        j = wait_job(_get(c), job, final, 120, "finished")
        assert j["state"] == "done" and c.get("/healthz").status_code == 200
