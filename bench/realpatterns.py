"""Section "real": patterns drafted elsewhere, assembled as a user's file would be.

Every GarmentCode design of the sampled corpus (tests/data/garmentcode/sampled: 40 designs drawn by
GarmentCode's own sampler) and the authors' specifications beside it (tests/data/garmentcode), read
as they are and assembled on GarmentCode's mean body, judged by the pass rule of the real-patterns
issue (PASS: converged, seam gap <= 1 mm, seam length error <= 1 %, no penetrating particle, at most
5 self-crossings, no back-off; and not dragged more than 20 cm down the body from where it was placed
while sewing, PASS_TRAVEL_MM). Why a CPU-time cap and not a wall cap: on a shared machine the wall
time measures the load; the CPU cap makes the outcome depend on the engine only (the wall time is in
the table beside it). A capped run's row holds the metrics of where it stopped.

Outcomes: pass; finished (ran to its end, not a pass); capped (stopped by the cap); convert /
pattern / build (refused at that stage: the message says why); unstable; error (anything else).
Each design runs in its own process of a pool (one per core, NUMBA_NUM_THREADS=1). Beside each
column the previous run's (`prev_<column>`, read from real_patterns.json in the output folder
before it is overwritten). tools/corpus.py is the same run from the command line, for any folder.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import time
import traceback
from collections import Counter
from pathlib import Path
from typing import Callable, Optional

ROOT = Path(__file__).resolve().parent.parent
GARMENTCODE_BODY = ROOT / "tests" / "data" / "bodies" / "garmentcode_mean_all.obj"
COLUMNS = ["design", "outcome", "error", "wall_s", "converged", "seam_gap_max_mm", "seam_length_error_max",
           "penetrating_particles", "self_crossings", "backoffs"]
# its speed, and the parts of the seam lines' length errors that are the body's, the contact offset's,
# the sewing's and a short line's folds (engine.metrics: seam_length_body_stretch_max, _offset_max,
# _error_sewing_max, seam_length_fold_max)
LENGTH_PARTS = ["seam_length_body_stretch_max", "seam_length_offset_max", "seam_length_error_sewing_max",
                "seam_length_fold_max"]
# sew_travel_mm: how far the pieces placed on the body travelled while sewing (engine.hold.SewTravel; tens
# of cm: the garment was sewn away from where it is placed)
# seam_length_fit_min: the least length error the body forces on a closed seam ring or band (engine.seamrings)
EXTRA = ["cpu_s", "steps", "dt_us", "sim_time_s", "sew_end", "particles", "compile_s", "prepare_s", *LENGTH_PARTS,
         "seam_length_fit_min", "sew_travel_mm"]
PASS = dict(seam_gap_max_mm=1.0, seam_length_error_max=0.01, penetrating_particles=0, self_crossings=5, backoffs=0)
# ... and not dragged down the body: pieces placed on the body that travelled more than this down it while
# sewing (sew_travel_mm < -PASS_TRAVEL_MM; engine.hold.SEW_TRAVEL_WARN) ended elsewhere than designed
# (GarmentCode shorts sewn round the ankles, 61 cm down, measured session 11): not a pass whatever the
# other limits. Up is not counted: the seams lift a garment placed low onto the body's waist or shoulders,
# where it hangs (session 12: the pencil dress +34 cm, its waist seam from GarmentCode's y 0.81 m to
# 1.09-1.10 m, where the trunk's girth is least, 84.4 cm; its bodice top over the shoulders), and the drape's
# gravity undoes a lift that went too far
PASS_TRAVEL_MM = 200.0


def design_name(path: Path) -> str:
    return Path(path).stem.removesuffix("_specification")


def design_files(folders: tuple[str, ...], only: Optional[tuple[str, ...]] = None) -> list[Path]:
    """The *.json of each folder (relative to the checkout), sorted; with `only`, those whose design
    name starts with one of them, in that order."""
    files = [p for f in folders for p in sorted((ROOT / f).glob("*.json"))]
    if only:
        files = [p for o in only for p in files if design_name(p).startswith(o)]
    return files


def stage_error(e: BaseException) -> tuple[str, str]:
    """(outcome, one-line message) of an exception raised before or during the simulation."""
    from engine.garmentcode import GarmentCodeError
    from engine.pattern import PatternError
    from engine.seams import SeamError
    from engine.simulate import SimulationError
    msg = " | ".join(str(e).splitlines())[:500]
    if isinstance(e, GarmentCodeError) or (isinstance(e, PatternError) and
                                           all(p.where.startswith("GarmentCode") for p in e.problems)):
        return "convert", msg
    if isinstance(e, PatternError):
        return "pattern", msg
    if isinstance(e, SeamError):
        return "build", msg
    if isinstance(e, SimulationError):
        return ("capped" if " cap of " in msg else "unstable"), msg
    tb = traceback.extract_tb(e.__traceback__)[-1]
    return "error", f"{type(e).__name__}: {msg} ({Path(tb.filename).name}:{tb.lineno})"


def build_one(path: Path) -> dict:
    """Convert and build the Model only (seconds): what a file that validates must survive."""
    from engine.model import build_model
    from engine.pattern import load_pattern
    row = {"design": design_name(path)}
    t0 = time.perf_counter()
    try:
        build_model(load_pattern(path))
        row["outcome"], row["error"] = "built", ""
    except Exception as e:  # every failure is a row of the table, never a crash of the tool
        row["outcome"], row["error"] = stage_error(e)
    row["wall_s"] = round(time.perf_counter() - t0, 2)
    return row


class CpuCap:
    """The simulation's limit in CPU seconds of this process (from the first check on): on a shared,
    loaded machine a wall-time cap measures the load, a CPU-time cap the work (engine out_of_time)."""

    def __init__(self, cap: float):
        self.cap, self.t0 = cap, None

    def __call__(self) -> str:
        now = time.process_time()
        if self.t0 is None:
            self.t0 = now
        return f"CPU-time cap of {self.cap:g} s" if now - self.t0 > self.cap else ""


def judge(m: dict) -> tuple[str, str]:
    """(outcome, error) of a finished assembly's metrics under PASS."""
    misses = [f"{k} {m[k]:.4g} > {v:g}" for k, v in PASS.items() if m.get(k) is not None and m[k] > v]
    travel = m.get("sew_travel_mm")
    if travel is not None and travel < -PASS_TRAVEL_MM:
        misses.append(f"sewn {travel / 10:+.0f} cm from its placement")
    if m.get("converged") and not misses:
        return "pass", ""
    reason = str(m.get("stop_reason", ""))
    fit = [w for w in m.get("warnings") or [] if w.startswith("fit: ")]  # engine.seamrings
    too_small = (f"the pattern is too small for the body ({len(fit)} seam ring(s) or band(s) in the warnings, "
                 f"seam_length_fit_min {m.get('seam_length_fit_min') or 0:.4g})"
                 if fit and any(x.startswith(("seam_length_error_max", "seam_gap_max_mm")) for x in misses) else "")
    legs = [w for w in m.get("warnings") or [] if w.startswith("legs: ")]  # engine.legcleft
    between = (f"{len(legs)} seam(s) held open between the body's touching thighs (the pose: its legs must be apart)"
               if legs and any(x.startswith("seam_gap_max_mm") for x in misses) else "")
    named = "; ".join(t for t in (too_small, between) if t)
    if " cap of " in reason:  # wall or CPU cap: the metrics of where it stopped (a ring the body forces open says so)
        return "capped", reason + (f"; {named}" if named else "")
    misses += [t for t in (too_small, between) if t]
    return "finished", reason + ("; misses " + ", ".join(misses) if misses else "")


def run_options(cap: float, cpu: bool, sets: Optional[dict] = None):
    """A corpus run's SimOptions: the wall-time cap unless the cap counts CPU time (CpuCap), then the
    overrides (tools/corpus.py --set), checked as SimOptions checks them."""
    from engine.simulate import SimOptions
    return SimOptions(**{"wall_cap_s": None if cpu else cap, **(sets or {})})


def assemble_one(args: tuple) -> dict:
    """One assembly (path, body, cap s, fit_body, cap counts CPU time[, coarse_to_fine[, SimOptions
    and Assembly overrides: a dict, tools/corpus.py --set]]) in a worker process."""
    path, body, cap, fit, cpu = Path(args[0]), args[1], args[2], args[3], args[4]
    c2f = bool(args[5]) if len(args) > 5 else False
    sets = dict(args[6]) if len(args) > 6 else {}
    from engine.assemble import AssembleOptions, assemble
    from engine.options import SPECS, Assembly
    asm = {k: sets.pop(k) for k in list(sets) if SPECS[k][0] is Assembly}  # --set of an assembly option
    row = {"design": design_name(path)}
    last: dict = {}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        opt = AssembleOptions(**{"body": body, "fit_body": fit, "coarse_to_fine": c2f, **asm},
                              sim=run_options(cap, cpu, sets))
        m = assemble(path, opt, progress=lambda p: last.update(gap=p.seam_gap_max_mm), progress_every_s=1.0,
                     out_of_time=CpuCap(cap) if cpu else None).metrics
        row.update({k: m.get(k) for k in COLUMNS[4:] + ["steps", "sim_time_s", "sew_end", "particles", "compile_s",
                                                         "prepare_s", *LENGTH_PARTS, "seam_length_fit_min", "sew_travel_mm"]})
        row["dt_us"] = m["dt"] * 1e6 if m.get("dt") else None
        row["outcome"], row["error"] = judge(m)
    except Exception as e:
        row["outcome"], row["error"] = stage_error(e)
        if "gap" in last:
            row["seam_gap_max_mm"] = round(last["gap"], 2)
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    row["cpu_s"] = round(time.process_time() - c0, 1)
    return row


def _one_thread() -> None:
    """Pool initializer: one numba thread per worker (set before the worker imports numba)."""
    os.environ["NUMBA_NUM_THREADS"] = "1"


def run_designs(jobs: list[tuple], workers: int, on_row: Callable[[dict], None] = lambda r: None) -> list[dict]:
    """assemble_one over jobs in a spawned process pool (NUMBA_NUM_THREADS=1 in each worker), in order."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor
    rows = []
    # the workers' thread count is set in each worker, before it imports numba; never in this
    # process's environment: numba reloads its config at every compile and refuses a thread count
    # that differs from the threads it has launched (a test process running other tests after this)
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=mp.get_context("spawn"),
                             initializer=_one_thread) as ex:
        for r in ex.map(assemble_one, jobs):
            rows.append(r)
            on_row(r)
    return rows


def category(row: dict) -> str:
    """The error with its numbers and names taken out: rows with the same cause group together."""
    e = re.sub(r"'[^']*'", "'*'", row.get("error") or "")
    e = re.sub(r"-?\d+(\.\d+)?", "#", e)
    return f"{row['outcome']}: {e.split(' | ')[0][:140]}"


def cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "/")


def markdown(rows: list[dict], columns: list[str]) -> str:
    """The rows as a table, then the outcomes grouped by cause (category) with an example each."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r.get(c)) for c in columns) + " |" for r in rows]
    lines += ["", "| outcome / cause | designs | example |", "|---|---|---|"]
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(category(r), []).append(r)
    for cat, rs in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        lines.append(f"| {cat.replace('|', '/')} | {len(rs)} | {rs[0]['design']}: {cell(rs[0].get('error'))[:200]} |")
    return "\n".join(lines) + "\n"


def _previous(out: Path) -> dict[str, dict]:
    try:
        return {r["design"]: r for r in json.loads((out / "real_patterns.json").read_text())}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def summary_lines(rows: list[dict], prev: dict[str, dict], cap: str) -> list[str]:
    counts = Counter(r["outcome"] for r in rows)
    lines = [f"{len(rows)} designs, {cap}: " + ", ".join(f"{k} {v}" for k, v in counts.most_common())]
    if prev:
        pc = Counter(p.get("outcome") for p in prev.values())
        lines.append("previous run: " + ", ".join(f"{k} {v}" for k, v in pc.most_common()))
    passed = [r for r in rows if r["outcome"] == "pass"]
    if passed:
        w = [r["wall_s"] for r in passed]
        lines.append(f"pass: {', '.join(r['design'] for r in passed)}; wall median {statistics.median(w):.1f} s, "
                     f"max {max(w):.1f} s")
    ran = [r for r in rows if r.get("cpu_s") is not None and r["outcome"] not in ("convert", "pattern", "build")]
    if ran:
        c = [r["cpu_s"] for r in ran]
        lines.append(f"every assembled design: CPU median {statistics.median(c):.1f} s, max {max(c):.1f} s")
    changed = [f"{r['design']} {prev[r['design']].get('outcome')} -> {r['outcome']}" for r in rows
               if r["design"] in prev and prev[r["design"]].get("outcome") != r["outcome"]]
    if changed:
        lines.append("changed: " + "; ".join(changed))
    return lines


def run(cfg, out: Path, log=print) -> dict:
    """The section: every design of cfg.real.folders, a row each, tables real_patterns.{csv,json,md}."""
    from .common import write_table
    rc = cfg.real
    files = design_files(rc.folders, rc.only)
    prev = _previous(out)
    body = str(ROOT / rc.body) if rc.body and not Path(rc.body).is_absolute() and (ROOT / rc.body).exists() else rc.body
    if rc.build_only:
        rows = [build_one(p) for p in files]
    else:
        jobs = [(str(p), body, rc.cap_s, rc.fit_body, True) for p in files]
        rows = run_designs(jobs, rc.workers or os.cpu_count() or 1,
                           lambda r: log(f"  {r['design']:34s} {r['outcome']:8s} {r['wall_s']:6.1f} s wall  "
                                         f"gap {cell(r.get('seam_gap_max_mm'))} mm  {str(r.get('error'))[:90]}"))
    for r in rows:
        before = prev.get(r["design"], {})
        r.update({f"prev_{k}": before.get(k) for k in ("outcome", "wall_s", "cpu_s", "steps", "dt_us", "sim_time_s",
                                                        "seam_gap_max_mm", "seam_length_error_max", "self_crossings")})
    files_out = write_table(out, "real_patterns", rows)
    md = out / "real_patterns.md"
    cap = "converted and built only" if rc.build_only else f"{rc.cap_s:g} s CPU cap each"
    md.write_text(f"# Real patterns on {Path(body).name if body else 'no body'} ({cap})\n\n"
                  + markdown(rows, COLUMNS + EXTRA + ["prev_outcome"]))
    return {"rows": rows, "files": files_out + [md], "summary": summary_lines(rows, prev, cap)}
