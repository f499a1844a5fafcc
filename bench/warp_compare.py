"""Section 4b: seamsim's step kernels side by side with NVIDIA Warp 1.9.1 warp.sim on the CPU.

The same n x n particle sheet and the same link count: Warp gets one spring per seamsim link
(structural x/y, both shear diagonals, and a spring across two cells for each bending second
difference; Warp's rest lengths come from the initial positions, so it starts from the flat
sheet and then gets the same seeded ripple as seamsim). Warp: ModelBuilder.add_particle /
add_spring, no contact (radius 0, ground off), no gravity, no spring damping,
SemiImplicitIntegrator (symplectic Euler = the paper's leapfrog). seamsim: grid_forces_soa +
leapfrog (engine.step.run_steps on the bare grid) on one numba thread. Same step count, same h. Warp's
compile time (first step) is reported apart. Warp is optional: missing -> a row saying so.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numba
import numpy as np

from engine import kernels
from engine.step import grid_group, grid_only, run_steps
from .common import finite_state, guarded, write_table
from .config import BenchConfig
from .throughput import SHEET_K, sheet_arrays


def _springs(n: int, s: dict) -> list[tuple[int, int, float]]:
    """(i, j, k) per link, in seamsim's families; bending k_b becomes a spring over two cells."""
    out = []
    idx = np.arange(n * n).reshape(n, n)
    fam = ((s["kx"], 0, 1), (s["ky"], 1, 0), (s["kd1"], 1, 1), (s["kd2"], 1, -1))
    for k, di, dj in fam:
        for i, j in zip(*np.nonzero(k > 0)):
            out.append((int(idx[i, j]), int(idx[i + di, j + dj]), float(k[i, j])))
    for k, di, dj in ((s["kbx"], 0, 1), (s["kby"], 1, 0)):
        for i, j in zip(*np.nonzero(k > 0)):
            out.append((int(idx[i - di, j - dj]), int(idx[i + di, j + dj]), float(k[i, j])))
    return out


def seamsim_time(n: int, steps: int, h: float) -> dict:
    s = sheet_arrays(n)
    N = n * n
    x = s["x"].reshape(N, 3).copy()
    v = np.zeros((N, 3))
    inv_mass = 1.0 / s["mass"].reshape(N)
    grid = grid_group(s["rest"], s["kx"], s["ky"], s["kd1"], s["kd2"], s["kbx"], s["kby"], kernels.full_spans(n, n))
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        run_steps(1, *grid_only(x, v, grid, inv_mass, h), None, None, None, None)  # compile / load
        x[:] = s["x"].reshape(N, 3)
        v[:] = 0.0
        args = grid_only(x, v, grid, inv_mass, h)
        t0 = time.perf_counter()
        run_steps(steps, *args, None, None, None, None)
        sec = time.perf_counter() - t0
    finally:
        numba.set_num_threads(before)
    return {"seamsim_us_per_step": sec / steps * 1e6, "seamsim_finite": finite_state(x, v), "links": s["links"]}


def warp_time(n: int, steps: int, h: float) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import warp as wp
        import warp.sim as wsim
    wp.config.quiet = True
    wp.init()
    s = sheet_arrays(n)
    N = n * n
    flat = s["x"].reshape(N, 3).copy()
    flat[:, 2] = 0.0
    b = wsim.ModelBuilder(gravity=0.0)
    m = float(s["mass"].flat[0])
    for p in flat:
        b.add_particle(tuple(p), (0.0, 0.0, 0.0), m, radius=0.0)
    springs = _springs(n, s)
    for i, j, k in springs:
        b.add_spring(i, j, k, 0.0, 0.0)
    model = b.finalize(device="cpu")
    model.ground = False
    s0, s1 = model.state(), model.state()
    s0.particle_q.assign(s["x"].reshape(N, 3).astype(np.float32))
    integ = wsim.SemiImplicitIntegrator()
    t0 = time.perf_counter()
    s0.clear_forces()
    integ.simulate(model, s0, s1, h)  # first launch compiles (or loads) Warp's kernels
    wp.synchronize()
    compile_s = time.perf_counter() - t0
    s0, s1 = s1, s0
    t0 = time.perf_counter()
    for _ in range(steps):
        s0.clear_forces()
        integ.simulate(model, s0, s1, h)
        s0, s1 = s1, s0
    wp.synchronize()
    sec = time.perf_counter() - t0
    q = s0.particle_q.numpy()
    return {"warp_us_per_step": sec / steps * 1e6, "warp_compile_s": compile_s, "warp_links": len(springs),
            "warp_finite": bool(np.isfinite(q).all()), "warp_version": wp.config.version}


def run(cfg: BenchConfig, out: Path, log=print) -> dict:
    tc = cfg.throughput
    rows = []
    for n in tc.warp_grids:
        h = 0.5 * 2.0 / np.sqrt(16 * SHEET_K / (0.15 * 0.01 ** 2))  # well inside both integrators' bounds
        meta = dict(grid=f"{n}x{n}", particles=n * n, steps=tc.warp_steps, dt_us=h * 1e6)
        ours = guarded(lambda n=n, h=h: seamsim_time(n, tc.warp_steps, h), **meta)
        theirs = guarded(lambda n=n, h=h: warp_time(n, tc.warp_steps, h))
        row = dict(ours)
        row["seamsim_status"] = row.pop("status")
        row["warp_status"] = theirs.pop("status")
        row.update({k: v for k, v in theirs.items() if k != "case_s"})
        if row["warp_status"] != "ok":
            row["warp_error"] = f"{theirs.get('error_type')}: {theirs.get('error')}"
        if row.get("warp_us_per_step") and row.get("seamsim_us_per_step"):
            row["warp_over_seamsim"] = row["warp_us_per_step"] / row["seamsim_us_per_step"]
        rows.append(row)
        why = row.get("warp_error") or row.get("error") or ""
        log(f"  warp vs seamsim {n}^2: " + (f"seamsim {row['seamsim_us_per_step']:.0f} us/step, warp "
                                          f"{row['warp_us_per_step']:.0f} us/step (x{row['warp_over_seamsim']:.2f})"
                                          if "warp_over_seamsim" in row else why[:120]))
    files = write_table(out, "warp_compare", rows)
    return {"rows": rows, "files": files, "summary": summary(rows)}


def summary(rows: list[dict]) -> list[str]:
    lines = []
    for r in rows:
        if "warp_over_seamsim" in r:
            lines.append(f"{r['grid']} ({r['links']:,} links, {r['steps']} steps): seamsim "
                         f"{r['seamsim_us_per_step']:.0f} us/step, Warp {r['warp_version']} cpu "
                         f"{r['warp_us_per_step']:.0f} us/step: Warp takes {r['warp_over_seamsim']:.2f}x seamsim's "
                         f"time (Warp compile {r['warp_compile_s']:.1f} s apart)")
        else:
            lines.append(f"{r['grid']}: skipped/failed: {r.get('warp_error') or r.get('error')}")
    return lines
