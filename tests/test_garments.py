"""Every bundled garment assembles on the default mannequin: converged, seams closed to length,
nothing inside the body. So do GarmentCode garments drafted elsewhere, read as they are and fitted
to the mannequin (`fit_body`): a hoody (sleeves, hood) passes every check, self-crossings within
issue 10's bound of 5; a pencil dress's darts all sew (every seam welded after a short drape, nothing
in the body; its full drape is the bench's "real patterns" section's business: it does not settle
within this test's budget). The hoody reached the drape cap with 66 self-crossings from session 6's
merge until the self-contact exclusions across seams reached 2 sqrt 2 cells (engine.selfcontact).

All of them run in `make test`. One assembly mostly runs on one core (the engine's thread picker
keeps one thread where two measure no faster), so the module assembles the garments in a pool of worker processes, one per core,
longest first: on 2 cores the bundled five take about a minute (one core, numba cache warm, CPU s
measured 2026-12-17 after the friction and step-bound fixes: trousers ~45, dress ~26, skirt ~15,
T-shirt ~6, tube ~3; skirt 95 and trousers 64 before). Processes, not threads:
numba's default (workqueue) threading layer must not be entered from two threads at once. Each
assembly is deterministic, so where it runs does not change what it returns.
"""

from __future__ import annotations

import multiprocessing
import os
import tempfile
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PATTERNS = {p.stem: p for p in sorted((ROOT / "patterns").glob("*.json"))}
GC = ROOT / "tests" / "data" / "garmentcode"
# GarmentCode specifications on the mannequin: name -> (file, AssembleOptions fields, SimOptions fields)
GARMENTCODE = {"gc_hoody_mean": (GC / "gc_hoody_mean.json", {"fit_body": True}, {}),
               "gc_dress_pencil": (GC / "gc_dress_pencil.json", {"fit_body": True, "cell_cm": 1.5},
                                   {"drape_time_max": 0.3})}
# one-core seconds, measured; only used to start the longest first
COST = {"trousers": 45, "skirt": 15, "dress": 26, "tshirt": 6, "tube": 3, "gc_hoody_mean": 25, "gc_dress_pencil": 21}
# cloth edges through cloth in the welded mesh: 0 on every bundled garment (issue 10's target)
# since the self-contact exclusions follow the fabric (2026-12-17; skirt 54 and trousers 15-26 before)
CROSSINGS_MAX: dict[str, int] = {}


def assemble_and_measure(path: str, assemble_fields: dict | None = None, sim_fields: dict | None = None) -> dict:
    """Worker: assemble one pattern on the default body; what the checks need, as plain data."""
    import numpy as np

    from engine.assemble import AssembleOptions, assemble
    from engine.options import SimOptions

    res = assemble(Path(path), AssembleOptions(body="default", sim=SimOptions(**(sim_fields or {})),
                                               **(assemble_fields or {})))
    with tempfile.TemporaryDirectory() as d:
        glb = res.export(Path(d) / "garment.glb").stat().st_size
    return {"metrics": res.metrics, "finite": bool(np.isfinite(res.result.x).all()), "glb_bytes": glb}


@pytest.fixture(scope="module")
def assembled() -> dict[str, Future]:
    workers = max(1, min(len(PATTERNS), len(os.sched_getaffinity(0))))
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    jobs = {n: (str(p),) for n, p in PATTERNS.items()}
    jobs.update({n: (str(p), a, s) for n, (p, a, s) in GARMENTCODE.items()})
    order = sorted(jobs, key=lambda n: -COST.get(n, 1000))
    futures = {n: pool.submit(assemble_and_measure, *jobs[n]) for n in order}
    yield futures
    pool.shutdown(wait=True, cancel_futures=True)


@pytest.mark.parametrize("name", sorted(PATTERNS))
def test_bundled_garment_assembles(name, assembled):
    out = assembled[name].result()
    m = out["metrics"]
    assert m["converged"], m["stop_reason"]
    assert m["seam_gap_max_mm"] <= 1.0
    assert m["seam_length_error_max"] <= 0.01
    assert m["penetrating_particles"] == 0
    assert m["backoffs"] == 0
    assert m["self_crossings"] <= CROSSINGS_MAX.get(name, 0)
    assert m["welded_seams"] == m["seams"]  # every seam closed: one garment mesh
    assert out["finite"]
    assert out["glb_bytes"] > 1000


def test_garmentcode_hoody_on_the_mannequin(assembled):
    """Sleeves and a hood drafted by GarmentCode, moved onto our mannequin: every check of a pass."""
    out = assembled["gc_hoody_mean"].result()
    m = out["metrics"]
    assert m["converged"], m["stop_reason"]
    assert m["sew_end"] == "all welded" and m["welded_seams"] == m["seams"] >= 10
    assert m["seam_gap_max_mm"] <= 1.0 and m["seam_length_error_max"] <= 0.01
    assert m["penetrating_particles"] == 0 and m["backoffs"] == 0 and out["finite"]
    assert m["self_crossings"] <= 5  # issue 10's bound (3 measured, at the hood's centre seam)


def test_garmentcode_darts_sew(assembled):
    """GarmentCode's pencil dress: its darts (stitches within one panel) and every other seam weld
    by the end of a 0.3 s drape at 1.5 cm cells; nothing ends inside the body."""
    out = assembled["gc_dress_pencil"].result()
    m = out["metrics"]
    assert m["welded_seams"] == m["seams"] >= 20
    assert m["seam_gap_max_mm"] <= 2.5  # welded, after a 0.3 s drape that has not settled
    assert m["penetrating_particles"] == 0 and m["backoffs"] == 0 and out["finite"]
