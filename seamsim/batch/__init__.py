"""`seamsim batch`: assemble many patterns, on this machine's cores or on a Ray cluster.

Orchestration above the engine (the engine knows nothing of it), in parts:
- jobs: inputs -> Job (options, a content-hash name); a re-run skips what is done by that name;
- worker: execute() one job in a worker process (never raises) and write its files atomically;
- local / cluster: the pools (worker processes on this machine, or Ray tasks);
- report: the progress line and summary.csv (and .parquet).
run_batch() here is the driver: plan (what is done, what runs), run on a pool, write the summary.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional

from .jobs import (NOT_IN_HASH, RECORD_FORMAT, BatchError, Job, body_digest, collect_jobs, engine_build, job_id,
                   name_jobs, read_manifest, spec_of)
from .report import SUMMARY_COLUMNS, SUMMARY_METRICS, TIMING_KEYS, BatchProgress, summary_row, write_summary
from .worker import execute, read_record, warm_worker, write_result

__all__ = ["BatchError", "BatchProgress", "BatchResult", "Job", "NOT_IN_HASH", "RECORD_FORMAT", "SUMMARY_COLUMNS",
           "SUMMARY_METRICS", "TIMING_KEYS", "body_digest", "collect_jobs", "engine_build", "execute", "job_id",
           "name_jobs", "needs_run", "plan", "read_manifest", "read_record", "run_batch", "spec_of", "summary_row",
           "warm_worker", "write_result", "write_summary"]


def needs_run(rec: Optional[dict[str, Any]], job: Job, retry_failed: bool) -> bool:
    """A job runs unless it is done, or failed / capped and not to be retried (a job stopped by the
    wall-time cap runs again when the cap is now larger: the cap is not part of the name)."""
    if rec is None:
        return True
    if rec["outcome"] == "done":
        return False
    if retry_failed:
        return True
    if rec.get("failure") == "wall_cap":
        old = (rec.get("options") or {}).get("wall_cap_s")
        new = job.options.get("wall_cap_s")
        return new is None or (old is not None and new > old)
    return False


def plan(jobs: list[Job], out: Path, retry_failed: bool = False) -> tuple[list[Job], dict[str, dict]]:
    """Name the jobs; (the distinct jobs to run, the records of those an earlier run finished)."""
    name_jobs(jobs)
    records: dict[str, dict] = {}
    todo: list[Job] = []
    seen: set[str] = set()
    for j in jobs:
        if j.error or j.id in seen:
            continue
        seen.add(j.id)
        rec = read_record(out, j.id)
        if needs_run(rec, j, retry_failed):
            todo.append(j)
        else:
            records[j.id] = rec
    return todo, records


@dataclass
class BatchResult:
    rows: list[dict[str, Any]]
    ran: int  # jobs run now
    reused: int  # finished jobs whose result an earlier run left
    failed: int  # failed or stopped by the wall-time cap
    interrupted: bool
    wall_s: float
    summary: list[Path]


def _lock(out: Path):
    """One batch driver per output folder (two would run the same jobs twice)."""
    fh = open(out / ".seamsim-batch.lock", "a+")
    try:
        import fcntl
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:  # pragma: no cover - not POSIX
        pass
    except OSError:
        fh.close()
        raise BatchError(f"{out}: another seamsim batch is writing to this folder") from None
    return fh


def run_batch(jobs: list[Job], out: Path, workers: Optional[int] = None, ray_address: Optional[str] = None,
              retry_failed: bool = False, progress: Optional[BatchProgress] = None, quiet: bool = False,
              ray_shared: Optional[bool] = None, on_record: Optional[Callable[[dict], None]] = None) -> BatchResult:
    """Run every job not yet done (local process pool, or Ray tasks with ray_address) and write the
    summary. Ctrl-C (KeyboardInterrupt) stops the workers, writes the summary of what finished and
    returns with interrupted=True; the same call again resumes. on_record(record): each job as it ends."""
    t0 = time.monotonic()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    lock = _lock(out)
    try:
        for stale in out.glob(".*.part"):  # temporary files of a run that was killed (we hold the lock)
            stale.unlink(missing_ok=True)
        todo, records = plan(jobs, out, retry_failed)
        reused_ids = set(records)
        bad = sum(1 for j in jobs if j.error)
        reused_failed = sum(records[i]["outcome"] != "done" for i in reused_ids)
        bar = progress or BatchProgress(len({j.id for j in jobs if not j.error}) + bad, quiet=quiet)
        bar.earlier_done, bar.earlier_failed = len(reused_ids) - reused_failed, bad + reused_failed

        def finished(rec: dict) -> None:
            records[rec["id"]] = rec
            if rec["outcome"] == "done":
                bar.done += 1
            else:
                bar.failed += 1
            if on_record is not None:
                on_record(rec)
            bar.update()

        interrupted = False
        try:
            if todo and ray_address is not None:
                from .cluster import run_on_ray
                run_on_ray(todo, out, ray_address, finished, bar, shared=ray_shared)
            elif todo:
                from .local import run_local
                run_local(todo, out, workers or os.cpu_count() or 1, finished, bar)
        except KeyboardInterrupt:
            interrupted = True
        bar.running = bar.starting = 0
        bar.close()
        rows = [summary_row(j, None if j.error else records.get(j.id), j.id in reused_ids) for j in jobs]
        summary = write_summary(out, rows)
    finally:
        lock.close()
    failed = sum(r["outcome"] in ("failed", "capped") for r in rows)
    reused = sum(r["outcome"] == "done" and r["reused"] for r in rows)
    return BatchResult(rows=rows, ran=len(todo), reused=reused, failed=failed, interrupted=interrupted,
                       wall_s=time.monotonic() - t0, summary=summary)
