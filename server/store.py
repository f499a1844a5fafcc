"""The job table: SQLite (standard library) in the data directory.

Everything a job needs to run again is in its row (pattern JSON, options JSON, the path of an
uploaded body mesh), so a restart loses nothing. States:

    queued -> running -> done | failed | cancelled        (queued -> cancelled directly too)

A job found `running` when the store opens belonged to a process that died or was stopped: it is
put back to `queued` (its `attempts` count says how often it was started).

Robust against itself: a call that finds the database locked (another process holds it) waits
`timeout` seconds, then retries with backoff for `retry_s`; after that it raises StoreUnavailable
(the API answers 503, the workers keep retrying). At open, the file is checked (`open_store`):
not a SQLite file, a failed integrity check or a foreign schema refuse to start with a message
that says what to do; an emptied database is rebuilt from the job folders' `job.json` files.
"""

from __future__ import annotations

import functools
import json
import logging
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

log = logging.getLogger("seamsim.server")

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


COLUMNS = {"seq", "id", "name", "state", "pattern", "options", "body_mesh", "created_at", "started_at", "finished_at",
           "updated_at", "progress", "stage", "sim_time", "steps", "steps_per_s", "seam_gap_mm", "metrics", "error",
           "results", "attempts", "wall_s"}


class StoreUnavailable(RuntimeError):
    """The database stayed locked or failing for longer than the store retries."""


class StoreCorrupt(RuntimeError):
    """The database file cannot be used: the service refuses to start on it."""


def _locked(e: BaseException) -> bool:
    return isinstance(e, sqlite3.OperationalError) and any(w in str(e).lower() for w in ("locked", "busy"))


def retrying(fn):
    """Retry a store call while the database is locked (backoff 50 ms .. 1 s, for retry_s)."""
    @functools.wraps(fn)
    def wrapper(self, *a, **kw):
        deadline = time.monotonic() + self.retry_s
        delay = 0.05
        while True:
            try:
                return fn(self, *a, **kw)
            except sqlite3.OperationalError as e:
                if not _locked(e):
                    raise
                if time.monotonic() + delay > deadline:
                    raise StoreUnavailable(f"the job database is locked by another process ({e}); "
                                           f"retried for {self.retry_s:g} s") from None
                time.sleep(delay)
                delay = min(1.0, delay * 2)
    return wrapper


def _row(r: sqlite3.Row) -> JobRecord:
    d = dict(r)
    for k in ("pattern", "options"):
        d[k] = json.loads(d[k])
    d["metrics"] = json.loads(d["metrics"]) if d["metrics"] else None
    d["results"] = json.loads(d["results"]) if d["results"] else {}
    return JobRecord(**d)


class JobStore:
    """Thread-safe access to the job table (one connection, one lock; WAL journal)."""

    def __init__(self, path: Path, timeout: float = 5.0, retry_s: float = 10.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.retry_s = retry_s
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None, timeout=timeout)
        self._db.row_factory = sqlite3.Row
        self._setup()

    @retrying
    def _setup(self) -> None:
        with self._lock:
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ---- writes
    @retrying
    def insert(self, job_id: str, name: str, pattern: dict, options: dict, body_mesh: Optional[str]) -> JobRecord:
        now = time.time()
        with self._lock:
            self._db.execute(
                "INSERT INTO jobs (id, name, state, pattern, options, body_mesh, created_at, updated_at) "
                "VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
                (job_id, name, json.dumps(pattern), json.dumps(options), body_mesh, now, now))
            return self.get(job_id)

    @retrying
    def requeue_running(self) -> list[str]:
        """Put jobs left `running` by a previous process back to `queued`; returns their ids."""
        with self._lock:
            ids = [r["id"] for r in self._db.execute("SELECT id FROM jobs WHERE state = 'running'")]
            self._db.execute("UPDATE jobs SET state = 'queued', progress = 0, stage = NULL, updated_at = ? "
                             "WHERE state = 'running'", (time.time(),))
            return ids

    @retrying
    def claim_next(self) -> Optional[JobRecord]:
        """The oldest queued job, atomically switched to running (None if there is none)."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")  # a lock error here leaves no transaction open (retried)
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
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise
            return self.get(r["id"])

    @retrying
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

    @retrying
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

    @retrying
    def requeue(self, job_id: str) -> None:
        """A running job goes back to the queue (the service is stopping)."""
        with self._lock:
            self._db.execute("UPDATE jobs SET state = 'queued', progress = 0, stage = NULL, updated_at = ? "
                             "WHERE id = ? AND state = 'running'", (time.time(), job_id))

    @retrying
    def unclaim(self, job_id: str) -> None:
        """A job claimed as the service began to stop goes back as it was (the claim is not an attempt)."""
        with self._lock:
            self._db.execute("UPDATE jobs SET state = 'queued', progress = 0, stage = NULL, attempts = attempts - 1, "
                             "updated_at = ? WHERE id = ? AND state = 'running'", (time.time(), job_id))

    @retrying
    def cancel_queued(self, job_id: str) -> bool:
        """queued -> cancelled; False if the job was not queued (any more)."""
        now = time.time()
        with self._lock:
            cur = self._db.execute("UPDATE jobs SET state = 'cancelled', finished_at = ?, updated_at = ?, "
                                   "error = 'cancelled before it started' WHERE id = ? AND state = 'queued'",
                                   (now, now, job_id))
            return cur.rowcount == 1

    def restore(self, rec: dict) -> None:
        """Insert a job recovered from its folder's job.json (see EmbeddedQueue.open)."""
        with self._lock:
            self._db.execute(
                "INSERT OR IGNORE INTO jobs (id, name, state, pattern, options, body_mesh, created_at, updated_at, "
                "finished_at, metrics, results, error) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (rec["id"], rec["name"], rec["state"], json.dumps(rec["pattern"]), json.dumps(rec["options"]),
                 rec.get("body_mesh"), rec["created_at"], time.time(), rec.get("finished_at"),
                 json.dumps(rec["metrics"]) if rec.get("metrics") is not None else None,
                 json.dumps(rec["results"]) if rec.get("results") else None, rec.get("error")))

    def ids(self) -> set[str]:
        with self._lock:
            return {r[0] for r in self._db.execute("SELECT id FROM jobs")}

    # ---- reads
    @retrying
    def get(self, job_id: str) -> Optional[JobRecord]:
        with self._lock:
            r = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return _row(r) if r else None

    @retrying
    def list(self, offset: int = 0, limit: int = 50, state: Optional[str] = None) -> tuple[list[JobRecord], int]:
        """Newest first."""
        where, args = ("WHERE state = ?", [state]) if state else ("", [])
        with self._lock:
            total = self._db.execute(f"SELECT COUNT(*) FROM jobs {where}", args).fetchone()[0]
            rows = self._db.execute(f"SELECT * FROM jobs {where} ORDER BY seq DESC LIMIT ? OFFSET ?",
                                    (*args, limit, offset)).fetchall()
        return [_row(r) for r in rows], int(total)

    @retrying
    def count(self, state: str) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM jobs WHERE state = ?", (state,)).fetchone()[0])

    @retrying
    def queue_position(self, job_id: str) -> Optional[int]:
        """0 for the next job to run, None if not queued."""
        with self._lock:
            r = self._db.execute("SELECT seq FROM jobs WHERE id = ? AND state = 'queued'", (job_id,)).fetchone()
            if r is None:
                return None
            return int(self._db.execute("SELECT COUNT(*) FROM jobs WHERE state = 'queued' AND seq < ?",
                                        (r["seq"],)).fetchone()[0])

    @retrying
    def mean_wall_s(self, last: int = 10) -> Optional[float]:
        """Mean wall time of the last finished jobs (for Retry-After)."""
        with self._lock:
            rows = self._db.execute("SELECT wall_s FROM jobs WHERE state = 'done' AND wall_s > 0 "
                                    "ORDER BY seq DESC LIMIT ?", (last,)).fetchall()
        return sum(r[0] for r in rows) / len(rows) if rows else None

    @retrying
    def find_active(self, name: str) -> Optional[JobRecord]:
        """A queued, running or done job of this name (the --demo job is queued only once)."""
        with self._lock:
            r = self._db.execute("SELECT * FROM jobs WHERE name = ? AND state IN ('queued', 'running', 'done') "
                                 "ORDER BY seq DESC LIMIT 1", (name,)).fetchone()
        return _row(r) if r else None


def check_database(path: Path) -> None:
    """Refuse a database file that is not a usable seamsim job table (StoreCorrupt, with what to do).
    A missing or 0-byte file is fine here (the caller decides whether that means "emptied")."""
    path = Path(path)
    if not path.exists() or path.stat().st_size == 0:
        return
    what = (f"Move it away (e.g. `mv {path} {path}.broken`) and start again: the service then rebuilds the "
            f"job list from the job folders in {path.parent / 'jobs'} (their job.json files).")
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5)
        try:
            res = [r[0] for r in db.execute("PRAGMA quick_check").fetchall()]
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            cols = {r[1] for r in db.execute("PRAGMA table_info(jobs)")} if "jobs" in tables else set()
        finally:
            db.close()
    except sqlite3.DatabaseError as e:
        if _locked(e):
            raise StoreCorrupt(f"the job database {path} is locked by another process ({e}): is another "
                               "program holding it?") from None
        raise StoreCorrupt(f"the job database {path} is damaged or not a SQLite file ({e}). {what}") from None
    if res != ["ok"]:
        raise StoreCorrupt(f"the job database {path} failed its integrity check ({'; '.join(res[:3])}). {what}")
    if tables and "jobs" not in tables:
        raise StoreCorrupt(f"{path} is a SQLite database but not seamsim's (tables: {', '.join(sorted(tables))}). "
                           f"{what}")
    if "jobs" in tables and not COLUMNS <= cols:
        raise StoreCorrupt(f"the job table in {path} lacks the columns {', '.join(sorted(COLUMNS - cols))} "
                           f"(another version of seamsim?). {what}")
