"""Helpers shared by the tests/test_server_*.py files (not a test module)."""

from __future__ import annotations

import time
from typing import Callable

from conftest import two_rects

BASE = "http://127.0.0.1"  # TestClient's Host: the service accepts only its own names (server/guard.py)
# tiny jobs: two 10 x 10 cm panels at 2 cm cells, free space, short simulated-time caps: ~1 s each
TINY_OPTIONS = {"body": "none", "sew_time_max": 0.2, "drape_time_max": 0.3}
# a job that runs until cancelled (the tests cancel it): eq_speed 0 never settles, so a fast host
# cannot finish it before the cancel (a 2 x 25-particle job settled in free space before test_ray's cancel)
LONG_OPTIONS = {"body": "none", "sew_time_max": 60, "drape_time_max": 120, "eq_speed": 0.0}
FINAL = ("done", "failed", "cancelled")


def tiny_pattern(name: str = "tiny", w: float = 10.0, cell: float = 2.0) -> dict:
    p = two_rects(w, w, cell)
    p["name"] = name
    return p


def wait_job(get: Callable[[str], dict], job_id: str, until: Callable[[dict], bool], timeout: float = 60.0,
             what: str = "") -> dict:
    """Poll get(url) until `until(job)`; fails with the last state after `timeout` seconds."""
    t0 = time.monotonic()
    job = get(f"/api/jobs/{job_id}")
    while not until(job):
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"job {job_id} not {what or 'ready'} after {timeout:.0f} s: {job}")
        time.sleep(0.05)
        job = get(f"/api/jobs/{job_id}")
    return job


def running(job: dict) -> bool:
    if job["state"] in FINAL:
        raise AssertionError(f"job ended instead of running: {job['state']} {job['error']}")
    return job["state"] == "running" and job["steps"] > 0


def final(job: dict) -> bool:
    return job["state"] in FINAL
