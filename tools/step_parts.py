"""Each part of the step timed in place: run_steps' loop with a clock read between every two parts.

    NUMBA_NUM_THREADS=1 python tools/step_parts.py tshirt --at 1.0 --keep /tmp/tshirt.pkl
    NUMBA_NUM_THREADS=1 python tools/step_parts.py tests/data/garmentcode/sampled/s016_*.json --at 1.5

The state is captured as tools/step_profile.py does (and shares its --keep pickles). The loop below
is engine.step.run_steps' body, part for part, with clock_gettime read between parts from compiled
code (a copy, so it can time inside the loop: a part added to run_steps must be added here too,
or its time goes uncounted); by default the thread's CPU clock (a loaded host's preemption does not count; a read is a
system call here, ~1.3 us, measured and taken off every part), or --clock wall (CLOCK_MONOTONIC,
~30 ns a read, but preemption counts). Each part's figure is its best over --repeat runs. Unlike step_profile's
"without X" differences the dynamics are the real ones, so every part costs what it costs in a run.
Prints microseconds per step per part (best of --repeat runs of --steps steps from the captured
state; the self-contact lists rebuilt at each run's first step) and the particle / node counts the
per-particle costs divide by. Not cached (a ctypes clock cannot be), so it compiles each time.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import sys
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from engine import kernels  # noqa: E402
from engine.selfcontact import self_contact  # noqa: E402
from engine.step import NORMAL_EVERY, _collide, _kinetic_damping, _project, _seam_step  # noqa: E402

_libc = ctypes.CDLL(None)
_clock_gettime = _libc.clock_gettime
_clock_gettime.argtypes = [ctypes.c_int, ctypes.c_void_p]
_clock_gettime.restype = ctypes.c_int
CLOCK = {"thread": 3, "wall": 1}  # CLOCK_THREAD_CPUTIME_ID: a system call here (~1.3 us); CLOCK_MONOTONIC: vDSO, ~30 ns
PARTS = ("grid forces", "normals", "seams", "leapfrog", "projection", "self-contact", "body contact", "kinetic")


@njit
def _now(ts):
    _clock_gettime(ts[2], ts.ctypes.data)
    return ts[0] * 1_000_000_000 + ts[1]


@njit
def read_cost(clock, n):
    """Nanoseconds one clock read adds to the interval it ends (mean over n reads)."""
    ts = np.array([0, 0, clock], np.int64)
    t0 = _now(ts)
    for _ in range(n):
        _now(ts)
    return (_now(ts) - t0) / (n + 1)


@njit
def timed_steps(n, state, grid, parts, bufs, ctl, seams, body, selfc, acc, clock):
    """run_steps (engine.step) with the nanoseconds of each part added to acc[0..7] (PARTS)."""
    x, v, welded, lam_pair, lam_chain = state
    rest, kx, ky, kd1, kd2, kbx, kby, run_ptr, runs, bending = grid
    inv_mass, gscale, drag_area = parts
    f, XS, FB, normals, speed2, xe, ke = bufs
    h, gy, damping, beta, weld_tol, chains_on, proj_iters, kinetic, pairs_learn, pair_deadband, blocks = ctl
    H, W = rest.shape
    x3, f3, normals3 = x.reshape(H, W, 3), f.reshape(H, W, 3), normals.reshape(H, W, 3)
    drag_on = drag_area.shape[0] > 0 and drag_area.max() > 0.0
    ts = np.array([0, 0, clock], np.int64)
    for step in range(n):
        t0 = _now(ts)
        kernels.grid_forces_soa(x3, rest, kx, ky, kd1, kd2, kbx, kby, f3, XS, FB, run_ptr, runs, bending, blocks)
        t1 = _now(ts)
        if drag_on and step % NORMAL_EVERY == 0:
            kernels.grid_normals(XS, normals3, run_ptr, runs)
        t2 = _now(ts)
        if seams is not None:
            if welded.shape[0] > 0:
                _seam_step(x, f, xe, welded, lam_pair, lam_chain, seams, beta, weld_tol, chains_on,
                           pairs_learn, pair_deadband)
        t3 = _now(ts)
        kernels.leapfrog(x, v, f, inv_mass, 0.0, gy, 0.0, damping, h, speed2, normals, drag_area, gscale,
                         0.5 * h if ke[2] > 0.0 else h, run_ptr, runs)
        ke[2] = 0.0
        t4 = _now(ts)
        if seams is not None:
            _project(x, v, inv_mass, welded, seams, chains_on, h, proj_iters)
        t5 = _now(ts)
        if selfc is not None:
            self_contact(x, v, h, *selfc)
        t6 = _now(ts)
        if body is not None:
            _collide(x, v, inv_mass, h, body)
        t7 = _now(ts)
        if kinetic:
            _kinetic_damping(v, inv_mass, ke, W, run_ptr, runs)
        t8 = _now(ts)
        acc[0] += t1 - t0
        acc[1] += t2 - t1
        acc[2] += t3 - t2
        acc[3] += t4 - t3
        acc[4] += t5 - t4
        acc[5] += t6 - t5
        acc[6] += t7 - t6
        acc[7] += t8 - t7


def parts(pattern: str, at: float, steps: int, repeat: int, keep: Path | None, clock: str = "thread") -> dict:
    """{part: best us per step} over `repeat` runs of `steps` steps from the captured state."""
    import step_profile as sp
    integ, s0, ctrl = sp.capture(pattern, at, keep)
    ctl, body = sp._args(integ, ctrl)
    clear0 = None if body is None else (body[7].copy(), body[8].copy(), body[9].copy(), body[12].copy())
    H, W = integ.model.H, integ.model.W
    n_live = int(integ.free.sum())
    print(f"{pattern}: {n_live:,d} free particles of {H * W:,d} nodes ({H} x {W}), "
          f"{integ.grid[8].shape[0]:,d} runs, h {integ.h * 1e6:.1f} us, t = {s0.t:.3f} s ({s0.stage})")
    best = None
    for k in range(repeat + 1):  # the first run compiles
        st = s0.copy()
        if integ.selfc is not None:
            integ.self_contact.reset()
        lam_chain = st.lam_chain if integ.seams.chain_sel is None else st.lam_chain[integ.seams.chain_sel].copy()
        if clear0 is not None:
            body[7][:], body[8][:], body[9][:], body[12][:] = clear0
        acc = np.zeros(len(PARTS), np.int64)
        timed_steps(steps, (st.x, st.v, st.welded, st.lam_pair, lam_chain), integ.grid, integ.parts, integ.bufs,
                    ctl, integ.seam_group, body, integ.selfc, acc, CLOCK[clock])
        if k > 0:
            best = acc if best is None else np.minimum(best, acc)
    cost = read_cost(CLOCK[clock], 10_000)
    us = {name: max(0.0, best[i] / steps - cost) / 1e3 for i, name in enumerate(PARTS)}
    us["step"] = sum(us.values())
    return us


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pattern")
    ap.add_argument("--at", type=float, default=1.0, help="simulated time to capture the state at, s")
    ap.add_argument("--steps", type=int, default=256)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--keep", type=Path, help="pickle of the captured run (step_profile's): written once, read after")
    ap.add_argument("--clock", choices=sorted(CLOCK), default="thread")
    a = ap.parse_args(argv)
    us = parts(a.pattern, a.at, a.steps, a.repeat, a.keep, a.clock)
    for name, t in us.items():
        print(f"  {name:14s} {t:8.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
