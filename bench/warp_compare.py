"""Section 4b: seamsim's step kernels side by side with NVIDIA Warp (current release) on the CPU.

The same n x n particle sheet and the same link count: Warp gets one spring per seamsim link
(structural x/y, both shear diagonals, and a spring across two cells for each bending second
difference; Warp's rest lengths come from the initial positions, so it starts from the flat
sheet and then gets the same seeded ripple as seamsim). Warp: the spring step warp.sim's
SemiImplicitIntegrator ran (one thread per spring with atomic adds, then symplectic Euler = the
paper's leapfrog), written as two wp.kernel here because warp.sim is no longer part of warp-lang
(>= 1.10); no contact, no gravity, no damping, float32 as warp.sim. seamsim: grid_forces_soa +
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


_WARP_KERNELS: dict = {}


def _warp_kernels(wp):
    """Warp's spring step as warp.sim's SemiImplicitIntegrator ran it (eval_springs with atomic
    adds, then integrate_particles: symplectic Euler), written out here: warp.sim left warp-lang in
    1.10 (it became the separate Newton project), so the current release has no cloth solver."""
    if _WARP_KERNELS:
        return _WARP_KERNELS["springs"], _WARP_KERNELS["integrate"]

    @wp.kernel
    def springs(q: wp.array(dtype=wp.vec3), idx: wp.array(dtype=int), rest: wp.array(dtype=float),
                ke: wp.array(dtype=float), f: wp.array(dtype=wp.vec3)):
        t = wp.tid()
        i = idx[2 * t]
        j = idx[2 * t + 1]
        d = q[i] - q[j]
        l = wp.length(d)
        dirn = d / wp.max(l, 1.0e-12)
        fs = dirn * (ke[t] * (l - rest[t]))
        wp.atomic_sub(f, i, fs)
        wp.atomic_add(f, j, fs)

    @wp.kernel
    def integrate(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), f: wp.array(dtype=wp.vec3),
                  inv_m: wp.array(dtype=float), dt: float):
        t = wp.tid()
        v = qd[t] + f[t] * inv_m[t] * dt
        qd[t] = v
        q[t] = q[t] + v * dt

    _WARP_KERNELS.update(springs=springs, integrate=integrate)
    return springs, integrate


def warp_time(n: int, steps: int, h: float) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import warp as wp
    wp.config.quiet = True
    wp.init()
    springs_k, integrate_k = _warp_kernels(wp)
    s = sheet_arrays(n)
    N = n * n
    flat = s["x"].reshape(N, 3).copy()
    flat[:, 2] = 0.0  # rest lengths from the flat sheet, as warp.sim's add_spring took them
    springs = _springs(n, s)
    ij = np.array([(i, j) for i, j, _ in springs], np.int32)
    rest = np.linalg.norm(flat[ij[:, 0]] - flat[ij[:, 1]], axis=1).astype(np.float32)
    dev = "cpu"
    q = wp.array(s["x"].reshape(N, 3).astype(np.float32), dtype=wp.vec3, device=dev)
    qd = wp.zeros(N, dtype=wp.vec3, device=dev)
    f = wp.zeros(N, dtype=wp.vec3, device=dev)
    idx = wp.array(ij.reshape(-1), dtype=int, device=dev)
    rest_w = wp.array(rest, dtype=float, device=dev)
    ke = wp.array(np.array([k for _, _, k in springs], np.float32), dtype=float, device=dev)
    inv_m = wp.array(np.full(N, 1.0 / float(s["mass"].flat[0]), np.float32), dtype=float, device=dev)
    M = len(springs)

    def step() -> None:
        f.zero_()
        wp.launch(springs_k, dim=M, inputs=[q, idx, rest_w, ke, f], device=dev)
        wp.launch(integrate_k, dim=N, inputs=[q, qd, f, inv_m, float(h)], device=dev)

    t0 = time.perf_counter()
    step()  # the first launch compiles (or loads from Warp's kernel cache) the module
    wp.synchronize()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    wp.synchronize()
    sec = time.perf_counter() - t0
    out = q.numpy()
    return {"warp_us_per_step": sec / steps * 1e6, "warp_compile_s": compile_s, "warp_links": M,
            "warp_finite": bool(np.isfinite(out).all()), "warp_version": wp.config.version}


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
