"""Server settings: one dataclass, filled from `seamsim serve`'s flags (or by tests)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from engine.pattern import DEFAULT_MAX_PARTICLES


LOOPBACK = {"127.0.0.1", "localhost", "::1"}


def default_concurrency() -> int:
    """Jobs run at once: one per two cores (each job's kernels use the cores it is given), at least 1."""
    return max(1, (os.cpu_count() or 1) // 2)


@dataclass
class Settings:
    data_dir: Path = Path("seamsim-data")
    host: str = "127.0.0.1"
    port: int = 8000
    concurrency: int = field(default_factory=default_concurrency)
    max_queued: int = 32  # queued (not yet running) jobs; beyond this POST /api/jobs answers 429
    wall_cap_s: float = 3600.0  # wall-time cap of one job (seconds of simulation, pauses excluded)
    max_particles: int = DEFAULT_MAX_PARTICLES  # particle cap of one job
    sew_time_max: Optional[float] = None  # default caps on simulated time (None: the engine's)
    drape_time_max: Optional[float] = None
    max_pattern_bytes: int = 5 * 1024 * 1024
    max_mesh_bytes: int = 64 * 1024 * 1024
    viewer_hz: float = 30.0  # upper bound of the live view's frame rate
    viewer_cpu_budget: float = 0.04  # the live view's frame building may use this fraction of one core
    viewer_nice: int = 5  # the live view's threads run this much nicer than the simulation (Linux)
    viewer_idle_s: float = 120.0  # a viewer with no browser and no live job closes after this
    demo: Optional[str] = None  # bundled pattern queued at start-up (unless already in the data dir)
    start_worker: bool = True  # tests may build an app whose queue never runs jobs
    # who may talk to the service (server/guard.py)
    token: Optional[str] = field(default_factory=lambda: os.environ.get("SEAMSIM_TOKEN") or None)
    allowed_hosts: tuple[str, ...] = ()  # Host names accepted besides the bound address (a reverse proxy's)
    # budget of one upload's validation, in a child process (server/sandbox.py)
    validate_cpu_s: float = 20.0
    validate_wall_s: float = 30.0
    validate_mem_mb: float = 2048.0
    db_timeout_s: float = 5.0  # one SQLite call waits this long for a lock, then retries with backoff
    max_paused: int = 4  # paused jobs held in memory at once (each gives its worker slot back)
    # /healthz lists thread names and ids only when asked (bench/viewcost.py reads them): never by default
    health_threads: bool = field(default_factory=lambda: os.environ.get("SEAMSIM_HEALTH_THREADS") == "1")
    max_pause_s: float = 3600.0  # a job paused longer than this is cancelled (its memory is given back)

    def __post_init__(self) -> None:
        self.data_dir = Path(self.data_dir)
        if self.concurrency < 1:
            raise ValueError("concurrency must be >= 1")
        if self.max_queued < 1:
            raise ValueError("max_queued must be >= 1")
        if self.token is not None and len(self.token) < 16:
            raise ValueError("the token must be at least 16 characters (e.g. `python -c 'import secrets; "
                             "print(secrets.token_urlsafe())'`)")
        if self.host.strip("[]").lower() not in LOOPBACK and not self.token:
            raise ValueError(f"binding to {self.host} (not loopback) needs a token: pass --token or set "
                             "SEAMSIM_TOKEN; every API call and the live view then require it")
