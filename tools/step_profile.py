"""Where a step's time goes: run a garment until a given simulated time, then time its step parts.

    NUMBA_NUM_THREADS=1 python tools/step_profile.py tshirt --at 1.0
    NUMBA_NUM_THREADS=1 python tools/step_profile.py tests/data/garmentcode/sampled/s016_*.json --at 0.6

The garment (a bundled name or a pattern file; GarmentCode specifications on GarmentCode's mean body)
is assembled as a job is until its simulated time passes --at; the Integrator, State and chunk
Control are kept. Then, from copies of that state: run_steps of `--steps` steps whole, and with one
part switched off at a time (the difference is what the part costs inside the loop, dynamics
included), and each kernel called alone `--reps` times on the captured arrays. Every run starts with
the self-contact lists to rebuild: the pair order of a list follows the hash cells at its build, so a
run's bits depend on when its lists were built (a run from the capture's lists and one from the
previous run's differ). A part's difference is not its cost inside the full loop: without body
contact the garment falls and every other part changes (the T-shirt at t = 1 s: body 36 us by
difference, 144-162 us timed in place). One thread, CPU time
(process_time: a loaded host inflates wall time, not this); best of
`--repeat` (this host's throughput is noisy). Prints microseconds per step.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402


class _Captured(Exception):
    pass


def capture(pattern: str, at: float, keep: Path | None = None):
    """(integrator, state copy, control) once the run's simulated time passes `at` (pickled to / read
    from `keep` when given: the run up to `at` is the slow part)."""
    import pickle
    if keep is not None and keep.exists():
        return pickle.loads(keep.read_bytes())
    got = _capture(pattern, at)
    if keep is not None:
        keep.write_bytes(pickle.dumps(got))
    return got


def _capture(pattern: str, at: float):
    from engine import integrator as integ_mod
    from engine.assemble import AssembleOptions, assemble
    from engine.catalogue import resolve_pattern_path
    from engine.options import SimOptions
    got = {}
    orig = integ_mod.Integrator.step

    def step(self, state, n, ctrl):
        if state.t >= at:
            got.update(integ=self, state=state.copy(), ctrl=ctrl)
            raise _Captured()
        return orig(self, state, n, ctrl)

    integ_mod.Integrator.step = step
    path = Path(pattern)
    kw = {}
    if path.suffix == ".json" and "garmentcode" in str(path):
        from bench.realpatterns import GARMENTCODE_BODY
        kw = dict(body=str(GARMENTCODE_BODY), fit_body=False)
    else:
        path = resolve_pattern_path(pattern)
    try:
        assemble(path, AssembleOptions(sim=SimOptions(), **kw))
    except _Captured:
        pass
    except Exception as e:  # the simulation wraps errors
        if not got:
            raise
        del e
    finally:
        integ_mod.Integrator.step = orig
    if not got:
        raise SystemExit(f"{pattern}: the run ended before t = {at} s")
    return got["integ"], got["state"], got["ctrl"]


def _best(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def _args(integ, ctrl):
    """run_steps' arguments for this chunk, as Integrator.step builds them (no route update)."""
    from engine.integrator import learn_rate
    from engine.step import control
    opt, sa, h = integ.opt, integ.seams, integ.h
    c_learn = ctrl.damping if ctrl.learn_damping is None else ctrl.learn_damping
    rate = learn_rate(opt.seam_integral_rate, c_learn) if ctrl.damped_learning else opt.seam_integral_rate
    ctl = control(h, ctrl.gravity, ctrl.damping, min(0.01, rate * h), opt.weld_tol, ctrl.ramp >= 1.0,
                  opt.projection_iters, ctrl.kinetic, ctrl.learn, ctrl.pair_deadband, 1)
    body = integ.body_group(ctrl)
    return ctl, body


def profile(pattern: str, at: float, steps: int, reps: int, repeat: int, keep: Path | None = None,
            quick: bool = False) -> None:
    from engine import kernels
    from engine.body import NEAR_LIMIT, collide_body_live
    from engine.selfcontact import self_contact
    from engine.step import _seam_step, run_steps
    integ, s0, ctrl = capture(pattern, at, keep)
    ctl, body = _args(integ, ctrl)
    n_live = int(integ.free.sum())
    print(f"{pattern}: {n_live:,d} free particles, grid {integ.model.H} x {integ.model.W}, h {integ.h * 1e6:.1f} us, "
          f"captured at t = {s0.t:.3f} s ({s0.stage}), {steps} steps per timing")
    clear0 = None if body is None else (body[7].copy(), body[8].copy(), body[9].copy(), body[12].copy())

    def run(seams=integ.seam_group, bdy=body, selfc=integ.selfc):
        st = s0.copy()
        if integ.selfc is not None:  # lists rebuilt at the first step of every run: the same work and bits
            integ.self_contact.reset()
        lam_chain = st.lam_chain if integ.seams.chain_sel is None else st.lam_chain[integ.seams.chain_sel].copy()
        if clear0 is not None:
            body[7][:], body[8][:], body[9][:], body[12][:] = clear0
        bufs = integ.bufs
        t0 = time.process_time()
        run_steps(steps, (st.x, st.v, st.welded, st.lam_pair, lam_chain), integ.grid, integ.parts, bufs, ctl,
                  seams, bdy, selfc, None)
        return time.process_time() - t0, st

    run()  # compile / warm
    full = min(run()[0] for _ in range(repeat))
    print(f"  step (run_steps)           {full / steps * 1e6:8.1f} us")
    for name, kw in (("body contact", dict(bdy=None)), ("self-contact", dict(selfc=None)),
                     ("seams", dict(seams=None)))[:1 if quick else 3]:
        if (name == "body contact" and body is None) or (name == "self-contact" and integ.selfc is None):
            continue
        t = min(run(**kw)[0] for _ in range(repeat))
        print(f"  - without {name:15s} {t / steps * 1e6:8.1f} us  (part: {(full - t) / steps * 1e6:7.1f} us)")
    if quick:
        return
    # kernels alone, on the state after a run of `steps` (arrays as the loop leaves them)
    _, st = run()
    x, v = st.x, st.v
    rest, kx, ky, kd1, kd2, kbx, kby, run_ptr, runs, bending = integ.grid
    inv_mass, gscale, drag_area = integ.parts
    f, XS, FB, normals, speed2, xe, ke = integ.bufs
    H, W = rest.shape
    x3, f3, n3 = x.reshape(H, W, 3), f.reshape(H, W, 3), normals.reshape(H, W, 3)
    h = integ.h
    lc = integ.model.link_count()
    links = lc["structural"] + lc["shear"] + lc.get("bending", 0)

    def k_grid():
        for _ in range(reps):
            kernels.grid_forces_soa(x3, rest, kx, ky, kd1, kd2, kbx, kby, f3, XS, FB, run_ptr, runs, bending, 1)

    def k_grid_nobend():
        for _ in range(reps):
            kernels.grid_forces_soa(x3, rest, kx, ky, kd1, kd2, kbx, kby, f3, XS, FB, run_ptr, runs, False, 1)

    def k_normals():
        for _ in range(reps):
            kernels.grid_normals(XS, n3, run_ptr, runs)

    def k_leap():
        xx, vv = x.copy(), v.copy()
        for _ in range(reps):
            kernels.leapfrog(xx, vv, f, inv_mass, 0.0, ctl[1], 0.0, ctl[2], 0.0, speed2, normals, drag_area, gscale,
                             0.0, run_ptr, runs)

    lam_chain = st.lam_chain if integ.seams.chain_sel is None else st.lam_chain[integ.seams.chain_sel].copy()

    def k_seams():
        for _ in range(reps):
            _seam_step(x, f, xe, st.welded, st.lam_pair, lam_chain, integ.seam_group, 0.0, ctl[4], ctl[5], False,
                       ctl[9])

    def k_body():
        sdf, origin, inv_h, skin, mu_s, mu_k, lip, contact, x_ref, clear = body[:10]
        for _ in range(reps):
            xx, vv = x.copy(), v.copy()
            clear[:] = -1.0
            collide_body_live(xx, vv, inv_mass, sdf, origin, inv_h, skin, mu_s, mu_k, h, contact, x_ref, clear,
                              lip, NEAR_LIMIT, np.zeros((0, 4)), 0.0, body[-1])

    def k_copy():
        for _ in range(reps):
            x.copy(), v.copy()

    def k_self():
        xx, vv = x.copy(), v.copy()
        for _ in range(reps):
            self_contact(xx, vv, h, *integ.selfc)

    rows = [("grid_forces_soa", k_grid), ("grid_forces_soa, no bending", k_grid_nobend),
            ("grid_normals (1 call)", k_normals), ("leapfrog (v, x unchanged)", k_leap)]
    if integ.seam_group is not None:
        rows.append(("seam forces (no learning)", k_seams))
    if integ.selfc is not None:
        rows.append(("self_contact", k_self))
    for name, fn in rows:
        fn()
        t = _best(fn, repeat) / reps
        extra = f"  ({links / t:.3g} links/s)" if name == "grid_forces_soa" and links else ""
        print(f"  {name:28s} {t * 1e6:8.1f} us{extra}")
    if body is not None:
        k_body()
        tb = _best(k_body, repeat) / reps - _best(k_copy, repeat) / reps
        n_c = int(body[7].sum())
        print(f"  collide (cold cache, all)  {tb * 1e6:8.1f} us  ({n_c:,d} in contact)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pattern")
    ap.add_argument("--at", type=float, default=1.0, help="simulated time to capture the state at, s")
    ap.add_argument("--steps", type=int, default=256)
    ap.add_argument("--reps", type=int, default=50)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--keep", type=Path, help="pickle of the captured run: written once, read after")
    ap.add_argument("--quick", action="store_true", help="the whole step and the body contact's part only")
    a = ap.parse_args(argv)
    profile(a.pattern, a.at, a.steps, a.reps, a.repeat, a.keep, a.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
