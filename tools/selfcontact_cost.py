"""Where self-contact's time goes: its rebuilds counted in a real run, its parts timed alone.

    NUMBA_NUM_THREADS=1 python tools/selfcontact_cost.py tests/data/garmentcode/sampled/s016_*.json \
        --at 1.5 --keep /tmp/s016.pkl --steps 1000

From a captured state (tools/step_profile.py's capture and --keep pickles), --steps steps of the real
loop (tools/step_parts.py's timed_steps, the lists rebuilt at the first) give self-contact's us per
step in place, its outer and inner rebuilds per 1000 steps and the lists' mean lengths. Then at the
run's last state each part is timed alone (best of --reps, one thread, CPU clock): the move pass (one list),
an outer build (build_dense, _scan_dense, _hash_order), an inner build, and a call with nothing to
rebuild (the move pass plus the inner list's walk); and the outer scan's candidates (the distance
tests per particle), those closer than the search (before the exclusion test) and the pairs kept.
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
sys.path.insert(0, str(ROOT / "tools"))

import numpy as np  # noqa: E402
from numba import njit  # noqa: E402

from engine import selfcontact as scm  # noqa: E402


@njit(cache=True)
def candidates(search, NX, NXY, rows, d_cell, d_id, d_x, ex_box, W):
    """(distance tests, those closer than search, of them not in a box particle's grid box) of
    _scan_dense's walk over build_dense's cells."""
    search2 = search * search
    n = d_id.shape[0]
    tests = 0
    near = 0
    kept = 0
    s = 0
    while s < n:
        c = d_cell[s]
        e = scm._first(c + 1, NX, rows, d_cell)
        b = c + NXY
        lohi = ((0, scm._first(c + 2, NX, rows, d_cell)),
                (scm._first(c + NX - 1, NX, rows, d_cell), scm._first(c + NX + 2, NX, rows, d_cell)),
                (scm._first(b - NX - 1, NX, rows, d_cell), scm._first(b - NX + 2, NX, rows, d_cell)),
                (scm._first(b - 1, NX, rows, d_cell), scm._first(b + 2, NX, rows, d_cell)),
                (scm._first(b + NX - 1, NX, rows, d_cell), scm._first(b + NX + 2, NX, rows, d_cell)))
        for u in range(s, e):
            pu = d_id[u]
            for k in range(5):
                lo, hi = lohi[k]
                if k == 0:
                    lo = u + 1
                for t in range(lo, hi):
                    tests += 1
                    dx = d_x[0, u] - d_x[0, t]
                    dy = d_x[1, u] - d_x[1, t]
                    dz = d_x[2, u] - d_x[2, t]
                    if dx * dx + dy * dy + dz * dz < search2:
                        near += 1
                        d = abs(d_id[t] - pu)
                        if ex_box[pu] == 0 or (d != 1 and abs(d - W) > 1):
                            kept += 1
        s = e
    return tests, near, kept


def _best(fn, reps):
    best = np.inf
    for _ in range(reps):
        t0 = time.thread_time_ns()
        fn()
        best = min(best, time.thread_time_ns() - t0)
    return best / 1e3


def cost(pattern: str, at: float, steps: int, reps: int, keep: Path | None, skin: float | None = None) -> dict:
    import step_parts
    import step_profile as sp
    integ, s0, ctrl = sp.capture(pattern, at, keep)
    ctl, body = sp._args(integ, ctrl)
    if integ.selfc is not None:  # made anew: a pickle from an older engine holds that engine's arrays
        sc = scm.SelfContact(integ.model, enabled=integ.opt.self_collision, inv_mass=integ.inv_mass)
        if skin is not None:  # another outer skin (x r): other rebuild steps, so other bits
            sc = scm.SelfContact(integ.model, enabled=integ.opt.self_collision, inv_mass=integ.inv_mass,
                                 skin=skin * sc.r)
        integ.self_contact = sc
        integ.selfc = integ.self_contact.args()
    sc = integ.self_contact
    n_live = len(sc.live)
    clear0 = None if body is None else (body[7].copy(), body[8].copy(), body[9].copy(), body[12].copy())
    out = {"live": n_live}
    for k in range(2):  # the first run compiles
        st = s0.copy()
        sc.reset()
        b0, i0 = sc.builds, sc.inner_builds
        lam_chain = st.lam_chain if integ.seams.chain_sel is None else st.lam_chain[integ.seams.chain_sel].copy()
        if clear0 is not None:
            body[7][:], body[8][:], body[9][:], body[12][:] = clear0
        acc = np.zeros(len(step_parts.PARTS), np.int64)
        step_parts.timed_steps(steps, (st.x, st.v, st.welded, st.lam_pair, lam_chain), integ.grid, integ.parts,
                               integ.bufs, ctl, integ.seam_group, body, integ.selfc, acc, step_parts.CLOCK["thread"])
    rc = step_parts.read_cost(step_parts.CLOCK["thread"], 10_000)
    out["sc_us_step"] = max(0.0, acc[5] / steps - rc) / 1e3
    out["step_us"] = sum(max(0.0, a / steps - rc) for a in acc) / 1e3
    out["builds_per_1000"] = 1000.0 * (sc.builds - b0) / steps
    out["inner_builds_per_1000"] = 1000.0 * (sc.inner_builds - i0) / steps
    out["n_pairs"], out["n_inner"] = sc.n_pairs, sc.n_inner
    x, v, h = st.x, st.v, integ.h
    search = sc.r + sc.margin + sc.skin
    rows, d_cell, d_id, d_x, grp, xcnt, order = sc.dense
    out["move_pass_us"] = _best(lambda: scm._moves_one(x, sc.xb2, sc.spans), reps)
    out["build_dense_us"] = _best(lambda: scm.build_dense(x, sc.live, 1.0 / search, rows, d_cell, d_id, d_x, xcnt,
                                                           order), reps)
    NX, NXY, lo0, lo1, lo2 = scm.build_dense(x, sc.live, 1.0 / search, rows, d_cell, d_id, d_x, xcnt, order)
    scratch = np.zeros_like(sc.pairs)
    out["scan_dense_us"] = _best(lambda: scm._scan_dense(search, NX, NXY, rows, d_cell, d_id, d_x, sc.ex_ptr, sc.ex_nbr,
                                                         sc.ex_box, sc.W, sc.sel, scratch, grp), reps)
    out["hash_order_us"] = _best(lambda: scm._hash_order(NX, NXY, lo0, lo1, lo2, order, d_cell, scratch, grp, sc.start,
                                                         sc.s_id, sc.s_key, sc.s_tmp, sc.pairs), reps)
    out["outer_build_us"] = _best(lambda: scm._dense_list(x, sc.live, search, sc.ex_ptr, sc.ex_nbr, sc.ex_box, sc.W,
                                                          sc.dense, sc.start, sc.s_id, sc.s_key, sc.s_tmp, sc.sel,
                                                          scratch, sc.pairs), reps)
    NX, npairs = scm._dense_list(x, sc.live, search, sc.ex_ptr, sc.ex_nbr, sc.ex_box, sc.W, sc.dense, sc.start,
                                 sc.s_id, sc.s_key, sc.s_tmp, sc.sel, scratch, sc.pairs)
    reach2 = (sc.r + sc.margin + sc.skin2) ** 2
    out["inner_build_us"] = _best(lambda: scm._inner_list(x, sc.pairs, npairs, reach2, sc.ipairs), reps)
    tests, near, kept = candidates(search, NX, NXY, rows, d_cell, d_id, d_x, sc.ex_box, sc.W)
    out["cand_per_particle"], out["near_per_particle"] = tests / n_live, near / n_live
    out["box_kept_per_particle"], out["pairs_per_particle"] = kept / n_live, npairs / n_live
    sc.reset()
    xc, vc = x.copy(), v.copy()
    scm.self_contact(xc, vc, h, *sc.args())
    b1 = sc.builds + sc.inner_builds
    out["call_us"] = _best(lambda: scm.self_contact(xc, vc, h, *sc.args()), reps)
    out["rebuilt_in_calls"] = sc.builds + sc.inner_builds - b1
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pattern")
    ap.add_argument("--at", type=float, default=1.0)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--keep", type=Path)
    ap.add_argument("--skin", type=float, help="the outer skin / r (default SKIN_FACTOR): changes the bits")
    a = ap.parse_args(argv)
    for k, val in cost(a.pattern, a.at, a.steps, a.reps, a.keep, a.skin).items():
        print(f"  {k:22s} {val:10.2f}" if isinstance(val, float) else f"  {k:22s} {val:10d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
