"""Ray, for real: a two-node cluster on loopback (ray.cluster_utils.Cluster: a head and one worker
node, one CPU each), shared by the tests of this module (seamsim.batch.cluster, server.rayqueue):
- `seamsim batch --ray`: the same six garments give bit-identical results (GLB bytes, every metric
  but the timings) on Ray and on the local pool, with the workers writing the files or returning
  them; a worker node killed mid-batch still ends with every job done exactly once (last: it
  takes the node away);
- `seamsim serve --queue ray`: a job's progress and frames come back from its Ray task, a pause
  holds it and a resume moves it on, a cancel stops it, and a job completes with its files in the
  service's folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections import Counter
from pathlib import Path

import pytest

# every address on loopback: without this Ray swaps 127.0.0.1 for the machine's outward address
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
ray = pytest.importorskip("ray", reason="ray is not installed: pip install 'seamsim[cluster]'")

from conftest import PATTERNS_DIR, two_rects  # noqa: E402
from seamsim.batch import TIMING_KEYS, Job, run_batch  # noqa: E402

FAST = {"body": "none", "sew_time_max": 0.1, "drape_time_max": 0.05, "drape_time_min": 0.0}


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster
    c = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "include_dashboard": False,
        "_system_config": {"health_check_period_ms": 500, "health_check_failure_threshold": 3}})
    node = c.add_node(num_cpus=1)
    ray.init(address=c.address, runtime_env={"env_vars": {"NUMBA_NUM_THREADS": "1"}}, log_to_driver=False)
    try:
        yield c, node
    finally:
        ray.shutdown()
        c.shutdown()


def _six(tmp_path: Path) -> list[Job]:
    """Six small garments: five pairs of squares in free space (sizes, a seed) and the tube on the
    mannequin at 5 cm cells."""
    jobs = []
    for name, w, h in (("a", 10, 10), ("b", 12, 10), ("c", 14, 10), ("d", 10, 12), ("e", 12, 12)):
        p = tmp_path / f"{name}.json"
        p.write_text(json.dumps(two_rects(w, h, 2.0, name=name)))
        jobs.append(Job(source=str(p), pattern=p, options=dict(FAST)))
    tube = PATTERNS_DIR / "tube.json"
    jobs.append(Job(source="tube", pattern=tube, options={"cell_cm": 5.0, "sew_time_max": 0.05, "drape_time_max": 0.02,
                                                          "drape_time_min": 0.0}))
    return jobs


def _results(out: Path, res) -> dict[str, tuple[str, dict]]:
    got = {}
    for r in res.rows:
        assert r["outcome"] == "done", r["error"]
        rec = json.loads((out / r["record"]).read_text())
        assert rec["numba_threads"] == 1
        metrics = {k: v for k, v in rec["metrics"].items() if k not in TIMING_KEYS}
        got[r["id"]] = (hashlib.sha256((out / r["glb"]).read_bytes()).hexdigest(), metrics)
    return got


def test_ray_gives_the_local_pool_results_bit_for_bit(cluster, tmp_path):
    local = run_batch(_six(tmp_path), tmp_path / "local", workers=2, quiet=True)
    on_ray = run_batch(_six(tmp_path), tmp_path / "ray", ray_address="auto", quiet=True)
    want = _results(tmp_path / "local", local)
    assert len(want) == 6 and _results(tmp_path / "ray", on_ray) == want
    pids = {json.loads((tmp_path / "ray" / r["record"]).read_text())["pid"] for r in on_ray.rows}
    assert os.getpid() not in pids  # ran in Ray's workers
    # a node without the driver's disk: the workers return the files, the driver writes them
    returned = run_batch(_six(tmp_path)[:2], tmp_path / "returned", ray_address="auto", quiet=True, ray_shared=False)
    got = _results(tmp_path / "returned", returned)
    assert got == {k: want[k] for k in got} and len(got) == 2


def test_the_service_on_ray_completes_a_job_and_cancels_one(cluster, tmp_path):
    from fastapi.testclient import TestClient
    from server_util import BASE, LONG_OPTIONS, TINY_OPTIONS, final, running, tiny_pattern, wait_job

    from server import Settings, create_app
    from server.rayqueue import RayQueue
    queue = RayQueue(Settings(data_dir=tmp_path / "data", max_particles=20_000, wall_cap_s=120), "auto")
    with TestClient(create_app(queue.settings, queue), base_url=BASE) as client:
        def get(url):
            return client.get(url).json()
        health = get("/healthz")
        assert health["queue"]["backend"] == "ray" and health["queue"]["concurrency"] == 2  # the cluster's CPUs
        long = client.post("/api/jobs", json={"pattern": tiny_pattern("long"), "options": LONG_OPTIONS}).json()
        tiny = client.post("/api/jobs", json={"pattern": tiny_pattern("tiny", 12.0), "options": TINY_OPTIONS}).json()
        job = wait_job(get, long["id"], running, 60, "running")  # its numbers come from the remote task
        assert job["sim_time_s"] > 0 and job["stage"] in ("sew", "drape")
        lv = queue.live(long["id"])
        wait_job(get, long["id"], lambda j: lv.frame is not None, 30, "sending frames")
        assert lv.model is not None and lv.frame.x.shape[-1] == 3  # the view built the job's model here
        assert client.post(f"/api/jobs/{long['id']}/pause").json()["paused"] is True  # reaches the task too
        time.sleep(1.0)
        s0 = get(f"/api/jobs/{long['id']}")["steps"]
        time.sleep(0.6)
        assert get(f"/api/jobs/{long['id']}")["steps"] == s0
        assert client.post(f"/api/jobs/{long['id']}/resume").json()["paused"] is False
        wait_job(get, long["id"], lambda j: j["steps"] > s0, 30, "moving again")
        assert client.delete(f"/api/jobs/{long['id']}").json()["state"] == "cancelled"
        gone = wait_job(get, long["id"], final, 30, "cancelled")
        assert gone["state"] == "cancelled" and gone["error"].startswith("cancelled at t =")
        done = wait_job(get, tiny["id"], final, 60, "finished")
        assert done["state"] == "done" and done["metrics"]["particles"] > 0, done
        glb = client.get(done["urls"]["result_glb"])
        assert glb.status_code == 200 and glb.content[:4] == b"glTF"
        assert client.get(done["urls"]["metrics"]).json() == done["metrics"]


def test_a_worker_node_killed_mid_batch_still_finishes_every_job_once(cluster, tmp_path):
    c, node = cluster
    jobs = _six(tmp_path)
    for j in jobs:
        j.options["drape_time_max"] = 0.4  # long enough that the other node is inside a job at the kill
    out = tmp_path / "out"
    seen = []

    def on_record(rec):
        seen.append(rec["id"])
        if len(seen) == 1:
            c.remove_node(node, allow_graceful=False)  # its raylet and workers are killed

    res = run_batch(jobs, out, ray_address="auto", quiet=True, on_record=on_record)
    assert [r["outcome"] for r in res.rows] == ["done"] * 6, [r["error"] for r in res.rows]
    assert Counter(seen) == Counter(r["id"] for r in res.rows) and len(set(seen)) == 6  # once each
    assert sorted(p.name for p in out.glob("*.json")) == sorted(r["record"] for r in res.rows)
    assert len(list(out.glob("*.glb"))) == 6 and not list(out.glob(".*.part"))
    for r in res.rows:
        rec = json.loads((out / r["record"]).read_text())
        assert rec["glb_sha256"] == hashlib.sha256((out / r["glb"]).read_bytes()).hexdigest()
