"""Coarse-to-fine against single-level (issue 11; engine/multilevel.py), one garment per call:

    NUMBA_NUM_THREADS=1 python -m bench.coarse_to_fine tshirt [--cap 120] [--out DIR]

Runs the bundled garment both ways on the mannequin, one after the other in this process, and
prints CPU seconds (process time: the machine is shared, wall time means little), steps, h,
simulated time, each level's figures, the seam and outline errors and the distance of the
coarse-to-fine result (and with --noise of a single-level run from a start jittered by seed 1,
the yardstick of how far an equilibrium on the body is from a nearby one) from the single-level one: per particle (|x_ml - x_sl|, mean and p95 mm
over live grid particles) and as bench section 1 measures it (the pieces mesh's vertices to the
other's surface, bench.common.surface_distance_mm). A JSON row per garment goes to --out.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bench.common import surface_distance_mm

KEYS = ("steps", "dt", "sim_time_s", "converged", "stop_reason", "sew_end", "seam_gap_max_mm",
        "seam_length_error_max", "outline_deviation_max_mm", "outline_deviation_mean_mm", "self_crossings",
        "penetration_max_mm", "penetrating_particles", "backoffs")


def run_one(pattern: str, coarse_to_fine: bool, cap: float, seed: int = 0):
    from engine import AssembleOptions, assemble
    from engine.catalogue import resolve_pattern_path
    from engine.options import SimOptions
    from engine.simulate import warm_up
    warm_up()
    opt = AssembleOptions(coarse_to_fine=coarse_to_fine, seed=seed, sim=SimOptions())
    c0 = time.process_time()
    asm = assemble(resolve_pattern_path(pattern), opt, out_of_time=lambda: f"CPU-time cap of {cap:g} s"
                   if time.process_time() - c0 > cap else "")
    cpu = time.process_time() - c0
    row = {k: asm.metrics.get(k) for k in KEYS}
    row.update(cpu_s=cpu, wall_s=asm.metrics["wall_s"], levels=asm.metrics.get("levels"))
    return asm, row


def distances(a, b) -> dict:
    """b's distance from a (same Model): per live particle, and b's pieces mesh to a's surface (mm)."""
    from bench.common import Run
    live = a.model.mass.reshape(-1) > 0
    d = np.linalg.norm(a.result.x[live] - b.result.x[live], axis=1) * 1e3
    ref = Run({}, a.model, a.result, a.body).mesh()
    mine = Run({}, b.model, b.result, b.body).mesh()
    out = {"particle_dist_mean_mm": float(d.mean()), "particle_dist_p95_mm": float(np.percentile(d, 95))}
    out.update(surface_distance_mm(np.asarray(mine.vertices), np.asarray(ref.vertices), np.asarray(ref.faces)))
    return out


def compare(pattern: str, cap: float, noise: bool) -> dict:
    """single-level, coarse-to-fine and (noise) single-level with seed 1; distances from the first."""
    out = {"garment": pattern}
    base, out["single"] = run_one(pattern, False, cap)
    ml, out["multilevel"] = run_one(pattern, True, cap)
    out["multilevel_vs_single"] = distances(base, ml)
    if noise:  # the yardstick: how far a 10 um jitter of the start (seed 1) moves the single-level result
        jit, out["single_seed1"] = run_one(pattern, False, cap, seed=1)
        out["seed1_vs_single"] = distances(base, jit)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pattern")
    ap.add_argument("--cap", type=float, default=150.0, help="CPU-time cap per run, s (the host is shared)")
    ap.add_argument("--out", type=Path, default=None, help="folder for <pattern>.json")
    ap.add_argument("--noise", action="store_true", help="also run single-level with seed 1 (the yardstick)")
    args = ap.parse_args(argv)
    row = compare(args.pattern, args.cap, args.noise)
    print(json.dumps(row, indent=1, default=str))
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / f"{Path(args.pattern).stem}.json").write_text(json.dumps(row, indent=1, default=str))


if __name__ == "__main__":
    main()
