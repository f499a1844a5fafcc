"""The in-process channel between a running job's simulation thread and everything watching it.

The simulation thread calls `on_progress` (engine progress callback, ~30 Hz) and `should_stop`
(every chunk of steps). Both only touch plain attributes and events: the thread never waits for
a reader. `on_progress` copies the positions into a fresh array and swaps a reference (readers
take the latest frame and drop the ones they missed). The one place the simulation does wait is
a pause asked for by a person (the viewer's play/pause or POST /api/jobs/{id}/pause): while it
waits it gives its worker slot back (`release_slot`), and on resume it waits for a free slot
(`acquire_slot`) before it steps on; a pause longer than `max_pause_s` cancels the job.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Optional

import numpy as np


@dataclass(frozen=True)
class Frame:
    seq: int
    x: np.ndarray  # (N, 3) particle positions (a private copy)
    xe: Optional[np.ndarray]  # (k, 3) embedded points when known (final frame), else None
    t: float  # simulated time, s
    final: bool = False


class LiveJob:
    """Live state of one job run by this process (positions, numbers, pause and stop switches)."""

    def __init__(self, job_id: str, name: str, wall_cap_s: float, max_pause_s: Optional[float] = None):
        self.job_id = job_id
        self.max_pause_s = max_pause_s
        self.release_slot = None  # set by the queue: give the worker slot back / take one again
        self.acquire_slot = None
        self.waiting_for_slot = False
        self.name = name
        self.wall_cap_s = wall_cap_s
        self.model = None  # engine Model, once prepared
        self.body = None  # engine Body or None
        self.body_spec: Optional[str] = None
        self.state = "running"
        self.error: Optional[str] = None
        self.metrics: Optional[dict] = None
        self.stage = "prepare"
        self.t = 0.0
        self.steps = 0
        self.steps_per_s = 0.0
        self.seam_gap_mm: Optional[float] = None
        self.max_speed = 0.0
        self.progress = 0.0
        self.frame: Optional[Frame] = None
        self.t_claimed = time.perf_counter()
        self.t_sim0: Optional[float] = None  # first should_stop call: the simulation started
        self.paused_s = 0.0  # total time spent paused
        self._pause_t0: Optional[float] = None
        self._resume = threading.Event()
        self._resume.set()
        self._stop = threading.Event()
        self.stop_reason: Optional[str] = None  # "cancel", "shutdown", "pause_timeout"
        self.changed = threading.Event()  # set on every new frame / state change (viewers may wait on it)
        self.watched_until = 0.0  # a viewer with a browser connected keeps pushing this forward
        self._copied_at = -1e9

    def watch(self, seconds: float = 2.0) -> None:
        """A viewer wants every frame for the next `seconds`."""
        self.watched_until = time.perf_counter() + seconds

    # ---------------------------------------------------------------- called by the engine
    def on_prepared(self, model, body) -> None:
        self.model, self.body = model, body
        self.stage = "compile"
        self._poke()

    def on_progress(self, p) -> None:
        self.stage, self.t, self.steps = p.stage, float(p.t), int(p.steps)
        self.seam_gap_mm, self.max_speed = float(p.seam_gap_max_mm), float(p.max_speed)
        self.progress = max(0.0, min(1.0, float(p.fraction)))
        busy = self.running_wall_s()
        self.steps_per_s = self.steps / busy if busy > 0 else 0.0
        now = time.perf_counter()
        # positions are copied for a watching viewer, else once a second (the last state of a job that
        # fails or is cancelled is kept for its view)
        if now < self.watched_until or now - self._copied_at >= 1.0:
            self._copied_at = now
            seq = self.frame.seq + 1 if self.frame else 1
            self.frame = Frame(seq=seq, x=np.array(p.x, dtype=np.float64, copy=True), xe=None, t=self.t)
        self._poke()
        if not self._resume.is_set():
            self._wait_while_paused()

    def should_stop(self) -> bool:
        if self.t_sim0 is None:
            self.t_sim0 = time.perf_counter()
            self.stage = "sew"
        return self._stop.is_set()

    def out_of_time(self) -> str:
        """The job's wall-time cap, once passed (pauses excluded; "" before): the engine then ends
        the run with the result and metrics of where it stopped (converged false), a finished job."""
        over = bool(self.wall_cap_s) and self.t_sim0 is not None and self.elapsed_s() > self.wall_cap_s
        return f"wall-time cap of {self.wall_cap_s:g} s" if over else ""

    # ---------------------------------------------------------------- control
    def pause(self) -> None:
        if self._resume.is_set() and self.state == "running":
            self._pause_t0 = time.perf_counter()
            self._resume.clear()
            self._poke()

    def resume(self) -> None:
        if not self._resume.is_set():
            if self._pause_t0 is not None:
                self.paused_s += time.perf_counter() - self._pause_t0
                self._pause_t0 = None
            self._resume.set()
            self._poke()

    @property
    def paused(self) -> bool:
        return not self._resume.is_set()

    def request_stop(self, reason: str) -> None:
        if not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()
        self.resume()  # a paused simulation must wake up to stop

    def _wait_while_paused(self) -> None:
        if self.release_slot is not None:
            self.release_slot()
        while not self._resume.wait(0.25):
            if self._stop.is_set():
                break
            if self.max_pause_s and self._pause_t0 is not None and \
                    time.perf_counter() - self._pause_t0 > self.max_pause_s:
                self.request_stop("pause_timeout")
                break
        if self.acquire_slot is not None and not self._stop.is_set():
            self.waiting_for_slot = True
            self._poke()
            t0 = time.perf_counter()
            self.acquire_slot(self._stop)
            self.paused_s += time.perf_counter() - t0  # waiting for a worker is not running time either
            self.waiting_for_slot = False

    # ---------------------------------------------------------------- results
    def finish(self, state: str, *, error: Optional[str] = None, metrics: Optional[dict] = None,
               x: Optional[np.ndarray] = None, xe: Optional[np.ndarray] = None) -> None:
        if x is not None:
            seq = self.frame.seq + 1 if self.frame else 1
            self.frame = Frame(seq=seq, x=np.array(x, copy=True), xe=None if xe is None else np.array(xe, copy=True),
                               t=self.t, final=True)
        self.error, self.metrics = error, metrics
        if state == "done":
            self.progress = 1.0
            self.stage = "done"
        self.state = state
        self.resume()
        self._poke()

    # ---------------------------------------------------------------- numbers
    def elapsed_s(self) -> float:
        """Wall time since the job started, pauses excluded (what the wall-time cap counts)."""
        now = time.perf_counter()
        paused = self.paused_s + (now - self._pause_t0 if self._pause_t0 is not None else 0.0)
        return now - self.t_claimed - paused

    def running_wall_s(self) -> float:
        """Wall time the simulation itself has run, pauses excluded."""
        if self.t_sim0 is None:
            return 0.0
        now = time.perf_counter()
        paused = self.paused_s + (now - self._pause_t0 if self._pause_t0 is not None else 0.0)
        return max(0.0, now - self.t_sim0 - paused)

    def numbers(self) -> dict:
        return {"progress": self.progress, "stage": self.stage, "sim_time": self.t, "steps": self.steps,
                "steps_per_s": self.steps_per_s, "seam_gap_mm": self.seam_gap_mm, "paused": self.paused}

    def _poke(self) -> None:
        self.changed.set()
