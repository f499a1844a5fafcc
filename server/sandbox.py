"""Bounded work per request: a function run in a child process with a CPU-time, wall-time and
memory budget, killed when the budget is spent or the client has gone.

Validation of an upload (pattern checks, body-mesh loading) runs here. The limits in
engine/pattern.py already keep it near-linear and under a second (bench/worstcase.py); the
child process is what makes the bound hold for anything the limits missed: the kernel stops it
(RLIMIT_CPU, RLIMIT_AS) and the service kills it the moment the client disconnects, so no work
goes on for a request nobody waits for. Children come from a fork server that has imported the
validation modules once (a start costs a few milliseconds, not an interpreter start).
"""

from __future__ import annotations

import asyncio
import logging
import math
import multiprocessing as mp
import multiprocessing.spawn
import os
import resource
import signal
import threading
from typing import Any, Awaitable, Callable, Optional

log = logging.getLogger("seamsim.server")

PRELOAD = ["server.sandbox", "server.validation", "engine.garmentcode", "trimesh", "server._forkserver_warm",
           "server._forkserver_ready"]
_ctx_lock = threading.Lock()
_ctx = None


class BudgetExceeded(Exception):
    """The work ran out of CPU time, wall time or memory."""

    def __init__(self, what: str, limit: float):
        self.what, self.limit = what, limit
        unit = "MB" if what == "memory" else "s"
        super().__init__(f"over the {what} budget of {limit:g} {unit}")


class ClientGone(Exception):
    """The client disconnected: the work was stopped."""


class ChildFailed(Exception):
    """The function raised in the child (a bug): its type and message."""


def _preparation_data(name: str) -> dict:
    """multiprocessing's start data without the main module: a validation child needs only the
    modules its function lives in, and re-running the main script there (a test runner, a script
    without a __main__ guard) would be wrong."""
    d = _spawn_prep(name)
    if name.startswith("seamsim-"):
        d.pop("init_main_from_path", None)
        d.pop("init_main_from_name", None)
    return d


_spawn_prep = mp.spawn.get_preparation_data


def context():
    global _ctx
    with _ctx_lock:
        if _ctx is None:
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload(PRELOAD)
            if mp.spawn.get_preparation_data is _spawn_prep:
                mp.spawn.get_preparation_data = _preparation_data
            _ctx = ctx
        return _ctx


def _vm_bytes() -> int:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return 0


def _child(conn, fn: Callable, args: tuple, kwargs: dict, cpu_s: float, mem_mb: Optional[float]) -> None:
    import gc
    gc.disable()  # short-lived: a collection would copy pages shared with the fork server
    cpu = max(1, math.ceil(cpu_s))
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu + 1))  # SIGXCPU at the soft limit ends the process
    if mem_mb:
        vm = _vm_bytes()
        if vm:  # address space: what the fork server had mapped plus the budget
            lim = vm + int(mem_mb * 2**20)
            resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
    try:
        res = ("ok", fn(*args, **kwargs))
    except MemoryError:
        res = ("memory", None)
    except BaseException as e:  # noqa: BLE001 - reported to the parent
        res = ("error", f"{type(e).__name__}: {e}")
    try:
        conn.send(res)
    except MemoryError:
        conn.send(("memory", None))
    conn.close()
    os._exit(0)  # no interpreter teardown (unloading numba and friends takes ~0.4 s)


async def run_bounded(fn: Callable, *args: Any, cpu_s: float, wall_s: float, mem_mb: Optional[float] = None,
                      disconnected: Optional[Callable[[], Awaitable[bool]]] = None, **kwargs: Any) -> Any:
    """fn(*args, **kwargs) in a child process; its result, or BudgetExceeded / ClientGone / ChildFailed."""
    ctx = context()
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(send, fn, args, kwargs, cpu_s, mem_mb), daemon=True,
                       name="seamsim-validate")
    loop = asyncio.get_running_loop()
    await loop.run_in_executor(None, proc.start)
    send.close()
    deadline = loop.time() + wall_s
    ready = asyncio.Event()
    loop.add_reader(recv.fileno(), ready.set)  # readable: a result, or end of file when the child died
    try:
        while not ready.is_set():
            if loop.time() > deadline:
                raise BudgetExceeded("wall time", wall_s)
            if disconnected is not None and await disconnected():
                raise ClientGone()
            try:
                await asyncio.wait_for(ready.wait(), 0.05)
            except asyncio.TimeoutError:
                pass
        loop.remove_reader(recv.fileno())
        try:
            status, value = await loop.run_in_executor(None, recv.recv)
        except EOFError:  # killed without a word: the CPU or memory limit
            await loop.run_in_executor(None, proc.join, 5)
            if proc.exitcode == -signal.SIGXCPU:
                raise BudgetExceeded("CPU time", cpu_s) from None
            if proc.exitcode in (-signal.SIGKILL, -signal.SIGSEGV, -signal.SIGABRT) and mem_mb:
                raise BudgetExceeded("memory", mem_mb) from None
            raise ChildFailed(f"the validation process ended with code {proc.exitcode}") from None
        if status == "memory":
            raise BudgetExceeded("memory", mem_mb or 0)
        if status == "error":
            raise ChildFailed(value)
        return value
    finally:
        try:
            loop.remove_reader(recv.fileno())
        except (ValueError, OSError):
            pass
        if proc.is_alive():
            proc.kill()
        await loop.run_in_executor(None, proc.join, 5)
        recv.close()
        proc.close() if proc.exitcode is not None else None


def warm() -> None:
    """Start the fork server now (it imports the validation modules: ~1-2 s), not at the first upload."""
    try:
        ctx = context()
        p = ctx.Process(target=_noop, daemon=True, name="seamsim-warm")
        p.start()
        p.join(60)
    except Exception as e:  # pragma: no cover - reported, the first request starts it instead
        log.warning("validation fork server did not start: %s", e)


def _noop() -> None:
    return None
