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
pass), convert / pattern / build (refused at that stage), unstable, capped (stopped by --cap: its row
holds the metrics of where it stopped), error (anything else).

--set KEY=VALUE (repeatable) changes a simulation option (a SimOptions field, read with its type and
checked against its bounds; bools true/false, Optionals none), or an assembly one (an Assembly field:
retie_corners=true), for every design, to run an option variant over the corpus:
    python tools/corpus.py tests/data/garmentcode/sampled --cpu --cap 60 --workers 1 --only s002 s033 \
        --set seam_line_push=0.25 --set seam_line_push_slack=0.005 --out /tmp/push

Not part of the installed package: a tool for the developers. The functions are bench/realpatterns.py's
(`seamsim bench --sections real` runs the same over the corpus with a CPU cap and keeps the previous run).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.realpatterns import (COLUMNS, EXTRA, GARMENTCODE_BODY as DEFAULT_BODY, PASS, CpuCap,  # noqa: E402,F401
                                assemble_one, build_one, category, cell as _cell, design_name, markdown, run_designs)
from engine.options import parse_setting  # noqa: E402


def write_tables(rows: list[dict], out: Path) -> None:
    """OUT/corpus.csv (COLUMNS + EXTRA) and OUT/corpus.md (the table, then outcomes grouped by cause)."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "corpus.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS + EXTRA, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    (out / "corpus.md").write_text(markdown(rows, COLUMNS + EXTRA))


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
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a simulation option (SimOptions field) or an assembly one (e.g. retie_corners=true) "
                         "for every design, e.g. seam_line_push=0.25 (repeatable)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "corpus")
    a = ap.parse_args(argv)
    try:
        sets = dict(parse_setting(t, sim_only=False) for t in a.set)
    except ValueError as e:
        ap.error(str(e))
    os.environ["NUMBA_NUM_THREADS"] = "1"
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
        jobs = [(str(p), a.body, a.cap, a.fit_body, a.cpu, a.coarse_to_fine, sets) for p in files]
        rows: list[dict] = []

        def on_row(r: dict) -> None:
            rows.append(r)
            write_tables(rows, a.out)  # so far: a long run can be read (or stopped) on the way
            print(f"{r['design']:36s} {r['outcome']:8s} {r['wall_s']:7.1f} s  gap {_cell(r.get('seam_gap_max_mm'))} "
                  f"mm  {r['error'][:120]}", flush=True)
        run_designs(jobs, a.workers, on_row)
    write_tables(rows, a.out)
    counts = Counter(r["outcome"] for r in rows)
    print(f"{len(rows)} designs in {time.perf_counter() - t0:.0f} s: "
          + ", ".join(f"{k} {v}" for k, v in counts.most_common()) + f"; tables in {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
