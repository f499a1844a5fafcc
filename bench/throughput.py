"""Section 4: throughput and how the cost of a step grows.

- Kernel: engine.kernels.grid_forces_soa on n x n sheets, 1 and 2 numba threads. Links counted as
  the model counts them (Model.link_count): per node, where the stiffness is > 0, structural x and
  y (kx, ky), two shear diagonals (kd1, kd2) and two bending second differences (kbx, kby); an
  n x n sheet has 2 n (n-1) + 2 (n-1)^2 + 2 n (n-2) links. Link evaluations/s = links / time per
  call; particle-steps/s = n^2 / time per call.
- Full step: simulate() of a falling free sheet (gravity on, every default pass), microseconds
  per step against particles.
- Body triangles: the same sheet laid on icosphere bodies of 320 .. 10,240 triangles (and the
  mannequin): the step samples a signed distance field, so its cost should not depend on them.
- Optional passes: one scene (the tube on the mannequin) with each pass switched off in turn; time
  saved and how far the result moved (surface distance to the all-on result, mm).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Optional

import numba
import numpy as np

from engine import kernels
from .common import (best_time, build, fmt, get_body, guarded, log_axes, plot_files, pyplot, save_figure, sim_options,
                     simulate_model, surface_distance_mm, time_caps, write_table)
from .config import BenchConfig, ThroughputConfig

SHEET_K = 400.0  # N/m per link: cotton-like; the kernel's cost does not depend on the numbers
SHEET_KB = 0.01
CELL_M = 0.01


def sheet_arrays(n: int, ripple: float = 1e-3, seed: int = 0) -> dict:
    """An n x n particle sheet in the model's array layout (what grid_forces_soa reads), with a
    seeded out-of-plane ripple so every link is stretched a little."""
    H = W = n
    rest = np.full((H, W), CELL_M)
    z = lambda: np.zeros((H, W))  # noqa: E731
    kx, ky, kd1, kd2, kbx, kby = z(), z(), z(), z(), z(), z()
    kx[:, :-1] = SHEET_K
    ky[:-1, :] = SHEET_K
    kd1[:-1, :-1] = 0.25 * SHEET_K
    kd2[:-1, 1:] = 0.25 * SHEET_K
    kbx[:, 1:-1] = SHEET_KB
    kby[1:-1, :] = SHEET_KB
    j, i = np.meshgrid(np.arange(W), np.arange(H))
    x = np.zeros((H, W, 3))
    x[..., 0], x[..., 1] = j * CELL_M, i * CELL_M
    x[..., 2] = np.random.default_rng(seed).normal(0.0, ripple, (H, W))
    mass = np.full((H, W), 0.15 * CELL_M ** 2)  # 150 g/m^2
    return dict(x=x, rest=rest, kx=kx, ky=ky, kd1=kd1, kd2=kd2, kbx=kbx, kby=kby, mass=mass,
                links=int(sum((k > 0).sum() for k in (kx, ky, kd1, kd2, kbx, kby))))


def _threads_available(t: int) -> Optional[str]:
    if t > numba.config.NUMBA_NUM_THREADS:
        return f"not available: NUMBA_NUM_THREADS = {numba.config.NUMBA_NUM_THREADS}"
    return None


def kernel_rows(tc: ThroughputConfig, log=print) -> list[dict]:
    rows = []
    before = numba.get_num_threads()
    for n in tc.grids:
        s = sheet_arrays(n)
        H = W = n
        f = np.zeros((H, W, 3))
        XS, FB = np.zeros((4, H + 2, W + 2)), kernels.force_scratch(H, W)
        spans = kernels.full_spans(H, W)
        for t in tc.threads:
            def case(t=t) -> dict:
                why = _threads_available(t)
                if why:
                    raise RuntimeError(why)
                numba.set_num_threads(t)
                call = lambda: kernels.grid_forces_soa(s["x"], s["rest"], s["kx"], s["ky"], s["kd1"], s["kd2"],  # noqa: E731
                                                       s["kbx"], s["kby"], f, XS, FB, *spans, True)
                sec = best_time(call, tc.min_time_s)
                return {"us_per_call": sec * 1e6, "link_evals_per_s": s["links"] / sec,
                        "particle_steps_per_s": n * n / sec, "ns_per_link": sec / s["links"] * 1e9,
                        **cpu_split(call, tc.min_time_s)}
            r = guarded(case, kernel="grid_forces_soa", grid=f"{n}x{n}", particles=n * n, links=s["links"], threads=t)
            rows.append(r)
            log(f"  grid_forces_soa {n:4d}^2 x {t} thread(s): " + (f"{r['link_evals_per_s']:.3g} links/s"
                                                                    if r["status"] == "ok" else r["error"]))
    numba.set_num_threads(before)
    return rows


def cpu_split(fn, min_time_s: float) -> dict:
    """One batch of calls (at least min_time_s): wall and CPU seconds per call, the calling thread's
    CPU apart from the other threads', and the 1-minute load average (a shared host: a thread that
    waited shows as wall time without CPU time)."""
    n, w0, c0, p0 = 0, time.perf_counter(), time.thread_time(), time.process_time()
    while True:
        fn()
        n += 1
        if time.perf_counter() - w0 >= min_time_s:
            break
    wall, main, proc = time.perf_counter() - w0, time.thread_time() - c0, time.process_time() - p0
    return {"batch_wall_us_per_call": wall / n * 1e6, "cpu_main_us_per_call": main / n * 1e6,
            "cpu_other_threads_us_per_call": max(0.0, proc - main) / n * 1e6, "load_1min": os.getloadavg()[0]}


def thread_rows(tc: ThroughputConfig, log=print) -> list[dict]:
    """Full steps of a free sheet through the Integrator (chunks of SimOptions.chunk steps) with
    threads = 1, 2 and 0 (automatic: engine.threads picks 1 or 2 by its own measured chunks). On a
    loaded host the automatic row should be no slower than the faster fixed one (less one probe
    chunk in PROBE_EVERY); the final positions are compared bit for bit against threads = 1."""
    from engine.integrator import Control, Integrator
    rows = []
    for n in tc.thread_grids:
        model = build(flat_sheet(n))
        ref = None
        for t in (1, 2, 0):
            def case(t=t) -> dict:
                nonlocal ref
                if t > numba.config.NUMBA_NUM_THREADS:
                    raise RuntimeError(f"not available: NUMBA_NUM_THREADS = {numba.config.NUMBA_NUM_THREADS}")
                opt = sim_options(threads=t, free_space_gravity=True)
                integ, state = Integrator(model, None, opt), model.state()
                ctrl = Control(ramp=1.0, grow=1.0, gravity=-9.81, damping=1.0, friction=0.0)
                integ.step(state, opt.chunk, ctrl)  # compile / cache load, not timed
                w0, c0, p0 = time.perf_counter(), time.thread_time(), time.process_time()
                for _ in range(tc.thread_chunks):
                    integ.step(state, opt.chunk, ctrl)
                wall, main, proc = time.perf_counter() - w0, time.thread_time() - c0, time.process_time() - p0
                steps = tc.thread_chunks * opt.chunk
                same = None
                if t == 1:
                    ref = state.x.copy()
                elif ref is not None:
                    same = bool(np.array_equal(ref, state.x))
                return {"us_per_step": wall / steps * 1e6, "cpu_main_s": main, "cpu_other_threads_s": max(0.0, proc - main),
                        "wall_s": wall, "steps": steps, "load_1min": os.getloadavg()[0], "same_x_as_1_thread": same,
                        **integ.threads.summary()}
            r = guarded(case, scene=f"free sheet {n}x{n}", particles=n * n, threads_option=t)
            rows.append(r)
            log(f"  Integrator, sheet {n}^2, threads={t}: " + (
                f"{r['us_per_step']:.0f} us/step, cpu main {r['cpu_main_s']:.2f} s other {r['cpu_other_threads_s']:.2f} s"
                f" of {r['wall_s']:.2f} s, load {r['load_1min']:.1f}, ends on {r['threads']}" if r["status"] == "ok"
                else r["error"][:100]))
    return rows


def flat_sheet(n: int, y_cm: float = 0.0, x_cm: float = 0.0, z_cm: float = 0.0, fabric: str = "cotton") -> dict:
    """A horizontal (n - 1) cm square at b = 1 cm: n x n particles, centred at (x, y, z) cm."""
    a = (n - 1) / 2
    return {"units": "cm", "cell_size": 1.0, "fabric": fabric,
            "pieces": [{"name": "sheet", "outline": [[-a, -a], [a, -a], [a, a], [-a, a]],
                        "placement": {"translation": [x_cm, y_cm, z_cm], "rotation_deg": [-90, 0, 0]}}]}


def _fixed_steps(model, body, steps: int, **kw) -> dict:
    """simulate() for about `steps` steps (drape stage only: no seams; never stops early)."""
    from .stability import bound_dt
    sim = sim_options(**kw)
    h = sim.safety * bound_dt(model, sim)
    run = simulate_model(model, body, sim_options(drape_time_max=steps * h, drape_time_min=0.0, eq_time=1e9,
                                                  **kw))  # eq_time 1e9 s: equilibrium never ends it
    return run.row


def step_rows(tc: ThroughputConfig, log=print) -> list[dict]:
    """Microseconds per full step against particles (free falling sheet, gravity on)."""
    rows = []
    for n in tc.step_grids:
        r = guarded(lambda n=n: _fixed_steps(build(flat_sheet(n)), None, tc.step_count, free_space_gravity=True),
                    scene=f"free sheet {n}x{n}")
        if r["status"] == "ok":
            r["particle_steps_per_s"] = r["particles"] / r["us_per_step"] * 1e6
        rows.append(r)
        log(f"  step, sheet {n:4d}^2: " + (f"{r['us_per_step']:.1f} us/step" if r["status"] == "ok" else r["error"]))
    return rows


def _bodies(tc: ThroughputConfig) -> list[tuple[str, object]]:
    import trimesh
    from engine.body import body_from_arrays
    out = []
    for s in tc.sphere_subdivisions:
        m = trimesh.creation.icosphere(subdivisions=s, radius=0.15)
        out.append((f"icosphere({s})", lambda m=m, s=s: body_from_arrays(np.asarray(m.vertices), np.asarray(m.faces),
                                                                         name=f"icosphere{s}")))
    if tc.default_body:
        out.append(("mannequin", lambda: get_body("default")))
    return out


def body_rows(tc: ThroughputConfig, log=print) -> list[dict]:
    """The same sheet laid 5 mm above the top of each body (in contact from the start), each with
    self-collision on and off."""
    rows = []
    for name, make in _bodies(tc):
        def case(make=make, selfc=True) -> dict:
            body = make()
            top = body.vertices[body.vertices[:, 1].argmax()]
            model = build(flat_sheet(tc.body_sheet, y_cm=(top[1] + 0.005) * 100, x_cm=top[0] * 100, z_cm=top[2] * 100))
            r = _fixed_steps(model, body, tc.step_count, self_collision=selfc)
            return dict(r, triangles=int(len(body.faces)), sdf_build_s=body.build_seconds, sdf_cached=body.from_cache)
        for selfc in (True, False):
            r = guarded(lambda case=case, selfc=selfc: case(selfc=selfc), body=name, self_collision=selfc)
            rows.append(r)
            log(f"  step on {name:14s} self-collision {'on ' if selfc else 'off'}: "
                + (f"{r['us_per_step']:.1f} us/step, {r['triangles']:,} triangles" if r["status"] == "ok"
                   else r["error"][:100]))
    return rows


def _pass_case(tc: ThroughputConfig, which: str, base: Optional[tuple]) -> tuple[dict, tuple]:
    model = build(tc.pass_pattern, tc.pass_cell_cm)
    body = get_body("default")
    kw: dict = {}
    if which == "no body collision":
        body, kw = None, {"free_space_gravity": True}
    elif which == "no self collision":
        kw = {"self_collision": False}
    elif which == "no bending":
        model = model.replaced(kbx=np.zeros_like(model.kbx), kby=np.zeros_like(model.kby))  # Model is read-only
    elif which == "no air drag":
        kw = {"air_drag": False}
    elif which == "sleeping":
        # sleeping is measured, not built (engine.simulate, SleepMeter): the row gives the all-on
        # run's sleep_potential, the most it could save, instead of timing a pass that does not exist
        pot = base[2] if base is not None else None
        raise NotImplementedError("not built: settled tiles held " + (f"{100 * pot:.1f} %" if pot is not None else
                                  "an unknown share (the all-on run failed)") + " of the all-on run's particle-steps "
                                  "(sleep_potential), the most sleeping could save")
    run = simulate_model(model, body, sim_options(**kw, **time_caps(tc.pass_time_caps)))
    mesh = run.mesh()
    r = dict(run.row, passes=run.result.passes)
    if base is not None:
        r.update(surface_distance_mm(np.asarray(mesh.vertices), *base[:2]))
    return r, (np.asarray(mesh.vertices), np.asarray(mesh.faces))


def pass_rows(tc: ThroughputConfig, log=print) -> list[dict]:
    rows, base = [], None
    for which in tc.passes:
        holder: dict = {}

        def case(which=which) -> dict:
            r, holder["mesh"] = _pass_case(tc, which, base)
            return r
        r = guarded(case, scene=f"{tc.pass_pattern} b={tc.pass_cell_cm:g} cm on the mannequin", variant=which)
        if which == "all on" and r["status"] == "ok":
            base = (*holder["mesh"], r["sleep_potential"])
            r.update(dist_mean_mm=0.0, dist_p95_mm=0.0, dist_max_mm=0.0)
        rows.append(r)
    ref = rows[0] if rows and rows[0]["status"] == "ok" and rows[0]["variant"] == "all on" else None
    for r in rows:
        if ref and r["status"] == "ok":
            r["time_saved_s"] = ref["wall_s"] - r["wall_s"]
            r["step_time_saved_pct"] = 100.0 * (1.0 - r["us_per_step"] / ref["us_per_step"])
        log(f"  {r['variant']:18s} " + (f"{r['wall_s']:.1f} s, {r['us_per_step']:.1f} us/step, moved "
                                        f"{fmt(r.get('dist_p95_mm'))} mm p95" if r["status"] == "ok"
                                        else r["error"][:100]))
    return rows


def plot(kernel: list[dict], steps: list[dict], bodies: list[dict], out: Path) -> Path:
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    ax = axes[0]
    for t in sorted({r["threads"] for r in kernel}):
        pts = [(r["particles"], r["link_evals_per_s"]) for r in kernel if r["threads"] == t and r["status"] == "ok"]
        if pts:
            ax.plot(*zip(*pts), "o-", label=f"{t} thread(s)")
    ax.set(xlabel="particles", ylabel="link evaluations / s", title="grid_forces_soa")
    log_axes(ax, y=False)
    ax.legend(fontsize=8)
    ax = axes[1]
    pts = [(r["particles"], r["us_per_step"]) for r in steps if r["status"] == "ok"]
    if pts:
        ax.plot(*zip(*pts), "o-")
        p0, t0 = pts[0]
        xs = np.array([p for p, _ in pts])
        ax.plot(xs, t0 * xs / p0, ":", color="grey", label="linear in particles")
        ax.legend(fontsize=8)
    ax.set(xlabel="particles", ylabel="us / step", title="full step, free sheet")
    log_axes(ax)
    ax = axes[2]
    for selfc, style in ((True, "o-"), (False, "s--")):
        pts = sorted((r["triangles"], r["us_per_step"]) for r in bodies if r["status"] == "ok"
                     and r["self_collision"] == selfc)
        if pts:
            ax.plot(*zip(*pts), style, label=f"self-collision {'on' if selfc else 'off'}")
    ax.set(xlabel="body triangles", ylabel="us / step", title="sheet on bodies")
    log_axes(ax, y=False)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    return save_figure(fig, out, "throughput")


def run(cfg: BenchConfig, out: Path, log=print) -> dict:
    tc = cfg.throughput
    kernel = kernel_rows(tc, log)
    threads = thread_rows(tc, log)
    steps = step_rows(tc, log)
    bodies = body_rows(tc, log)
    passes = pass_rows(tc, log)
    files = (write_table(out, "throughput_kernel", kernel) + write_table(out, "throughput_threads", threads)
             + write_table(out, "throughput_step", steps)
             + write_table(out, "throughput_bodies", bodies) + write_table(out, "passes", passes))
    files += plot_files(plot, kernel, steps, bodies, out)
    return {"kernel": kernel, "threads": threads, "steps": steps, "bodies": bodies, "passes": passes, "files": files,
            "summary": summary(kernel, steps, bodies, passes, threads)}


def _spread(vals: list[float]) -> str:
    return f"{min(vals):.1f} .. {max(vals):.1f}" if vals else "-"


def summary(kernel, steps, bodies, passes, threads=()) -> list[str]:
    lines = []
    for t in sorted({r["threads"] for r in kernel}):
        ok = [r for r in kernel if r["threads"] == t and r["status"] == "ok"]
        if ok:
            lines.append(f"grid_forces_soa, {t} thread(s): " + ", ".join(
                f"{r['grid']} {r['link_evals_per_s']:.2g}" for r in ok) + " link evals/s (load "
                + ", ".join(f"{r['load_1min']:.1f}" for r in ok) + "; main-thread CPU us/call "
                + ", ".join(f"{r['cpu_main_us_per_call']:.0f}" for r in ok) + ")")
        else:
            bad = [r for r in kernel if r["threads"] == t]
            lines.append(f"grid_forces_soa, {t} thread(s): {bad[0].get('error', 'failed') if bad else '-'}")
    for r in threads:
        lines.append(f"Integrator {r['scene']}, threads={r['threads_option']}: " + (
            f"{r['us_per_step']:.0f} us/step (load {r['load_1min']:.1f}), ends on {r['threads']} thread(s)"
            + ("" if r["same_x_as_1_thread"] is None else f", same positions as 1 thread: {r['same_x_as_1_thread']}")
            if r["status"] == "ok" else r.get("error", "failed")[:80]))
    ok = [r for r in steps if r["status"] == "ok"]
    if ok:
        lines.append("full step (free sheet): " + ", ".join(f"{r['particles']:,} p {r['us_per_step']:.0f} us"
                                                             for r in ok))
    for selfc in (True, False):
        ok = [r for r in bodies if r["status"] == "ok" and r["self_collision"] == selfc]
        if ok:
            tri = [r["triangles"] for r in ok]
            lines.append(f"sheet on bodies of {min(tri):,} .. {max(tri):,} "
                         f"triangles, self-collision {'on' if selfc else 'off'}: "
                         f"{_spread([r['us_per_step'] for r in ok])} us/step")
    for r in passes[1:]:
        lines.append(f"{r['variant']}: " + (f"step {r['step_time_saved_pct']:+.0f} % saved, result moved "
                                            f"{fmt(r.get('dist_p95_mm'))} mm p95" if r["status"] == "ok"
                                            and "step_time_saved_pct" in r else r.get("error", "failed")[:80]))
    return lines


def link_count_formula(n: int) -> int:
    """Links of an n x n sheet (see the module docstring), for the README and the tests."""
    return 2 * n * (n - 1) + 2 * (n - 1) ** 2 + 2 * n * (n - 2)

