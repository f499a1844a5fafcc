"""A restart loses nothing: the real service (`seamsim serve` in a subprocess) is killed mid-run
(SIGKILL, then a graceful SIGTERM with a job paused, then SIGKILL halfway through writing a job's
result files),
started again on the same data directory, and every job reaches done with complete, downloadable
results; results finished before the restart stay as they were."""

from __future__ import annotations

import io
import signal
import subprocess
import time

import httpx
import pytest
import trimesh

from server_util import TINY_OPTIONS, final, running, tiny_pattern, wait_job

pytest.importorskip("fastapi")
from bench.viewcost import free_port, start_service  # noqa: E402

MEDIUM = {"body": "none", "sew_time_max": 0.5, "drape_time_max": 1.0}  # about 2 s of wall time


class Service:
    def __init__(self, data_dir, env=None):
        self.data_dir = data_dir
        self.env = env
        self.proc = None
        self.base = None

    def start(self):
        port = free_port()
        self.proc = start_service(self.data_dir, port, env=self.env)
        self.base = f"http://127.0.0.1:{port}"
        return self

    def get(self, url: str) -> dict:
        r = httpx.get(self.base + url, timeout=30)
        r.raise_for_status()
        return r.json()

    def submit(self, pat, opts) -> str:
        r = httpx.post(self.base + "/api/jobs", json={"pattern": pat, "options": opts}, timeout=30)
        assert r.status_code == 202, r.text
        return r.json()["id"]

    def stop(self, sig):
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise AssertionError("the service did not stop within 30 s")


@pytest.fixture
def service(tmp_path):
    from server.runner import HOLD_ENV
    s = Service(tmp_path / "data", env={HOLD_ENV: f"halfway:{tmp_path / 'holding'}"})
    yield s
    if s.proc is not None and s.proc.poll() is None:
        s.proc.kill()
        s.proc.wait(10)


def _glb(svc: Service, job_id: str) -> bytes:
    r = httpx.get(f"{svc.base}/api/jobs/{job_id}/result.glb", timeout=30)
    assert r.status_code == 200, r.text
    mesh = trimesh.load(io.BytesIO(r.content), file_type="glb", force="mesh")
    assert len(mesh.faces) > 0
    return r.content


def test_restart_after_kill_graceful_stop_and_kill_in_result_write(service):
    svc = service.start()
    early = svc.submit(tiny_pattern("early"), TINY_OPTIONS)
    wait_job(svc.get, early, final, 90, "finished")
    early_glb = _glb(svc, early)
    victim = svc.submit(tiny_pattern("victim", w=16, cell=1.0), MEDIUM)
    queued = [svc.submit(tiny_pattern(f"queued{i}"), TINY_OPTIONS) for i in range(2)]
    wait_job(svc.get, victim, running, 60, "running")
    svc.stop(signal.SIGKILL)  # a crash: no chance to clean up

    svc.start()
    assert svc.get(f"/api/jobs/{early}")["state"] == "done"
    assert _glb(svc, early) == early_glb  # finished results stay as they were
    for jid in [victim, *queued]:
        j = wait_job(svc.get, jid, final, 90, "finished")
        assert j["state"] == "done", j
        _glb(svc, jid)
        assert svc.get(f"/api/jobs/{jid}/metrics.json")["particles"] > 0
    assert svc.get(f"/api/jobs/{victim}")["attempts"] == 2  # it ran again
    assert svc.get(f"/api/jobs/{queued[0]}")["attempts"] == 1

    # a graceful stop (SIGTERM) while a job runs: the job goes back to the queue, nothing is lost
    second = svc.submit(tiny_pattern("second", w=16, cell=1.0), MEDIUM)
    after = svc.submit(tiny_pattern("after"), TINY_OPTIONS)
    wait_job(svc.get, second, running, 60, "running")
    # paused first: the paused state is in memory only, so the restart loses its progress, never the job
    assert httpx.post(f"{svc.base}/api/jobs/{second}/pause", timeout=30).json()["paused"] is True
    assert svc.stop(signal.SIGTERM) in (0, -signal.SIGTERM)  # uvicorn re-raises the signal after its shutdown
    log = svc.proc.log_path.read_text()
    assert "stopped by shutdown: back in the queue" in log, log[-3000:]
    svc.start()
    for jid in (second, after):
        j = wait_job(svc.get, jid, final, 90, "finished")
        assert j["state"] == "done", j
        _glb(svc, jid)
    assert svc.get(f"/api/jobs/{second}")["attempts"] == 2
    listing = svc.get("/api/jobs?limit=100")
    assert listing["total"] == 6 and all(j["state"] == "done" for j in listing["items"])

    # SIGKILL during the result write: result.glb written, result.obj, result.ply and metrics.json not
    # yet (the runner waits there for the job named "halfway", see HOLD_ENV): nothing is served as
    # done; the next start runs the job again, and every file it serves is complete
    jid = svc.submit(tiny_pattern("halfway"), TINY_OPTIONS)
    flag, t0 = svc.data_dir.parent / "holding", time.monotonic()
    while not flag.exists():
        assert time.monotonic() - t0 < 90, svc.get(f"/api/jobs/{jid}")
        time.sleep(0.05)
    folder = svc.data_dir / "jobs" / jid
    assert (folder / "result.glb").is_file() and not (folder / "result.ply").exists()
    assert not (folder / "metrics.json").exists()
    assert svc.get(f"/api/jobs/{jid}")["state"] == "running"
    assert httpx.get(f"{svc.base}/api/jobs/{jid}/result.glb", timeout=30).status_code == 409
    svc.stop(signal.SIGKILL)
    svc.start()
    j = wait_job(svc.get, jid, final, 90, "finished")
    assert j["state"] == "done" and j["attempts"] == 2, j
    _glb(svc, jid)
    for fmt in ("obj", "ply"):
        r = httpx.get(f"{svc.base}/api/jobs/{jid}/result.{fmt}", timeout=30)
        assert r.status_code == 200, r.text
        assert len(trimesh.load(io.BytesIO(r.content), file_type=fmt, force="mesh").faces) > 0
    assert svc.get(f"/api/jobs/{jid}/metrics.json")["particles"] > 0
    assert not list(folder.glob("*.part*"))  # no temporary file left behind

