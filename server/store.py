"""The job table: SQLite (standard library) in the data directory.

Everything a job needs to run again is in its row (pattern JSON, options JSON, the path of an
uploaded body mesh), so a restart loses nothing. States:

    queued -> running -> done | failed | cancelled        (queued -> cancelled directly too)

A job found `running` when the store opens belonged to a process that died or was stopped: it is
put back to `queued` (its `attempts` count says how often it was started).
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

STATES = ("queued", "running", "done", "failed", "cancelled")
FINAL_STATES = ("done", "failed", "cancelled")

SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT UNIQUE NOT NULL,
    name TEXT NOT NULL,
    state TEXT NOT NULL,
    pattern TEXT NOT NULL,
    options TEXT NOT NULL,
    body_mesh TEXT,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    updated_at REAL NOT NULL,
    progress REAL NOT NULL DEFAULT 0,
    stage TEXT,
    sim_time REAL NOT NULL DEFAULT 0,
    steps INTEGER NOT NULL DEFAULT 0,
    steps_per_s REAL NOT NULL DEFAULT 0,
    seam_gap_mm REAL,
    metrics TEXT,
    error TEXT,
    results TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    wall_s REAL NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs (state, seq);
"""


@dataclass
class JobRecord:
    id: str
    seq: int
    name: str
    state: str
    pattern: dict
    options: dict
    body_mesh: Optional[str]
    created_at: float
    started_at: Optional[float] = None
    finished_at: Optional[float] = None
    updated_at: float = 0.0
    progress: float = 0.0
    stage: Optional[str] = None
    sim_time: float = 0.0
    steps: int = 0
    steps_per_s: float = 0.0
    seam_gap_mm: Optional[float] = None
    metrics: Optional[dict] = None
    error: Optional[str] = None
    results: dict[str, str] = field(default_factory=dict)  # format -> path relative to the data dir
    attempts: int = 0
    wall_s: float = 0.0

    @property
    def final(self) -> bool:
        return self.state in FINAL_STATES


def _row(r: sqlite3.Row) -> JobRecord:
    d = dict(r)
    for k in ("pattern", "options"):
        d[k] = json.loads(d[k])
    d["metrics"] = json.loads(d["metrics"]) if d["metrics"] else None
    d["results"] = json.loads(d["results"]) if d["results"] else {}
    return JobRecord(**d)


class JobStore:
    """Thread-safe access to the job table (one connection, one lock; WAL journal)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None, timeout=30)
        self._db.row_factory = sqlite3.Row
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ---- writes
    def insert(self, job_id: str, name: str, pattern: dict, options: dict, body_mesh: Optional[str]) -> JobRecord:
        now = time.time()
        with self._lock:
            self._db.execute(
                "INSERT INTO jobs (id, name, state, pattern, options, body_mesh, created_at, updated_at) "
                "VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
                (job_id, name, json.dumps(pattern), json.dumps(options), body_mesh, now, now))
            return self.get(job_id)

    def requeue_running(self) -> list[str]:
        """Put jobs left `running` by a previous process back to `queued`; returns their ids."""
        with self._lock:
            ids = [r["id"] for r in self._db.execute("SELECT id FROM jobs WHERE state = 'running'")]
            self._db.execute("UPDATE jobs SET state = 'queued', progress = 0, stage = NULL, updated_at = ? "
                             "WHERE state = 'running'", (time.time(),))
            return ids

    def claim_next(self) -> Optional[JobRecord]:
        """The oldest queued job, atomically switched to running (None if there is none)."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                r = self._db.execute("SELECT id FROM jobs WHERE state = 'queued' ORDER BY seq LIMIT 1").fetchone()
                if r is None:
                    self._db.execute("COMMIT")
                    return None
                now = time.time()
                self._db.execute("UPDATE jobs SET state = 'running', started_at = ?, updated_at = ?, "
                                 "attempts = attempts + 1, progress = 0, stage = 'prepare', error = NULL "
                                 "WHERE id = ?", (now, now, r["id"]))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            return self.get(r["id"])

    def update_progress(self, job_id: str, **values: Any) -> None:
        allowed = {"progress", "stage", "sim_time", "steps", "steps_per_s", "seam_gap_mm", "wall_s"}
        bad = set(values) - allowed
        if bad:
            raise KeyError(f"not progress fields: {sorted(bad)}")
        if not values:
            return
        cols = ", ".join(f"{k} = ?" for k in values)
        with self._lock:
            self._db.execute(f"UPDATE jobs SET {cols}, updated_at = ? WHERE id = ? AND state = 'running'",
                             (*values.values(), time.time(), job_id))

    def finish(self, job_id: str, state: str, *, metrics: Optional[dict] = None, error: Optional[str] = None,
               results: Optional[dict] = None, **progress: Any) -> None:
        if state not in FINAL_STATES:
            raise ValueError(f"not a final state: {state!r}")
        now = time.time()
        sets = ["state = ?", "finished_at = ?", "updated_at = ?", "metrics = ?", "error = ?", "results = ?"]
        args: list[Any] = [state, now, now, json.dumps(metrics) if metrics is not None else None, error,
                           json.dumps(results) if results else None]
        for k, v in progress.items():
            sets.append(f"{k} = ?")
            args.append(v)
        with self._lock:
            self._db.execute(f"UPDATE jobs SET {', '.join(sets)} WHERE id = ?", (*args, job_id))

    def requeue(self, job_id: str) -> None:
        """A running job goes back to the queue (the service is stopping)."""
        with self._lock:
            self._db.execute("UPDATE jobs SET state = 'queued', progress = 0, stage = NULL, updated_at = ? "
                             "WHERE id = ? AND state = 'running'", (time.time(), job_id))

    def cancel_queued(self, job_id: str) -> bool:
        """queued -> cancelled; False if the job was not queued (any more)."""
        now = time.time()
        with self._lock:
            cur = self._db.execute("UPDATE jobs SET state = 'cancelled', finished_at = ?, updated_at = ?, "
                                   "error = 'cancelled before it started' WHERE id = ? AND state = 'queued'",
                                   (now, now, job_id))
            return cur.rowcount == 1

    # ---- reads
    def get(self, job_id: str) -> Optional[JobRecord]:
        with self._lock:
            r = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return _row(r) if r else None

    def list(self, offset: int = 0, limit: int = 50, state: Optional[str] = None) -> tuple[list[JobRecord], int]:
        """Newest first."""
        where, args = ("WHERE state = ?", [state]) if state else ("", [])
        with self._lock:
            total = self._db.execute(f"SELECT COUNT(*) FROM jobs {where}", args).fetchone()[0]
            rows = self._db.execute(f"SELECT * FROM jobs {where} ORDER BY seq DESC LIMIT ? OFFSET ?",
                                    (*args, limit, offset)).fetchall()
        return [_row(r) for r in rows], int(total)

    def count(self, state: str) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM jobs WHERE state = ?", (state,)).fetchone()[0])

    def queue_position(self, job_id: str) -> Optional[int]:
        """0 for the next job to run, None if not queued."""
        with self._lock:
            r = self._db.execute("SELECT seq FROM jobs WHERE id = ? AND state = 'queued'", (job_id,)).fetchone()
            if r is None:
                return None
            return int(self._db.execute("SELECT COUNT(*) FROM jobs WHERE state = 'queued' AND seq < ?",
                                        (r["seq"],)).fetchone()[0])

    def mean_wall_s(self, last: int = 10) -> Optional[float]:
        """Mean wall time of the last finished jobs (for Retry-After)."""
        with self._lock:
            rows = self._db.execute("SELECT wall_s FROM jobs WHERE state = 'done' AND wall_s > 0 "
                                    "ORDER BY seq DESC LIMIT ?", (last,)).fetchall()
        return sum(r[0] for r in rows) / len(rows) if rows else None

    def find_active(self, name: str) -> Optional[JobRecord]:
        """A queued, running or done job of this name (the --demo job is queued only once)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM jobs WHERE name = ? AND state IN ('queued', 'running', 'done') "
                                 "ORDER BY seq DESC LIMIT 1", (name,)).fetchone()
        return _row(r) if r else None
