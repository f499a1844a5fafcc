"""Server settings: one dataclass, filled from `seamsim serve`'s flags (or by tests)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from engine.pattern import DEFAULT_MAX_PARTICLES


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

    def __post_init__(self) -> None:
        self.data_dir = Path(self.data_dir)
        if self.concurrency < 1:
            raise ValueError("concurrency must be >= 1")
        if self.max_queued < 1:
            raise ValueError("max_queued must be >= 1")
