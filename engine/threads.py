"""How many numba threads a run's steps use: measured, not guessed.

On a quiet 2-core host the grid pass runs about twice as fast on 2 threads; on a host whose other
core is busy (another job, another user) a parallel region waits for a thread that is not running,
and 2 threads measured 0.6-0.95x of one (passive OpenMP waits, engine.kernels; 0.004x with the
spinning default). Neither a particle count nor a core count tells which case a run is in, so the
Integrator times its own chunks: it starts on one thread, tries the other count on one chunk now
and then, and keeps whichever ran more steps per second in its latest chunk. Each kernel gives the
same bits on any thread count (engine.kernels.grid_forces_soa), so the choice changes the time of
a run, never its result.
"""

from __future__ import annotations

import time

import numba

PROBE_EVERY = 32  # chunks between two tries of the count not in use (a try costs at most one slow chunk)
SKIP_FIRST = 1  # chunks not timed at the start (numba cache load, first touch of the buffers)


class ThreadPicker:
    """Chooses 1 or `most` threads per chunk from measured seconds per step.

    fixed > 0: always that many threads (SimOptions.threads), nothing measured. Otherwise
    most = numba's configured thread count (NUMBA_NUM_THREADS) and the count is picked by
    measurement (module docstring). `use()` sets numba's thread count for the calling thread
    (numba.set_num_threads is per thread of the caller) and returns it; `done(steps)` records how
    long the chunk took since use().
    """

    def __init__(self, fixed: int = 0, most: int = 0):
        self.most = max(1, min(most or numba.config.NUMBA_NUM_THREADS, numba.config.NUMBA_NUM_THREADS))
        self.fixed = max(1, min(fixed, self.most)) if fixed else 0
        self.current = self.fixed or 1
        self.per_step: dict[int, float] = {}  # threads -> seconds per step in its latest timed chunk
        self.chunks = 0
        self.switches = 0
        self._trying = 0
        self._t0 = 0.0

    @property
    def adaptive(self) -> bool:
        return not self.fixed and self.most > 1

    def _next(self) -> int:
        if not self.adaptive:
            return self.current
        other = self.most if self.current == 1 else 1
        timed = self.chunks - SKIP_FIRST
        if timed >= 1 and (other not in self.per_step or timed % PROBE_EVERY == 0):
            return other
        return self.current

    def use(self) -> int:
        self._trying = self._next()
        numba.set_num_threads(self._trying)
        self._t0 = time.perf_counter()
        return self._trying

    def done(self, steps: int) -> None:
        dt = time.perf_counter() - self._t0
        self.chunks += 1
        if not self.adaptive or self.chunks <= SKIP_FIRST or steps <= 0:
            return
        self.per_step[self._trying] = dt / steps
        best = min(self.per_step, key=self.per_step.get)
        if best != self.current:
            self.switches += 1
            self.current = best

    def summary(self) -> dict:
        """For the run's metrics: the count in use at the end, how often it changed, the latest rates."""
        return {"threads": self.current, "threads_adaptive": self.adaptive, "thread_switches": self.switches,
                "us_per_step_by_threads": {str(k): round(v * 1e6, 2) for k, v in sorted(self.per_step.items())}}
