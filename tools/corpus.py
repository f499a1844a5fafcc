"""Run a folder of GarmentCode specifications (or our patterns) through the engine; tabulate outcomes.

    python tools/corpus.py tests/data/garmentcode/sampled --build-only      # convert + build, cheap
    python tools/corpus.py tests/data/garmentcode/sampled --cap 150         # assemble each, 1 per core

--build-only converts every file and builds its Model (validation, grids, seams, ties): seconds in
all, one process. Otherwise each file is assembled on --body (default GarmentCode's mean body,
tests/data/bodies/garmentcode_mean_all.obj) in a process pool, one process per core with
NUMBA_NUM_THREADS=1, each run stopped at --cap seconds of wall time (with --cpu: of CPU time, which
a loaded machine does not shrink). Writes OUT/corpus.csv and
OUT/corpus.md: design, outcome, error, wall_s, converged, seam_gap_max_mm, seam_length_error_max,
penetrating_particles, self_crossings, backoffs. Outcomes: pass (converged, gap <= 1 mm, length
error <= 1 %, no penetration, self_crossings <= 5, no back-offs), finished (ran to the end, not a
pass), convert / pattern / build (refused at that stage), unstable, wall_cap (stopped by --cap: its row
holds the metrics of where it stopped), error (anything else).

Not part of the installed package: a tool for the developers (the bench's "real patterns" table).
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_BODY = ROOT / "tests" / "data" / "bodies" / "garmentcode_mean_all.obj"
COLUMNS = ["design", "outcome", "error", "wall_s", "converged", "seam_gap_max_mm", "seam_length_error_max",
           "penetrating_particles", "self_crossings", "backoffs", "steps", "cpu_s"]
PASS = dict(seam_gap_max_mm=1.0, seam_length_error_max=0.01, penetrating_particles=0, self_crossings=5, backoffs=0)


def design_name(path: Path) -> str:
    return path.stem.removesuffix("_specification")


def _stage_error(e: BaseException) -> tuple[str, str]:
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
        return ("wall_cap" if "wall-time cap" in msg else "unstable"), msg
    tb = traceback.extract_tb(e.__traceback__)[-1]
    return "error", f"{type(e).__name__}: {msg} ({Path(tb.filename).name}:{tb.lineno})"


def build_one(path: Path) -> dict:
    """Convert and build the Model only."""
    from engine.model import build_model
    from engine.pattern import load_pattern
    row = {"design": design_name(path)}
    t0 = time.perf_counter()
    try:
        build_model(load_pattern(path))
        row["outcome"], row["error"] = "built", ""
    except Exception as e:  # every failure is a row of the table, never a crash of the tool
        row["outcome"], row["error"] = _stage_error(e)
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


def assemble_one(args: tuple) -> dict:
    """One assembly in a worker process (NUMBA_NUM_THREADS=1 set by the parent): (path, body, cap,
    fit_body, cpu cap, coarse_to_fine); cpu_s is the process time of the assembly."""
    path, body, cap, fit, cpu = Path(args[0]), args[1], args[2], args[3], args[4]
    c2f = bool(args[5]) if len(args) > 5 else False
    from engine.assemble import AssembleOptions, assemble
    from engine.simulate import SimOptions
    row = {"design": design_name(path)}
    last = {}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        opt = AssembleOptions(body=body, fit_body=fit, coarse_to_fine=c2f,
                              sim=SimOptions(wall_cap_s=None if cpu else cap))
        m = assemble(path, opt, progress=lambda p: last.update(gap=p.seam_gap_max_mm), progress_every_s=1.0,
                     out_of_time=CpuCap(cap) if cpu else None).metrics
        row.update({k: m.get(k) for k in COLUMNS[4:]})
        ok = m["converged"] and all(m.get(k) is None or m[k] <= v for k, v in PASS.items())
        capped = " cap of " in str(m.get("stop_reason", ""))  # wall or CPU cap: the metrics of where it stopped
        row["outcome"] = "pass" if ok else "wall_cap" if capped else "finished"
        row["error"] = "" if ok else m.get("stop_reason", "")
    except Exception as e:
        row["outcome"], row["error"] = _stage_error(e)
        if "gap" in last:
            row["seam_gap_max_mm"] = round(last["gap"], 2)
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    row["cpu_s"] = round(time.process_time() - c0, 1)
    return row


def category(row: dict) -> str:
    """The error with its numbers and names taken out: rows with the same cause group together."""
    e = re.sub(r"'[^']*'", "'*'", row.get("error") or "")
    e = re.sub(r"-?\d+(\.\d+)?", "#", e)
    return f"{row['outcome']}: {e.split(' | ')[0][:140]}"


def write_tables(rows: list[dict], out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "corpus.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(c)) for c in COLUMNS) + " |")
    lines += ["", "| outcome / cause | designs | example |", "|---|---|---|"]
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(category(r), []).append(r)
    for cat, rs in sorted(groups.items(), key=lambda kv: -len(kv[1])):
        lines.append(f"| {cat.replace('|', '/')} | {len(rs)} | {rs[0]['design']}: {_cell(rs[0].get('error'))[:200]} |")
    (out / "corpus.md").write_text("\n".join(lines) + "\n")


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "/")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--build-only", action="store_true", help="convert and build the Model only (cheap)")
    ap.add_argument("--body", default=str(DEFAULT_BODY), help="body to assemble on (default: GarmentCode's mean body)")
    ap.add_argument("--fit-body", action="store_true", help="move the panels onto --body first (engine.garmentcode_fit)")
    ap.add_argument("--cap", type=float, default=150.0, help="wall-time cap per design, s")
    ap.add_argument("--cpu", action="store_true", help="--cap counts CPU seconds of the simulation, not wall "
                                                       "time (a shared, loaded machine)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--only", nargs="*", help="design names (or prefixes) to run, in this order")
    ap.add_argument("--coarse-to-fine", action="store_true", help="assemble with coarse_to_fine (engine/multilevel.py)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "corpus")
    a = ap.parse_args(argv)
    os.environ["NUMBA_NUM_THREADS"] = "1"
    sys.path.insert(0, str(ROOT))
    files = sorted(p for p in a.folder.glob("*.json"))
    if a.only:  # in the order given
        files = [p for o in a.only for p in files if design_name(p).startswith(o)]
    if not files:
        print(f"no *.json in {a.folder}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    if a.build_only:
        rows = []
        for p in files:
            rows.append(build_one(p))
            print(f"{rows[-1]['design']:36s} {rows[-1]['outcome']:8s} {rows[-1]['wall_s']:6.2f} s  "
                  f"{rows[-1]['error'][:150]}", flush=True)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        jobs = [(str(p), a.body, a.cap, a.fit_body, a.cpu, a.coarse_to_fine) for p in files]
        with ProcessPoolExecutor(max_workers=a.workers, mp_context=mp.get_context("spawn")) as ex:
            rows = []
            for r in ex.map(assemble_one, jobs):
                rows.append(r)
                write_tables(rows, a.out)  # so far: a long run can be read (or stopped) on the way
                print(f"{r['design']:36s} {r['outcome']:8s} {r['wall_s']:7.1f} s  gap {_cell(r.get('seam_gap_max_mm'))} "
                      f"mm  {r['error'][:120]}", flush=True)
    write_tables(rows, a.out)
    counts = Counter(r["outcome"] for r in rows)
    print(f"{len(rows)} designs in {time.perf_counter() - t0:.0f} s: "
          + ", ".join(f"{k} {v}" for k, v in counts.most_common()) + f"; tables in {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
