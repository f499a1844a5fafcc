"""The job queue behind the API: a small interface, and the embedded implementation.

`JobQueue` is all the HTTP layer and the live view use. `EmbeddedQueue` keeps jobs in SQLite in
the data directory and runs them in worker threads of this process. A distributed backend (jobs
in a shared database, workers on other machines, frames over a message bus) implements the same
methods; `live()` is then the place that hands out a frame source fed from the bus.

Workers: `concurrency` slots. A dispatcher thread takes a free slot, claims the oldest queued job
and runs it in a thread of its own. A paused job gives its slot back while it waits (its state
stays in memory, up to `max_paused` paused jobs), so the next queued job runs; on resume it takes
the next free slot before any queued job. A supervisor restarts a dispatcher that died; /healthz
is 503 while none runs or the database keeps failing. Store calls that fail (a lock held by
another process) are retried with backoff and never end a worker; a finished job's result is
written to the table as soon as the database answers again (until then its row stays `running`,
and a restart would run it again: nothing is lost).
"""

from __future__ import annotations

import abc
import json
import logging
import math
import os
import shutil
import sqlite3
import threading
import time
import uuid
from pathlib import Path
from typing import Callable, Optional, TypeVar

from .live import LiveJob
from .runner import RESULT_FORMATS, job_dir, run_job, wall_cap
from .settings import Settings
from .store import FINAL_STATES, JobRecord, JobStore, StoreCorrupt, StoreUnavailable, check_database

T = TypeVar("T")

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

    def health_problems(self) -> list[str]:
        """Why jobs cannot run now (empty: healthy)."""
        return []


class Slots:
    """Worker slots: a running, unpaused job holds one. A job resuming from a pause goes before
    the queue (the dispatcher waits while one is waiting)."""

    def __init__(self, n: int):
        self.free = n
        self.resuming = 0
        self._cond = threading.Condition()

    def acquire(self, stop: threading.Event, priority: bool = False) -> bool:
        """Block until a slot is free (True) or `stop` is set (False)."""
        with self._cond:
            if priority:
                self.resuming += 1
            try:
                while self.free <= 0 or (not priority and self.resuming > 0):
                    if stop.is_set():
                        return False
                    self._cond.wait(0.25)
                if stop.is_set():
                    return False
                self.free -= 1
                return True
            finally:
                if priority:
                    self.resuming -= 1

    def release(self) -> None:
        with self._cond:
            self.free += 1
            self._cond.notify_all()


class EmbeddedQueue(JobQueue):
    """SQLite + worker threads in this process."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self.store: Optional[JobStore] = None  # opened by open() (start() opens it too)
        self._live: dict[str, LiveJob] = {}
        self._cancel_pending: set[str] = set()  # cancelled between claim and start
        self._live_lock = threading.Lock()
        self._wake = threading.Condition()
        self._stopping = threading.Event()
        self._slots = Slots(settings.concurrency)
        self._dispatcher: Optional[threading.Thread] = None
        self._retire = threading.Event()  # ends the dispatcher as if it had died (the supervisor's test)
        self._supervisor: Optional[threading.Thread] = None
        self._job_threads: set[threading.Thread] = set()
        self._started = False
        self._store_error: Optional[tuple[float, str]] = None  # (when, what) of the last failing store call
        self.started_at = time.time()

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Lock the data directory, check the database (StoreCorrupt: refuse to start) and recover
        jobs whose folders have no row. Idempotent; start() calls it."""
        if self.store is not None:
            return
        d = self.settings.data_dir
        d.mkdir(parents=True, exist_ok=True)
        (d / "jobs").mkdir(exist_ok=True)
        (d / "uploads").mkdir(exist_ok=True)
        self._lock_data_dir()
        try:
            db = d / "seamsim.db"
            check_database(db)
            self.store = JobStore(db, timeout=self.settings.db_timeout_s, retry_s=max(2.0, 2 * self.settings.db_timeout_s))
            self._recover_orphans()
        except BaseException:
            self._unlock()
            if self.store is not None:
                self.store.close()
                self.store = None
            raise

    def _recover_orphans(self) -> None:
        """Job folders without a row (the database was emptied or replaced): rebuilt from job.json."""
        known = self.store.ids()
        orphans = [p for p in sorted((self.settings.data_dir / "jobs").iterdir()) if p.is_dir() and p.name not in known]
        if not orphans:
            return
        recs, lost = [], []
        for p in orphans:
            meta = p / "job.json"
            try:
                rec = json.loads(meta.read_text())
                if rec.get("id") != p.name:
                    raise ValueError("id does not match its folder")
            except FileNotFoundError:
                if any(p.iterdir()):
                    lost.append(p.name)
                continue  # an empty folder: a submission that never made it into the table
            except (OSError, ValueError) as e:
                lost.append(f"{p.name} ({e})")
                continue
            results = {f: str((p / f"result.{f}").relative_to(self.settings.data_dir)) for f in RESULT_FORMATS
                       if (p / f"result.{f}").is_file()}
            metrics = None
            if (p / "metrics.json").is_file() and len(results) == len(RESULT_FORMATS):
                try:
                    metrics = json.loads((p / "metrics.json").read_text())
                    results["metrics"] = str((p / "metrics.json").relative_to(self.settings.data_dir))
                except ValueError:
                    metrics = None
            rec["state"] = "done" if metrics is not None else "queued"
            rec.update(metrics=metrics, results=results if metrics is not None else None,
                       finished_at=(p / "metrics.json").stat().st_mtime if metrics is not None else None)
            recs.append(rec)
        if lost:
            raise StoreCorrupt(
                f"{len(lost)} job folder(s) in {self.settings.data_dir / 'jobs'} have no row in the job database and no "
                f"job.json to rebuild it from ({', '.join(lost[:5])}{', ...' if len(lost) > 5 else ''}): the database "
                "was emptied or replaced. Restore it from a backup, or move those folders away to start without them.")
        for rec in sorted(recs, key=lambda r: r.get("created_at", 0)):
            self.store.restore(rec)
        log.warning("recovered %d job(s) from their folders (the database had no rows for them): %d done, %d queued "
                    "again", len(recs), sum(r["state"] == "done" for r in recs), sum(r["state"] == "queued" for r in recs))

    def start(self) -> None:
        if self._started:
            return
        self.open()
        self._started = True
        for staged in (self.settings.data_dir / "uploads").iterdir():  # uploads of requests that died
            if staged.is_file():
                staged.unlink(missing_ok=True)
        again = self.store.requeue_running()
        if again:
            log.warning("re-queued %d job(s) left running by the previous process: %s", len(again), ", ".join(again))
        if not self.settings.start_worker:
            return
        self._start_dispatcher()
        self._supervisor = threading.Thread(target=self._supervise, name="seamsim-progress", daemon=True)
        self._supervisor.start()

    def _start_dispatcher(self) -> None:
        self._retire.clear()
        self._dispatcher = threading.Thread(target=self._dispatch, name="seamsim-worker", daemon=True)
        self._dispatcher.start()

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
        threads = [t for t in (self._dispatcher, self._supervisor) if t is not None] + list(self._job_threads)
        for t in threads:
            t.join(max(0.0, deadline - time.monotonic()))
        alive = [t for t in threads if t.is_alive()]
        if alive:  # a job did not stop in time: its row stays `running` and is re-queued at the next start
            log.warning("%d worker(s) did not stop within %.0f s", len(alive), timeout)
        elif self.store is not None:
            self.store.close()
        self._unlock()

    def _unlock(self) -> None:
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
    def _note_store_error(self, e: BaseException) -> None:
        self._store_error = (time.monotonic(), f"{type(e).__name__}: {e}")

    def _persist(self, what: str, fn: Callable[[], T]) -> T:
        """fn() until it succeeds: a store call a worker must not lose (backoff 0.1 .. 5 s). Raises
        StoreUnavailable only when the service is stopping."""
        delay = 0.1
        while True:
            try:
                out = fn()
                self._store_error = None
                return out
            except (sqlite3.Error, StoreUnavailable) as e:
                self._note_store_error(e)
                if self._stopping.is_set():
                    raise StoreUnavailable(f"{what}: the database did not answer before the service stopped") from e
                log.warning("%s: database error (%s); retrying in %.1f s", what, e, delay)
                self._stopping.wait(delay)
                delay = min(5.0, delay * 2)

    def _dispatch(self) -> None:
        """Take a free slot, claim the next queued job, run it in its own thread; never dies of a job
        or of the database (errors are logged and retried)."""
        delay = 0.1
        while not self._stopping.is_set() and not self._retire.is_set():
            if not self._slots.acquire(self._stopping):
                break
            if self._stopping.is_set() or self._retire.is_set():
                self._slots.release()
                break
            try:
                rec = self.store.claim_next()
                self._store_error = None
                delay = 0.1
            except Exception as e:
                self._slots.release()
                self._note_store_error(e)
                log.warning("cannot claim a job: %s; retrying in %.1f s", e, delay)
                self._stopping.wait(delay)
                delay = min(5.0, delay * 2)
                continue
            if rec is not None and self._stopping.is_set():
                self._slots.release()
                try:
                    self.store.unclaim(rec.id)
                except Exception:  # the row stays running: the next start re-queues it
                    pass
                break
            if rec is None:
                self._slots.release()
                with self._wake:
                    self._wake.wait(0.5)
                continue
            t = threading.Thread(target=self._job_thread, args=(rec,), name=f"seamsim-job-{rec.id}", daemon=True)
            self._job_threads.add(t)
            t.start()

    def _job_thread(self, rec: JobRecord) -> None:
        try:
            import numba
            # per calling thread: concurrent jobs share the cores
            numba.set_num_threads(max(1, numba.config.NUMBA_NUM_THREADS // self.settings.concurrency))
        except Exception:  # pragma: no cover - numba always there
            pass
        holder = {"slot": True}

        def release() -> None:
            if holder["slot"]:
                holder["slot"] = False
                self._slots.release()

        def acquire(stop: threading.Event) -> None:
            holder["slot"] = self._slots.acquire(stop, priority=True)

        try:
            self._run(rec, release, acquire)
        except Exception:
            log.exception("job %s: worker error", rec.id)
        finally:
            release()
            self._job_threads.discard(threading.current_thread())
            with self._wake:
                self._wake.notify_all()

    def _supervise(self) -> None:
        """About once a second: restart a dead dispatcher, copy running jobs' numbers to the table."""
        while not self._stopping.wait(1.0):
            try:
                if self._dispatcher is not None and not self._dispatcher.is_alive() and not self._stopping.is_set() \
                        and not self._retire.is_set():
                    log.error("the job dispatcher thread died: restarting it")
                    self._start_dispatcher()
                self._flush()
            except Exception:
                log.exception("supervisor")

    def _run(self, rec: JobRecord, release: Optional[Callable[[], None]] = None,
             acquire: Optional[Callable[[threading.Event], None]] = None) -> None:
        live = LiveJob(rec.id, rec.name, wall_cap(rec, self.settings), max_pause_s=self.settings.max_pause_s)
        live.release_slot, live.acquire_slot = release, acquire
        with self._live_lock:
            self._live[rec.id] = live
            if rec.id in self._cancel_pending:
                self._cancel_pending.discard(rec.id)
                live.request_stop("cancel")
        if self._stopping.is_set():
            live.request_stop("shutdown")
        log.info("job %s (%s) started, attempt %d", rec.id, rec.name, rec.attempts)
        try:
            out = self._execute(rec, live)
        finally:
            with self._live_lock:
                self._live.pop(rec.id, None)
        numbers = dict(progress=live.progress if out.state != "done" else 1.0, stage=live.stage, sim_time=live.t,
                       steps=live.steps, steps_per_s=live.steps_per_s, seam_gap_mm=live.seam_gap_mm,
                       wall_s=live.elapsed_s())
        if out.state == "requeue":
            try:
                self._persist(f"job {rec.id}: requeue", lambda: self.store.requeue(rec.id))
            except StoreUnavailable:
                pass  # the row stays `running`: the next start re-queues it
            live.finish("queued")
            log.info("job %s stopped by shutdown: back in the queue", rec.id)
            return
        if out.metrics:
            numbers["seam_gap_mm"] = out.metrics.get("seam_gap_max_mm", numbers["seam_gap_mm"])
            numbers["sim_time"] = out.metrics.get("sim_time_s", numbers["sim_time"])
            numbers["steps"] = out.metrics.get("steps", numbers["steps"])
        try:
            self._persist(f"job {rec.id}: finish", lambda: self.store.finish(
                rec.id, out.state, metrics=out.metrics, error=out.error, results=out.results, **numbers))
        except StoreUnavailable:
            log.warning("job %s: %s not recorded before the stop; it runs again at the next start", rec.id, out.state)
        if out.state != "done":
            live.finish(out.state, error=out.error)
        log.info("job %s %s%s", rec.id, out.state, f": {out.error}" if out.error else "")

    def _execute(self, rec: JobRecord, live: LiveJob):
        """Run one claimed job to its Outcome (here, in this thread; server.rayqueue: as a Ray task)."""
        return run_job(rec, live, self.settings)

    def _flush(self) -> None:
        """Copies the live numbers of running jobs to the table (skipped while the database is locked)."""
        with self._live_lock:
            lives = list(self._live.values())
        for lv in lives:
            if lv.state == "running":
                try:
                    self.store.update_progress(lv.job_id, progress=lv.progress, stage=lv.stage, sim_time=lv.t,
                                               steps=lv.steps, steps_per_s=lv.steps_per_s,
                                               seam_gap_mm=lv.seam_gap_mm, wall_s=lv.elapsed_s())
                except Exception as e:  # locked or closing: the next second tries again
                    self._note_store_error(e)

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
        try:
            rec = self.store.insert(job_id, name, pattern, options, rel_mesh)
        except BaseException:
            shutil.rmtree(d, ignore_errors=True)
            raise
        meta = {"id": job_id, "name": name, "pattern": pattern, "options": options, "body_mesh": rel_mesh,
                "created_at": rec.created_at}
        tmp = d / "job.json.part"  # what rebuilds the job's row if the database is ever lost
        tmp.write_text(json.dumps(meta))
        os.replace(tmp, d / "job.json")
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
        if paused and not lv.paused:
            with self._live_lock:
                n = sum(x.paused for x in self._live.values())
            if n >= self.settings.max_paused:
                raise JobConflict(f"{n} jobs are paused already (the limit: each keeps its state in memory); "
                                  "resume or cancel one first")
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
        try:
            queued, running = self.store.count("queued"), self.store.count("running")
        except (sqlite3.Error, StoreUnavailable):
            queued = running = None
        with self._live_lock:
            paused = sum(lv.paused for lv in self._live.values())
        return {"queued": queued, "running": running, "paused": paused, "max_queued": self.settings.max_queued,
                "concurrency": self.settings.concurrency, "free_slots": self._slots.free,
                "workers_alive": int(self._dispatcher is not None and self._dispatcher.is_alive()),
                "uptime_s": round(time.time() - self.started_at, 1)}

    def health_problems(self) -> list[str]:
        out = []
        if self.settings.start_worker and self._started and not (self._dispatcher and self._dispatcher.is_alive()):
            out.append("no worker is running: queued jobs do not start")
        err = self._store_error
        if err is not None and time.monotonic() - err[0] < 10.0:
            out.append(f"the job database is failing (retrying): {err[1]}")
        return out
