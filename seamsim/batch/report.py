"""What a batch shows and leaves: the progress line and the summary table (CSV, and Parquet when
pyarrow is importable)."""

from __future__ import annotations

import csv
import io
import sys
import time
from pathlib import Path
from typing import Any, Optional

from .jobs import Job
from .worker import write_atomic

TIMING_KEYS = ("wall_s", "compile_s", "prepare_s")  # the metrics that differ between two runs of one job
SUMMARY_METRICS = ("converged", "stop_reason", "particles", "seams", "steps", "sim_time_s", "seam_gap_max_mm",
                   "seam_gap_mean_mm", "seam_length_error_max", "outline_deviation_max_mm",
                   "penetration_max_mm", "penetrating_particles", "strain_p50", "strain_p95", "strain_max",
                   "self_crossings", "backoffs")
SUMMARY_COLUMNS = ("id", "source", "row", "pattern", "body", "fabric", "cell_cm", "seed", "outcome", "reused",
                   "error", "wall_s", "host") + SUMMARY_METRICS + ("passes", "warnings", "glb", "record")


class BatchProgress:
    """One line on stderr: done / failed / running / waiting, the rate and an ETA (from the jobs
    finished in this run). On a terminal it is redrawn in place; in a log, a line every 10 s and at
    the end."""

    def __init__(self, total: int, earlier_done: int = 0, earlier_failed: int = 0, stream=None,
                 quiet: bool = False):
        self.total, self.earlier_done, self.earlier_failed = total, earlier_done, earlier_failed
        self.done = self.failed = self.running = self.starting = 0
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.monotonic()
        self.last = -1e9

    def line(self) -> str:
        now = self.done + self.failed
        left = self.total - self.earlier_done - self.earlier_failed - now
        waiting = max(0, left - self.running)
        el = time.monotonic() - self.t0
        rate, eta = (now / el * 3600, _duration(left * el / now)) if now else (0.0, "--")
        earlier = f" ({self.earlier_done} earlier)" if self.earlier_done else ""
        starting = f", {self.starting} workers starting" if self.starting else ""
        return (f"batch: {self.done + self.earlier_done}/{self.total} done{earlier}, "
                f"{self.failed + self.earlier_failed} failed, {self.running} running, {waiting} waiting{starting} | "
                f"{rate:,.0f} garments/h | {_duration(el)} elapsed, ETA {eta}")

    def update(self, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if self.tty:
            if force or now - self.last >= 0.5:
                self.stream.write("\r" + self.line() + "\x1b[K")
                self.stream.flush()
                self.last = now
        elif force or now - self.last >= 10:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self.last = now

    def close(self) -> None:
        self.update(force=True)
        if self.tty and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()


def _duration(s: float) -> str:
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def summary_row(job: Job, rec: Optional[dict[str, Any]], reused: bool) -> dict[str, Any]:
    """One row of the summary: the job's inputs, its outcome and error, wall time and accuracy metrics."""
    m = (rec or {}).get("metrics") or {}
    o = job.options
    outcome = "failed" if job.error else (rec["outcome"] if rec else "not run")
    row: dict[str, Any] = {
        "id": job.id, "source": job.source, "row": job.row, "pattern": str(job.pattern), "body": job.body,
        "fabric": o.get("fabric"), "cell_cm": o.get("cell_cm"), "seed": o.get("seed", 0), "outcome": outcome,
        "reused": reused, "error": job.error or (rec or {}).get("error"),
        "wall_s": (rec or {}).get("wall_s"), "host": (rec or {}).get("host")}
    for k in SUMMARY_METRICS:
        row[k] = m.get(k)
    row["passes"] = " ".join(m.get("passes") or []) if m else None
    row["warnings"] = len(m.get("warnings") or []) if m else None
    row["glb"] = f"{job.id}.glb" if outcome in ("done", "capped") else None
    row["record"] = f"{job.id}.json" if rec and not job.error else None
    return row


def write_summary(out: Path, rows: list[dict[str, Any]]) -> list[Path]:
    """summary.csv (always) and summary.parquet (when pyarrow is importable), written atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SUMMARY_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in SUMMARY_COLUMNS})
    write_atomic(out / "summary.csv", buf.getvalue().encode())
    written = [out / "summary.csv"]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    table = pa.Table.from_pylist([{k: r.get(k) for k in SUMMARY_COLUMNS} for r in rows])
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    write_atomic(out / "summary.parquet", sink.getvalue().to_pybytes())
    return written + [out / "summary.parquet"]
