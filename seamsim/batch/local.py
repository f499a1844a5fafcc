"""The local pool of `seamsim batch`: one worker process per core, one job at a time each.

A worker starts with NUMBA_NUM_THREADS=1 (jobs, not threads, share the cores), loads the numba
kernels once (engine warm_up: from numba's cache) and then runs jobs sent over its pipe, writing
each result itself (seamsim.batch.worker.execute). The driver knows which job each worker runs, so a
worker that dies (killed, out of memory, a crash in native code) fails exactly that job, with
its exit status, and is replaced; the batch goes on. Workers ignore SIGINT: on Ctrl-C the driver
stops them (what they were writing is a temporary file, removed at the next start) and returns.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import time
from collections import deque
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Callable, Optional

from .jobs import BatchError, Job, spec_of
from .report import BatchProgress
from .worker import failed_record

MAX_START_FAILURES = 3  # workers that die before they are ready: the pool cannot work here


def _worker(conn: Connection, out: str) -> None:
    """A worker process: warm the kernels once, then run jobs until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ["NUMBA_NUM_THREADS"] = "1"  # before numba is imported (spawned: nothing is yet)
    from .worker import execute, warm_worker
    warm_s = warm_worker()
    conn.send(("ready", os.getpid(), warm_s))
    while True:
        try:
            spec = conn.recv()
        except EOFError:
            return
        if spec is None:
            return
        rec = execute(spec, Path(out))
        conn.send(("done", {k: v for k, v in rec.items() if k != "glb"}))


class _Worker:
    def __init__(self, ctx, out: Path):
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_worker, args=(child, str(out)), daemon=True, name="seamsim-batch-worker")
        self.proc.start()
        child.close()
        self.ready = False
        self.job: Optional[Job] = None
        self.started = 0.0


def _death(proc) -> str:
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"the worker process died ({name}{', out of memory?' if name == 'SIGKILL' else ''})"
    return f"the worker process died (exit status {code})"


def run_local(jobs: list[Job], out: Path, workers: int, finished: Callable[[dict], None],
              bar: BatchProgress) -> None:
    """Run the jobs on `workers` processes; finished(record) for each as it ends (in the driver)."""
    ctx = mp.get_context("spawn")  # a fresh interpreter: NUMBA_NUM_THREADS applies, no inherited threads
    n = max(1, min(workers, len(jobs)))
    pending = deque(jobs)
    pool = [_Worker(ctx, out) for _ in range(n)]
    start_failures = 0
    try:
        while pending or any(w.job is not None for w in pool):
            for w in pool:
                if w.ready and w.job is None and pending:
                    w.job = pending.popleft()
                    w.started = time.time()
                    w.conn.send(spec_of(w.job))
            bar.running = sum(w.job is not None for w in pool)
            bar.starting = sum(not w.ready for w in pool)
            bar.update()
            waits = {w.conn: w for w in pool}
            waits.update({w.proc.sentinel: w for w in pool})
            for obj in wait(list(waits), timeout=1.0):
                w = waits[obj]
                if w not in pool:
                    continue  # replaced already (its pipe and its sentinel both fired)
                msg = None
                if obj is w.conn:
                    try:
                        msg = w.conn.recv()
                    except (EOFError, OSError):
                        msg = None
                if msg is not None and msg[0] == "ready":
                    w.ready = True
                elif msg is not None and msg[0] == "done":
                    w.job = None
                    finished(msg[1])
                else:  # the process is gone
                    w.proc.join(5)
                    if not w.ready:
                        start_failures += 1
                        if start_failures >= MAX_START_FAILURES:
                            raise BatchError(f"the batch worker processes die while starting ({_death(w.proc)}); "
                                             "run `seamsim assemble` on one pattern to see why")
                    if w.job is not None:
                        finished(failed_record(w.job, _death(w.proc), "worker_died", time.time() - w.started,
                                               socket.gethostname()))
                    w.conn.close()
                    pool.remove(w)
                    if pending:
                        pool.append(_Worker(ctx, out))
    finally:
        _stop(pool)


def _stop(pool: list) -> None:
    """Ask idle workers to leave, stop busy ones (Ctrl-C), wait for all."""
    for w in pool:
        try:
            if w.job is None:
                w.conn.send(None)
            else:
                w.proc.terminate()
        except (OSError, ValueError):
            w.proc.terminate()
    deadline = time.monotonic() + 10
    for w in pool:
        w.proc.join(max(0.1, deadline - time.monotonic()))
        if w.proc.is_alive():
            w.proc.kill()
            w.proc.join(5)
        w.conn.close()
