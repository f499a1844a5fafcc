"""Section 6: batch throughput, `seamsim batch` on the local pool and on Ray.

The same manifest (bundled garments x fabrics) runs twice through the real command line, as a user
runs it: `seamsim batch manifest.csv --out DIR` (one worker process per core) and the same with
`--ray local` (a private Ray cluster on this machine, one task per CPU, started by the command).
From each run's records (every job's start, end and wall time):
- garments per hour end to end (the command's wall time: start-up included) and steady (first job
  start to last job end);
- cost per garment: mean job wall time on one core (core-seconds);
- overhead per job: (cores x steady span - sum of job wall times) / jobs: what a job costs beyond
  its own simulation (dispatch, idle cores at the tail, result transfer), measured on a second
  manifest of the smallest jobs there are (so that dispatch, not simulation, is what is timed).
  Ray's overhead per job is its figure less the local pool's;
- whether both runs produced the same files (GLB hashes and job names).
A sizing table follows from the measured cost per garment: garments per node-hour for nodes of
16 to 96 cores, and what 100,000 garments need.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from .common import write_table
from .config import BenchConfig

NODE_CORES = (16, 32, 64, 96)
DATASET = 100_000


def _run(manifest: Path, out: Path, extra: list[str], log) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0")  # ray: loopback only
    cmd = [sys.executable, "-m", "seamsim", "batch", str(manifest), "--out", str(out), "--quiet", *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"{' '.join(cmd[2:])} exited {proc.returncode}: {proc.stderr.strip()[-400:]}")
    (out / "elapsed.json").write_text(json.dumps({"elapsed_s": elapsed, "command": cmd[2:]}))
    log(f"  {' '.join(extra) or 'local pool'}: {len(load(out)['records'])} jobs in {elapsed:.1f} s")
    return load(out)


def load(out: Path) -> dict:
    """A finished batch folder: its command's wall time and its job records."""
    rows = list(csv.DictReader(open(out / "summary.csv")))
    recs = [json.loads((out / r["record"]).read_text()) for r in rows if r["record"]]
    return {"elapsed_s": json.loads((out / "elapsed.json").read_text())["elapsed_s"], "rows": rows, "records": recs}


def _figures(name: str, res: dict, cores: int) -> dict:
    done = [r for r in res["records"] if r["outcome"] == "done"]
    busy = done + [r for r in res["records"] if r.get("failure") == "wall_cap"]  # they held a core too
    n = len(done)
    span = (max(r["finished_at"] for r in busy) - min(r["finished_at"] - r["wall_s"] for r in busy)) if busy else None
    return {"backend": name, "cores": cores, "jobs": len(res["records"]), "done": n,
            "elapsed_s": res["elapsed_s"], "steady_span_s": span,
            "garments_per_hour": n / res["elapsed_s"] * 3600 if n else None,
            "garments_per_hour_steady": n / span * 3600 if n and span else None,
            "cost_per_garment_core_s": sum(r["wall_s"] for r in done) / n if n else None,
            "overhead_per_job_s": (cores * span - sum(r["wall_s"] for r in busy)) / len(busy) if busy and span else None}


def _sizing(cost_s: float, overhead_s: float, label: str) -> list[dict]:
    per = cost_s + max(0.0, overhead_s)
    rows = []
    for cores in NODE_CORES:
        per_node_hour = cores * 3600 / per
        rows.append({"garment": label, "core_s_per_garment": per, "node_cores": cores,
                     "garments_per_node_hour": per_node_hour, "node_hours_for_100k": DATASET / per_node_hour,
                     "hours_for_100k_on_10_nodes": DATASET / per_node_hour / 10})
    return rows


def _manifest(path: Path, rows: list[list]) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["pattern", "fabric", "cell_cm", "body", "sew_time_max", "drape_time_max", "drape_time_min",
                    "wall_cap_s"])
        w.writerows(rows)
    return path


def _backends(manifest: Path, work: Path, cores: int, with_ray: bool, log) -> dict:
    runs = {"local pool": _run(manifest, work / "local", ["--workers", str(cores)], log)}
    if with_ray:
        runs["ray (local cluster)"] = _run(manifest, work / "ray", ["--ray", "local"], log)
    return runs


def run(cfg: BenchConfig, out: Path, log) -> dict:
    bc = cfg.batch
    work = out / "batch_work"
    if work.exists():
        import shutil
        shutil.rmtree(work)
    work.mkdir(parents=True)
    from engine.fabrics import presets
    from engine.simulate import WARM_PATTERN
    # every garment in every fabric of the range (bundled names)
    garments = _manifest(work / "garments.csv", [[name, fabric, bc.cell_cm or "", "", "", "", "", bc.wall_cap_s]
                                                 for name in bc.patterns for fabric in bc.fabrics])
    # dispatch cost: the smallest job there is (two 6 cm squares, free space, 1 ms simulated), once per fabric
    (work / "tiny.json").write_text(json.dumps(WARM_PATTERN))
    tiny = _manifest(work / "tiny.csv", [["tiny.json", f, "", "none", 0.001, 0.001, 0.0, 60.0]
                                         for f in list(presets())[:bc.dispatch_jobs]])
    cores = bc.workers or os.cpu_count() or 1
    with_ray = bc.ray
    if with_ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            log("  ray is not installed (pip install 'seamsim[cluster]'): no Ray run")
            with_ray = False
    log("  garments:")
    runs = _backends(garments, work / "garments", cores, with_ray, log)
    log("  dispatch (tiny jobs):")
    dispatch = _backends(tiny, work / "tiny", cores, with_ray, log)
    return analyse(out, runs, dispatch, cores, bc)


def analyse(out: Path, runs: dict, dispatch: dict, cores: int, bc) -> dict:
    """The tables and summary lines of finished runs ({backend: load(folder)})."""
    rows = [_figures(k, v, cores) for k, v in runs.items()]
    for r, (k, v) in zip(rows, dispatch.items()):
        d = _figures(k, v, cores)
        r["dispatch_jobs"], r["dispatch_overhead_per_job_s"] = d["done"], d["overhead_per_job_s"]
        r["load_average_1min"] = os.getloadavg()[0]
    same = compared = None
    if len(runs) == 2:
        a, b = ({r["id"]: r.get("glb_sha256") for r in v["records"] if r["outcome"] == "done"} for v in runs.values())
        both = sorted(set(a) & set(b))
        compared, same = len(both), all(a[k] == b[k] for k in both)
    per_pattern = {}
    for name in bc.patterns:  # one core-second figure per garment, from every finished job of both runs
        walls = [r["wall_s"] for v in runs.values() for r in v["records"]
                 if r["outcome"] == "done" and Path(r["pattern"]).stem == name]
        if walls:
            per_pattern[name] = sum(walls) / len(walls)
    base_over = rows[0]["dispatch_overhead_per_job_s"] or 0.0
    ray_row = rows[1] if len(rows) > 1 else None
    ray_over = (ray_row["dispatch_overhead_per_job_s"] - base_over) \
        if ray_row and ray_row["dispatch_overhead_per_job_s"] is not None else None
    for r in rows:
        r["ray_overhead_per_job_s"] = ray_over if r is ray_row else None
        r["identical_results"], r["compared_jobs"] = same, compared
    sizing = []
    per_job = max(r["dispatch_overhead_per_job_s"] or 0.0 for r in rows)  # the dearer backend's dispatch
    for name, cost in per_pattern.items():
        sizing += _sizing(cost, per_job, name)
    if bc.capped_s:
        sizing += _sizing(bc.capped_s, per_job, f"a job at a {bc.capped_s:g} s wall cap")
    files = write_table(out, "batch", rows) + write_table(out, "batch_sizing", sizing)
    summary = []
    for r in rows:
        summary.append(f"{r['backend']}: {r['done']}/{r['jobs']} garments, {r['garments_per_hour']:,.0f}/h end to end, "
                       f"{r['garments_per_hour_steady']:,.0f}/h steady on {cores} cores; cost {r['cost_per_garment_core_s']:.2f}"
                       f" core-s/garment; dispatch overhead {r['dispatch_overhead_per_job_s']:.2f} s/job (tiny jobs)")
    if ray_over is not None:
        summary.append(f"Ray overhead per job: {ray_over:+.2f} s over the local pool; results identical: {same} "
                       f"({compared} jobs finished by both)")
    for name, cost in per_pattern.items():
        s32 = next(x for x in sizing if x["garment"] == name and x["node_cores"] == 32)
        summary.append(f"{name}: {cost:.1f} core-s each -> {s32['garments_per_node_hour']:,.0f} per 32-core node-hour, "
                       f"100,000 in {s32['node_hours_for_100k']:,.0f} node-hours")
    return {"rows": rows, "sizing": sizing, "files": files, "summary": summary}
