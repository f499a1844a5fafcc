"""The job queue behind the API: a small interface, and the embedded implementation.

`JobQueue` is all the HTTP layer and the live view use. `EmbeddedQueue` keeps jobs in SQLite in
the data directory and runs them in worker threads of this process. A distributed backend (jobs
in a shared database, workers on other machines, frames over a message bus) implements the same
methods; `live()` is then the place that hands out a frame source fed from the bus.
"""

from __future__ import annotations

import abc
import logging
import math
import os
import shutil
import threading
import time
import uuid
from pathlib import Path
from typing import Optional

from .live import LiveJob
from .runner import job_dir, run_job, wall_cap
from .settings import Settings
from .store import FINAL_STATES, JobRecord, JobStore

log = logging.getLogger("seamsim.server")


class QueueFull(Exception):
    def __init__(self, retry_after: int, queued: int, limit: int):
        self.retry_after, self.queued, self.limit = retry_after, queued, limit
        super().__init__(f"the queue is full ({queued} of {limit} jobs waiting); retry in about {retry_after} s")


class JobNotFound(KeyError):
    pass


class JobConflict(Exception):
    """The job is not in a state that allows the operation."""


class JobQueue(abc.ABC):
    """What the API needs from a queue."""

    settings: Settings

    @abc.abstractmethod
    def start(self) -> None: ...

    @abc.abstractmethod
    def stop(self, timeout: float = 30.0) -> None: ...

    @abc.abstractmethod
    def submit(self, name: str, pattern: dict, options: dict, body_mesh: Optional[Path] = None) -> JobRecord:
        """Queue a validated job (raises QueueFull). body_mesh: a staged upload the queue takes over."""

    @abc.abstractmethod
    def get(self, job_id: str) -> Optional[JobRecord]:
        """The job with its live numbers merged in (None if unknown)."""

    @abc.abstractmethod
    def list(self, offset: int = 0, limit: int = 50, state: Optional[str] = None) -> tuple[list[JobRecord], int]: ...

    @abc.abstractmethod
    def cancel(self, job_id: str, wait_s: float = 5.0) -> JobRecord: ...

    @abc.abstractmethod
    def set_paused(self, job_id: str, paused: bool) -> JobRecord: ...

    @abc.abstractmethod
    def is_paused(self, job_id: str) -> bool: ...

    @abc.abstractmethod
    def queue_position(self, job_id: str) -> Optional[int]: ...

    @abc.abstractmethod
    def live(self, job_id: str) -> Optional[LiveJob]:
        """The live frame source of a job running here (None if not running here)."""

    @abc.abstractmethod
    def file(self, job_id: str, name: str) -> Optional[Path]:
        """A file of a job (result.glb, metrics.json, ...) if it exists."""

    @abc.abstractmethod
    def stats(self) -> dict: ...


class EmbeddedQueue(JobQueue):
    """SQLite + worker threads in this process."""

    def __init__(self, settings: Settings):
        self.settings = settings
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        (settings.data_dir / "jobs").mkdir(exist_ok=True)
        (settings.data_dir / "uploads").mkdir(exist_ok=True)
        self.store = JobStore(settings.data_dir / "seamsim.db")
        self._live: dict[str, LiveJob] = {}
        self._cancel_pending: set[str] = set()  # cancelled between claim and start
        self._live_lock = threading.Lock()
        self._wake = threading.Condition()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._started = False
        self.started_at = time.time()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self._started:
            return
        self._lock_data_dir()
        self._started = True
        for staged in (self.settings.data_dir / "uploads").iterdir():  # uploads of requests that died
            if staged.is_file():
                staged.unlink(missing_ok=True)
        again = self.store.requeue_running()
        if again:
            log.warning("re-queued %d job(s) left running by the previous process: %s", len(again), ", ".join(again))
        if not self.settings.start_worker:
            return
        for i in range(self.settings.concurrency):
            t = threading.Thread(target=self._worker, name=f"seamsim-worker-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        t = threading.Thread(target=self._flusher, name="seamsim-progress", daemon=True)
        t.start()
        self._threads.append(t)

    def stop(self, timeout: float = 30.0) -> None:
        """Stop the workers; a running job is stopped and goes back to the queue."""
        self._stopping.set()
        with self._live_lock:
            lives = list(self._live.values())
        for lv in lives:
            lv.request_stop("shutdown")
        with self._wake:
            self._wake.notify_all()
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        alive = [t for t in self._threads if t.is_alive()]
        self._threads.clear()
        if alive:  # a job did not stop in time: its row stays `running` and is re-queued at the next start
            log.warning("%d worker(s) did not stop within %.0f s", len(alive), timeout)
        else:
            self.store.close()
        fh = getattr(self, "_lock_fh", None)
        if fh is not None:
            fh.close()  # releases the lock
            self._lock_fh = None

    def _lock_data_dir(self) -> None:
        """One service per data directory (two would run the same queued jobs twice)."""
        path = self.settings.data_dir / "seamsim.lock"
        fh = open(path, "a+")
        try:
            import fcntl
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # pragma: no cover - not POSIX
            pass
        except OSError:
            fh.seek(0)
            other = fh.read().strip()
            fh.close()
            raise RuntimeError(f"the data directory {self.settings.data_dir} is in use by another seamsim service"
                               f"{f' (pid {other})' if other else ''}") from None
        fh.seek(0)
        fh.truncate()
        fh.write(str(os.getpid()))
        fh.flush()
        self._lock_fh = fh

    # ------------------------------------------------------------------ workers
    def _worker(self) -> None:
        threads = None
        try:
            import numba
            threads = max(1, numba.config.NUMBA_NUM_THREADS // self.settings.concurrency)
            numba.set_num_threads(threads)  # per calling thread: concurrent jobs share the cores
        except Exception:  # pragma: no cover - numba always there
            pass
        while not self._stopping.is_set():
            rec = self.store.claim_next()
            if rec is None:
                with self._wake:
                    self._wake.wait(1.0)
                continue
            self._run(rec)

    def _run(self, rec: JobRecord) -> None:
        live = LiveJob(rec.id, rec.name, wall_cap(rec, self.settings))
        with self._live_lock:
            self._live[rec.id] = live
            if rec.id in self._cancel_pending:
                self._cancel_pending.discard(rec.id)
                live.request_stop("cancel")
        if self._stopping.is_set():
            live.request_stop("shutdown")
        log.info("job %s (%s) started, attempt %d", rec.id, rec.name, rec.attempts)
        try:
            out = run_job(rec, live, self.settings)
        finally:
            with self._live_lock:
                self._live.pop(rec.id, None)
        numbers = dict(progress=live.progress if out.state != "done" else 1.0, stage=live.stage, sim_time=live.t,
                       steps=live.steps, steps_per_s=live.steps_per_s, seam_gap_mm=live.seam_gap_mm,
                       wall_s=live.elapsed_s())
        if out.state == "requeue":
            self.store.requeue(rec.id)
            live.finish("queued")
            log.info("job %s stopped by shutdown: back in the queue", rec.id)
            return
        if out.metrics:
            numbers["seam_gap_mm"] = out.metrics.get("seam_gap_max_mm", numbers["seam_gap_mm"])
            numbers["sim_time"] = out.metrics.get("sim_time_s", numbers["sim_time"])
            numbers["steps"] = out.metrics.get("steps", numbers["steps"])
        self.store.finish(rec.id, out.state, metrics=out.metrics, error=out.error, results=out.results, **numbers)
        if out.state != "done":
            live.finish(out.state, error=out.error)
        log.info("job %s %s%s", rec.id, out.state, f": {out.error}" if out.error else "")

    def _flusher(self) -> None:
        """Copies the live numbers of running jobs to the table about once a second."""
        while not self._stopping.wait(1.0):
            with self._live_lock:
                lives = list(self._live.values())
            for lv in lives:
                if lv.state == "running":
                    try:
                        self.store.update_progress(lv.job_id, progress=lv.progress, stage=lv.stage, sim_time=lv.t,
                                                   steps=lv.steps, steps_per_s=lv.steps_per_s,
                                                   seam_gap_mm=lv.seam_gap_mm, wall_s=lv.elapsed_s())
                    except Exception:  # the store is closing
                        pass

    # ------------------------------------------------------------------ API
    def _retry_after(self) -> int:
        mean = self.store.mean_wall_s() or 60.0
        with self._live_lock:
            lives = list(self._live.values())
        if lives:
            left = min(max(1.0, mean * (1.0 - lv.progress)) for lv in lives)
        else:
            left = mean
        return int(min(3600, max(1, math.ceil(left))))

    def submit(self, name: str, pattern: dict, options: dict, body_mesh: Optional[Path] = None) -> JobRecord:
        queued = self.store.count("queued")
        if queued >= self.settings.max_queued:
            raise QueueFull(self._retry_after(), queued, self.settings.max_queued)
        job_id = uuid.uuid4().hex[:12]
        d = job_dir(self.settings, job_id)
        d.mkdir(parents=True, exist_ok=True)
        rel_mesh = None
        if body_mesh is not None:
            dest = d / f"body{Path(body_mesh).suffix.lower()}"
            shutil.move(str(body_mesh), dest)
            rel_mesh = str(dest.relative_to(self.settings.data_dir))
        rec = self.store.insert(job_id, name, pattern, options, rel_mesh)
        with self._wake:
            self._wake.notify()
        return rec

    def get(self, job_id: str) -> Optional[JobRecord]:
        rec = self.store.get(job_id)
        if rec is None:
            return None
        lv = self.live(job_id)
        if lv is not None and rec.state == "running" and lv.state == "running":
            rec.progress, rec.stage, rec.sim_time, rec.steps = lv.progress, lv.stage, lv.t, lv.steps
            rec.steps_per_s, rec.seam_gap_mm, rec.wall_s = lv.steps_per_s, lv.seam_gap_mm, lv.elapsed_s()
        return rec

    def list(self, offset: int = 0, limit: int = 50, state: Optional[str] = None) -> tuple[list[JobRecord], int]:
        recs, total = self.store.list(offset, limit, state)
        out = []
        for r in recs:
            if r.state == "running":
                r = self.get(r.id) or r
            out.append(r)
        return out, total

    def cancel(self, job_id: str, wait_s: float = 5.0) -> JobRecord:
        rec = self.store.get(job_id)
        if rec is None:
            raise JobNotFound(job_id)
        if rec.state in FINAL_STATES:
            raise JobConflict(f"job {job_id} is already {rec.state}")
        if rec.state == "queued" and self.store.cancel_queued(job_id):
            return self.store.get(job_id)
        with self._live_lock:
            lv = self._live.get(job_id)
            if lv is None:  # claimed by a worker a moment ago, not started yet
                self._cancel_pending.add(job_id)
        if lv is not None:
            lv.request_stop("cancel")
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            cur = self.store.get(job_id)
            if cur is not None and cur.state in FINAL_STATES:
                return cur
            time.sleep(0.02)
        return self.get(job_id)

    def set_paused(self, job_id: str, paused: bool) -> JobRecord:
        rec = self.store.get(job_id)
        if rec is None:
            raise JobNotFound(job_id)
        lv = self.live(job_id)
        if rec.state != "running" or lv is None:
            raise JobConflict(f"job {job_id} is {rec.state}: only a running job can be paused or resumed")
        lv.pause() if paused else lv.resume()
        return self.get(job_id)

    def is_paused(self, job_id: str) -> bool:
        lv = self.live(job_id)
        return bool(lv is not None and lv.paused)

    def queue_position(self, job_id: str) -> Optional[int]:
        return self.store.queue_position(job_id)

    def live(self, job_id: str) -> Optional[LiveJob]:
        with self._live_lock:
            return self._live.get(job_id)

    def file(self, job_id: str, name: str) -> Optional[Path]:
        p = job_dir(self.settings, job_id) / name
        return p if p.is_file() else None

    def stats(self) -> dict:
        return {"queued": self.store.count("queued"), "running": self.store.count("running"),
                "max_queued": self.settings.max_queued, "concurrency": self.settings.concurrency,
                "workers_alive": sum(t.is_alive() for t in self._threads if t.name.startswith("seamsim-worker")),
                "pid": os.getpid(), "uptime_s": time.time() - self.started_at}
