"""Section "garments": every bundled garment assembled as a user's job is, with its speed and accuracy.

Each garment runs through engine.assemble with the default options (so prepare_s and compile_s are
the job's own), one after another on one core. Columns: wall_s (the simulation loop), cpu_s
(process time of the whole job: on a shared machine wall time is noisy, CPU time much less),
steps, h (dt_us), simulated time, sew time and how sewing ended, compile_s, prepare_s, converged,
stop_reason, seam_gap_max_mm, seam_length_error_max, outline_deviation_max_mm. Beside each: the
same column of the previous run found in the output folder (`prev_<column>`), read before it is
overwritten: committing bench/results/garments.json keeps the comparison for the next run.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from .common import guarded, write_table
from .config import BenchConfig

COLUMNS = ("wall_s", "cpu_s", "steps", "dt_us", "sim_time_s", "sew_time_s", "sew_end", "compile_s", "prepare_s",
           "converged", "stop_reason", "seam_gap_max_mm", "seam_length_error_max", "outline_deviation_max_mm",
           "backoffs", "particles")


def _previous(out: Path) -> dict[str, dict]:
    """garment -> row of the run already in `out` (none: {})."""
    p = out / "garments.json"
    try:
        return {r["garment"]: r for r in json.loads(p.read_text()) if r.get("status") == "ok"}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _case(name: str, cfg: BenchConfig) -> dict:
    from engine.assemble import AssembleOptions, assemble
    from engine.catalogue import resolve_pattern_path
    from engine.options import SimOptions
    c0 = time.process_time()
    res = assemble(resolve_pattern_path(name), AssembleOptions(body=cfg.body,
                                                               sim=SimOptions(wall_cap_s=cfg.case_wall_cap_s)))
    m = dict(res.metrics)
    m["cpu_s"] = time.process_time() - c0
    m["dt_us"] = m["dt"] * 1e6
    return {k: m.get(k) for k in COLUMNS}


def run(cfg: BenchConfig, out: Path, log=print) -> dict:
    from engine.catalogue import bundled_patterns
    prev = _previous(out)
    rows = []
    for name in sorted(bundled_patterns()):
        row = guarded(lambda: _case(name, cfg), garment=name)
        before = prev.get(name, {})
        row.update({f"prev_{k}": before.get(k) for k in COLUMNS})
        rows.append(row)
        if row["status"] == "ok":
            log(f"  {name:9s} {row['wall_s']:6.1f} s wall, {row['cpu_s']:6.1f} s cpu, {row['steps']:7,d} steps, "
                f"h {row['dt_us']:5.0f} us, {row['sim_time_s']:.2f} s simulated, gap {row['seam_gap_max_mm']:.3f} mm, "
                f"{row['stop_reason']}" + (f" (before: {before['steps']:,d} steps, {before['cpu_s']:.1f} s cpu)"
                                           if before else ""))
        else:
            log(f"  {name:9s} {row['error_type']}: {row['error'][:120]}")
    files = write_table(out, "garments", rows)
    ok = [r for r in rows if r["status"] == "ok"]
    summary = [f"{r['garment']}: {r['wall_s']:.1f} s wall / {r['cpu_s']:.1f} s cpu, {r['steps']:,d} steps at "
               f"h {r['dt_us']:.0f} us, {r['sim_time_s']:.2f} s simulated, compile {r['compile_s']:.1f} s, "
               f"prepare {r['prepare_s']:.2f} s, {'converged' if r['converged'] else r['stop_reason']}"
               + (f"; before {r['prev_steps']:,d} steps, {r['prev_cpu_s']:.1f} s cpu" if r.get("prev_steps") else "")
               for r in ok]
    summary += [f"{r['garment']}: {r['error_type']}" for r in rows if r["status"] != "ok"]
    return {"rows": rows, "files": files, "summary": summary}
