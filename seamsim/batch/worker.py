"""One job in a worker process (local pool or Ray task) and its result files.

execute() never raises: a failure is the job's record, with its error and kind. Outcomes: done,
capped (stopped by the wall-time cap: the files show where it stopped; it runs again when the cap
is raised), failed. The files are
`<id>.glb` and `<id>.json` in the output folder, each written under a unique temporary name,
flushed and renamed, the record last (its presence says the job finished), so a killed or
retried worker leaves no half-written result and two writers of one job write the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import tempfile
import time
import traceback
import uuid
import warnings
from pathlib import Path
from typing import Any, Optional

from .jobs import RECORD_FORMAT, Job, engine_build

_WARM: dict[str, Optional[float]] = {"s": None}


def warm_worker() -> float:
    """Once per worker process: load the numba kernels (engine warm_up, from numba's cache) and run
    one tiny job to the end, export included, so the imports (trimesh, scipy) and first calls are
    paid here and not by the first real job's wall time. Returns the seconds it took."""
    if _WARM["s"] is not None:
        return 0.0
    t0 = time.perf_counter()
    from engine.assemble import assemble
    from engine.options import options_from_flat
    from engine.simulate import WARM_PATTERN, warm_up
    warm_up()
    with warnings.catch_warnings(), tempfile.TemporaryDirectory(prefix="seamsim-warm-") as d:
        warnings.simplefilter("ignore")
        asm = assemble(WARM_PATTERN, options_from_flat({"body": "none", "sew_time_max": 1e-3, "drape_time_max": 1e-3,
                                                        "drape_time_min": 0.0, "chunk": 2}))
        asm.export(Path(d) / "warm.glb")
    _WARM["s"] = time.perf_counter() - t0
    return _WARM["s"]


def clean(o: Any) -> Any:
    """JSON-safe: numpy scalars and arrays as Python values, NaN and infinities as None."""
    import numpy as np
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        o = o.item()
    elif isinstance(o, np.ndarray):
        o = o.tolist()
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [clean(v) for v in o]
    if isinstance(o, Path):
        return str(o)
    return o


class _Refused(Exception):
    pass


def execute(spec: dict[str, Any], out: Optional[Path], pattern_path: Optional[Path] = None,
            body_path: Optional[str] = None) -> dict[str, Any]:
    """Assemble one job; never raises. With `out`, the worker writes the result files itself and
    returns the record; without, the record carries the GLB bytes (`glb`) for the driver to write.
    pattern_path / body_path: where this worker has the job's files, when not at the driver's paths
    (a Ray node without the driver's disk); the record keeps the driver's."""
    t0 = time.perf_counter()
    rec: dict[str, Any] = {"format": RECORD_FORMAT, "id": spec["id"], "source": spec["source"],
                           "pattern": spec["pattern"], "options": spec["options"], "engine": spec["engine"],
                           "outcome": "failed", "error": None, "failure": None, "metrics": None,
                           "host": socket.gethostname(), "pid": os.getpid()}
    glb = None
    try:
        if spec["engine"] != engine_build():
            raise _Refused(f"this worker runs seamsim {engine_build()}, the batch was named for {spec['engine']}: "
                           "install the same seamsim on every node")
        options = dict(spec["options"], **({"body": body_path} if body_path else {}))
        glb, metrics = _assemble(spec["id"], pattern_path or Path(spec["pattern"]), options)
        rec.update(outcome="done", metrics=metrics)
        stop = str(metrics.get("stop_reason") or "")
        if stop.startswith("wall-time cap"):  # a result of where it stopped: kept, but not a finished garment
            rec.update(outcome="capped", error=f"stopped by the {stop}", failure="wall_cap")
    except Exception as e:  # every failure is the job's record, never the worker's end
        rec["error"], rec["failure"] = _failure(e)
    rec["wall_s"] = time.perf_counter() - t0
    rec["finished_at"] = time.time()
    rec["numba_threads"] = _numba_threads()
    if out is not None:
        write_result(out, rec, glb)
        return rec
    rec["glb"] = glb
    return rec


def _numba_threads() -> Optional[int]:
    import sys
    numba = sys.modules.get("numba")
    return numba.config.NUMBA_NUM_THREADS if numba is not None else None


def _assemble(jid: str, pattern: Path, options: dict[str, Any]) -> tuple[bytes, dict[str, Any]]:
    from engine.assemble import assemble
    from engine.options import options_from_flat
    opt = options_from_flat(options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the metrics carry the engine's warnings
        asm = assemble(pattern, opt)
        with tempfile.TemporaryDirectory(prefix="seamsim-batch-") as d:
            glb = asm.export(Path(d) / f"{jid}.glb").read_bytes()
    return glb, clean(asm.metrics)


def _failure(e: Exception) -> tuple[str, str]:
    """(error text, kind) of a failed job: kind is refused, invalid, wall_cap, simulation, memory, internal."""
    from engine.pattern import PatternError
    from engine.seams import SeamError
    from engine.simulate import Cancelled, SimulationError
    if isinstance(e, _Refused):
        return str(e), "refused"
    if isinstance(e, (PatternError, SeamError, ValueError)):
        return f"invalid input: {e}", "invalid"
    if isinstance(e, SimulationError):
        return f"simulation failed: {e}", "wall_cap" if "wall-time cap" in str(e) else "simulation"
    if isinstance(e, Cancelled):
        return f"cancelled: {e}", "cancelled"
    if isinstance(e, MemoryError):
        return "out of memory (use a larger cell size)", "memory"
    tb = traceback.format_exception(type(e), e, e.__traceback__)
    return f"internal error: {type(e).__name__}: {e} ({tb[-2].strip() if len(tb) > 1 else ''})", "internal"


def failed_record(job: Job, error: str, failure: str, wall_s: Optional[float] = None,
                  host: Optional[str] = None) -> dict[str, Any]:
    """The record of a job that ended without its worker's record (the worker or the task died)."""
    return {"format": RECORD_FORMAT, "id": job.id, "source": job.source, "pattern": str(job.pattern),
            "options": dict(job.options), "engine": engine_build(), "outcome": "failed", "error": error,
            "failure": failure, "metrics": None, "host": host, "wall_s": wall_s, "finished_at": time.time()}


def write_atomic(path: Path, data: bytes) -> None:
    """Write under a unique temporary name in the same folder, flush to disk, rename over `path`."""
    tmp = path.with_name(f".{path.name}.{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}.part")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_result(out: Path, rec: dict[str, Any], glb: Optional[bytes]) -> None:
    """The GLB first, then the record (its presence says the job is finished)."""
    rec = {k: v for k, v in rec.items() if k != "glb"}
    if glb is not None:
        write_atomic(out / f"{rec['id']}.glb", glb)
        rec["glb_sha256"] = hashlib.sha256(glb).hexdigest()
    write_atomic(out / f"{rec['id']}.json", json.dumps(clean(rec), indent=1).encode())


def read_record(out: Path, jid: str) -> Optional[dict[str, Any]]:
    """The finished record of a job (None: not run, or its files are incomplete)."""
    try:
        rec = json.loads((out / f"{jid}.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("id") != jid or rec.get("outcome") not in ("done", "capped", "failed"):
        return None
    if rec["outcome"] != "failed" and not (out / f"{jid}.glb").is_file():
        return None
    return rec
