"""Which seam line is long, and why: per seam line at the end of a run (or of a saved one).

    python tools/seamline_trace.py DESIGN [--cap CPU_S] [--out DIR] [--set name=value ...]
    python tools/seamline_trace.py DESIGN --load DIR/seamlines.npz      # analyse a saved end state

Runs the design as the corpus does (GarmentCode's mean body) and prints, for every seam line whose
length error is above --min (default 0.5 %): its seams, designed length l, simulated L, error,
the body-stretch and contact-offset parts (engine.metrics.seam_line_body_parts), and per seam: its own error, its
chain links' strain (d - R_s) / R_s (median, max) and their multipliers / cap (share at the cap),
the welded share of its pairs and the fabric strain beside it (structural links at the seam's
ties), the fabric's strain along the line and the fold part of a short line (engine.metrics.seam_line_fold_parts), and where along the line the excess sits (the five longest steps against their design).
Last, the seam rings and bands the body is too big for (engine.seamrings' warnings). A garment that
engine.ringfit moved is sewn held at its height, as assemble does (ringfit.sew_options).
Writes DIR/seamlines.npz (x, xe, lam_chain, lam_pair, welded) for --load.

A developer tool (not part of the package).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from tools.drape_trace import GARMENTCODE_BODY, find, run_hooked, sim_options  # noqa: E402
from engine import metrics as M  # noqa: E402
from engine.assemble import AssembleOptions, prepare_geom  # noqa: E402
from engine.integrator import seam_arrays  # noqa: E402
from engine.seamlines import seam_lines  # noqa: E402
from engine.seamrings import ring_fits, ring_warnings  # noqa: E402


def report(model, body, opt, x, xe, lam_chain, welded, min_err: float) -> None:
    pts = model.pts
    ch = model.seam_chains
    sa = seam_arrays(model, opt)
    sel = sa.chain_sel if sa.chain_sel is not None else np.arange(len(ch.a))
    lam = lam_chain[sel]
    cap = opt.weld_load_factor * sa.chain_cap
    d = np.linalg.norm(xe[sa.chain_a] - xe[sa.chain_b], axis=1)
    strain = (d - sa.chain_r1) / sa.chain_r1
    cseam = ch.seam[sel]
    lines = seam_lines(model)
    err = M.seam_line_errors(model, xe)
    stretch, offset, _ = (M.seam_line_body_parts(model, xe, body, opt.skin) if body is not None
                          else (np.zeros(len(lines)), np.zeros(len(lines)), []))
    serr = M.seam_length_errors(model, xe)
    fabric, fold = M.seam_line_fabric_errors(model, x), M.seam_line_fold_parts(model, x, xe)
    order = np.argsort(err)[::-1]
    for i in order:
        if err[i] < min_err:
            break
        line = lines[i]
        P, d0, ls = M._line_polyline(model, xe, line)
        L = M._length(P)
        print(f"LINE {i}: err {100 * err[i]:.2f} % (L {L * 100:.2f} cm, l {ls * 100:.2f} cm, excess "
              f"{(L - ls) * 1e3:.1f} mm) body-stretch {100 * stretch[i]:.2f} % closed {line.closed}; fabric along "
              f"it {100 * fabric[i]:+.2f} %, fold part {100 * fold[i]:.2f} %")
        for s, rev in line.seams:
            a, b = model.seam_pieces[s]
            m = cseam == s
            pr = pts.pair_seam == s
            ratio = pts.seam_R[s].max() / pts.seam_Rs[s]
            mid = M._midline(model, xe, s)
            Ls = float(np.linalg.norm(np.diff(mid, axis=0), axis=1).sum())
            txt = (f"  seam {s} {model.seam_names[s]!r} {model.pieces[a].name}-{model.pieces[b].name} "
                   f"l_s {pts.seam_ls[s] * 100:.2f} cm L {Ls * 100:.2f} cm err {100 * serr[s]:+.2f}% "
                   f"(signed {100 * (Ls - pts.seam_ls[s]) / pts.seam_ls[s]:+.2f}%) ease {ratio:.3f} "
                   f"N {pts.seam_n[s]} welded {welded[pr].mean():.2f}")
            if m.any():
                sat = (lam[m] >= cap[m] * 0.999).mean()
                txt += (f" | chain strain med {100 * np.median(strain[m]):+.2f}% max {100 * strain[m].max():+.2f}% "
                        f"lam/cap med {np.median(lam[m] / cap[m]):.2f} sat {sat:.2f} k {sa.k_chain[m][0]:.3g} "
                        f"cap {cap[m][0]:.3g} N")
            print(txt)
        # where the excess sits
        step = np.linalg.norm(np.diff(P, axis=0), axis=1)
        ex = step - d0
        top = np.argsort(ex)[::-1][:5]
        print("   longest steps (excess mm / design mm): " +
              ", ".join(f"#{k} {ex[k] * 1e3:.2f}/{d0[k] * 1e3:.1f}" for k in top))
        if body is not None and len(P):
            phi, _ = body.sample(P)
            on = phi < opt.skin + M.CONTACT_BAND_M
            print(f"   on body (phi < skin+1mm): {on.mean():.2f} of its points; phi med {np.median(phi) * 1e3:.1f} mm; "
                  f"offset part {100 * offset[i]:+.2f} %; rest (signed error - body - offset) "
                  f"{100 * ((L - ls) / ls - stretch[i] - offset[i]):+.2f} %")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("design")
    ap.add_argument("--cap", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/seamline_trace"))
    ap.add_argument("--load", type=Path)
    ap.add_argument("--min", type=float, default=0.005)
    ap.add_argument("--every", type=float, default=0.0, help="print the line errors every this many s simulated")
    ap.add_argument("--body", default=str(GARMENTCODE_BODY))
    ap.add_argument("--set", nargs="*", default=[], help="SimOptions overrides name=value")
    a = ap.parse_args()
    from engine.ringfit import sew_options
    geom, model, body = prepare_geom(find(a.design), AssembleOptions(body=a.body))
    opt = sew_options(geom, sim_options(a.set))  # a garment ringfit moved is held there while sewing, as assemble does
    if a.load:
        z = np.load(a.load)
        x, xe, lam_chain, welded = z["x"], z["xe"], z["lam_chain"], z["welded"]
    else:
        last = {"next": 0.0}

        def chunk(integ, state, st):
            last["state"] = state
            if a.every and state.t >= last["next"]:  # the line errors and the chains' multipliers on the way
                last["next"] = state.t + a.every
                e = M.seam_line_errors(model, integ.embedded(state))
                lam = state.lam_chain
                print(f"t {state.t:.2f} {state.stage} line err max {100 * e.max():.2f} % (line {int(np.argmax(e))}) "
                      f"lines > 1 %: {int((e > 0.01).sum())} | chain lam mean {np.abs(lam).mean():.3g} N", flush=True)

        r = run_hooked(model, body, opt, a.cap, chunk)
        s = last["state"]
        x, xe, lam_chain, welded = r.x, r.xe, s.lam_chain.copy(), r.welded
        a.out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(a.out / "seamlines.npz", x=x, xe=xe, lam_chain=lam_chain, lam_pair=r.lam_pair,
                            welded=welded)
    report(model, body, opt, x, xe, lam_chain, welded, a.min)
    for w in ring_warnings(model, ring_fits(model, xe, body, 0.0)):
        print(w)


if __name__ == "__main__":
    main()
