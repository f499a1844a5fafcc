"""Runs one job in the calling (worker) thread: engine.assemble -> result files -> metrics.

The numba kernels release the GIL (nogil=True), so the HTTP server and the live view keep
running in their own threads while this one simulates (see server/README.md for the figures).
"""

from __future__ import annotations

import json
import logging
import os
import time
import traceback
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from engine.assemble import AssembleOptions, assemble
from engine.pattern import PatternError
from engine.seams import SeamError
from engine.simulate import Cancelled, SimulationError

from .live import LiveJob
from .options import NONE, UPLOAD, JobOptions, bundled_bodies, engine_options
from .settings import Settings
from .store import JobRecord

log = logging.getLogger("seamsim.server")

RESULT_FORMATS = ("glb", "obj", "ply")
# tests only (tests/test_server_restart.py): "NAME:FILE": the job named NAME creates FILE, then waits,
# with one result file written and the others not; the test kills the service there. Unset, as it
# always is outside that test: no effect.
HOLD_ENV = "SEAMSIM_TEST_HOLD_IN_RESULT_WRITE"


@dataclass
class Outcome:
    state: str  # done, failed, cancelled, requeue
    error: Optional[str] = None
    metrics: Optional[dict] = None
    results: Optional[dict] = None


def job_dir(settings: Settings, job_id: str) -> Path:
    return settings.data_dir / "jobs" / job_id


def body_spec(rec: JobRecord, settings: Settings) -> str:
    opts = JobOptions(**rec.options)
    if opts.body == UPLOAD:
        return str(settings.data_dir / rec.body_mesh) if rec.body_mesh else "none"
    if opts.body == NONE:
        return "none"
    if opts.body == "default":
        return "default"
    return str(bundled_bodies()[opts.body])


def assemble_options(rec: JobRecord, settings: Settings) -> AssembleOptions:
    """The job's AssembleOptions: its options as the REST schema took them (server/options.py)."""
    return engine_options(rec.options, body=body_spec(rec, settings), max_particles=settings.max_particles,
                          sew_time_max=settings.sew_time_max, drape_time_max=settings.drape_time_max)


def wall_cap(rec: JobRecord, settings: Settings) -> float:
    opts = JobOptions(**rec.options)
    cap = settings.wall_cap_s
    if opts.wall_time_cap_s is not None:
        cap = min(cap, opts.wall_time_cap_s)
    return cap


def display_model(rec: JobRecord, settings: Settings):
    """The model of a job this process does not run (a finished job reopened): built again for display.

    A running job's viewer takes the run's own Model from LiveJob.on_prepared instead."""
    from engine.model import build_model
    from engine.pattern import load_pattern
    opt = assemble_options(rec, settings)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        geom = load_pattern(rec.pattern, max_particles=opt.max_particles,
                            cell_override_m=opt.cell_cm / 100 if opt.cell_cm else None, fabric_override=opt.fabric)
        return build_model(geom, join=opt.join)


def _write_atomic(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".part")
    write(tmp)
    os.replace(tmp, path)


def run_job(rec: JobRecord, live: LiveJob, settings: Settings) -> Outcome:
    """Assemble the job's pattern; never raises (every failure becomes an Outcome)."""
    d = job_dir(settings, rec.id)
    d.mkdir(parents=True, exist_ok=True)
    for stale in d.glob("result.*"):
        stale.unlink(missing_ok=True)
    (d / "metrics.json").unlink(missing_ok=True)
    try:
        opt = assemble_options(rec, settings)
        live.body_spec = opt.body
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            asm = assemble(rec.pattern, opt, progress=live.on_progress, should_stop=live.should_stop,
                           on_prepared=live.on_prepared, out_of_time=live.out_of_time)
    except Cancelled:
        reason = live.stop_reason or "cancel"
        if reason == "shutdown":
            return Outcome("requeue")
        _save_last_frame(live, d)
        if reason == "pause_timeout":
            return Outcome("cancelled", error=f"paused for more than {live.max_pause_s:g} s: cancelled at t = "
                                              f"{live.t:.3f} s simulated ({live.stage} stage)")
        return Outcome("cancelled", error=f"cancelled at t = {live.t:.3f} s simulated ({live.stage} stage)")
    except (PatternError, SeamError, ValueError) as e:
        return Outcome("failed", error=f"invalid input: {e}")
    except SimulationError as e:
        _save_last_frame(live, d)
        return Outcome("failed", error=f"simulation failed: {e}")
    except MemoryError:
        return Outcome("failed", error="out of memory (use a larger cell size)")
    except Exception as e:  # a bug: keep the service up, say what happened
        log.error("job %s crashed:\n%s", rec.id, traceback.format_exc())
        return Outcome("failed", error=f"internal error: {type(e).__name__}: {e}")
    try:
        results = {}
        for fmt in RESULT_FORMATS:
            path = d / f"result.{fmt}"
            # the exporter picks the format from the suffix: write to a temporary name with it
            tmp = d / f"result.part.{fmt}"
            asm.export(tmp)
            os.replace(tmp, path)
            results[fmt] = str(path.relative_to(settings.data_dir))
            _hold_for_test(rec.name)
        _write_atomic(d / "final_x.npy", lambda p: _save_npy(p, asm.result.x))
        # metrics.json last: it marks the folder complete (a rebuilt database trusts it, server/queue.py)
        metrics = clean_json(json.loads(json.dumps(asm.metrics, default=_jsonable)))
        _write_atomic(d / "metrics.json", lambda p: p.write_text(json.dumps(metrics, indent=2)))
        results["metrics"] = str((d / "metrics.json").relative_to(settings.data_dir))
    except Exception as e:
        log.error("job %s: export failed:\n%s", rec.id, traceback.format_exc())
        return Outcome("failed", error=f"export failed: {type(e).__name__}: {e}")
    live.finish("done", metrics=metrics, x=asm.result.x, xe=asm.result.xe)
    return Outcome("done", metrics=metrics, results=results)


def _save_npy(path: Path, a: np.ndarray) -> None:
    with path.open("wb") as fh:  # a file, not a name: np.save would append .npy to "x.npy.part"
        np.save(fh, a)


def _hold_for_test(name: str) -> None:
    """Where a crash would leave half the result files (see HOLD_ENV): the job's row still says
    running, so nothing is served, and the next start runs the job again from a clean folder."""
    who, _, flag = os.environ.get(HOLD_ENV, "").partition(":")
    if flag and who == name and not Path(flag).exists():
        Path(flag).write_text(str(os.getpid()))
        time.sleep(120)


def _save_last_frame(live: LiveJob, d: Path) -> None:
    fr = live.frame
    if fr is not None:
        try:
            np.save(d / "final_x.npy", fr.x)
        except OSError:
            pass


def _jsonable(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def clean_json(o):
    """NaN and infinities (not JSON) become None, recursively."""
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: clean_json(v) for k, v in o.items()}
    if isinstance(o, list):
        return [clean_json(v) for v in o]
    return o
