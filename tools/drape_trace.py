"""What keeps a drape moving: per equilibrium window, which particles fail the drift test, where, and how.

    python tools/drape_trace.py DESIGN [--cap CPU_S] [--out DIR] [--set name=value ...]

DESIGN: a file, or a design name prefix under tests/data/garmentcode/sampled (or tests/data/garmentcode).
Runs the design as the corpus does (GarmentCode's mean body) and, every drape window (eq_window), prints
the drift speed's q99 and max, and for the particles over eq_speed: how many, their pieces, the share in
contact with the body, on an outline (is_edge), within 2 cells of a seam tie, and their coherence (net
drift over the window / path length summed over the chunks: ~1 a slide or swing, ~0 a chatter) and how
many are over eq_speed_max (n>max). Also the welded pairs' multiplier change over the window
(max |d lam| / dt, N/s: seams still learning). Writes
DIR/trace.npz: the positions every 0.1 s of drape and the final one, for the end-state comparison.

A developer tool (not part of the package).
"""

from __future__ import annotations

import argparse
import glob
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.realpatterns import GARMENTCODE_BODY, CpuCap  # noqa: E402
import engine.simulate  # noqa: E402,F401
simmod = sys.modules["engine.simulate"]
from engine.assemble import AssembleOptions, prepare  # noqa: E402
from engine.options import SimOptions, parse_setting  # noqa: E402


def find(design: str) -> Path:
    p = Path(design)
    if p.exists():
        return p
    for folder in ("tests/data/garmentcode/sampled", "tests/data/garmentcode"):
        hits = sorted(glob.glob(str(ROOT / folder / f"{design}*.json")))
        if hits:
            return Path(hits[0])
    raise SystemExit(f"no design {design!r}")


def near_ties(model, cells: int = 2) -> np.ndarray:
    """(N,) bool: grid particles within `cells` grid steps of a seam bonding point's ties."""
    H, W = model.H, model.W
    seam_pts = np.nonzero(model.pts.seam >= 0)[0]
    idx = model.emb.idx[seam_pts].reshape(-1)
    m = np.zeros((H, W), bool)
    idx = idx[idx >= 0]
    m.reshape(-1)[idx] = True
    out = m.copy()
    for _ in range(cells):
        g = out.copy()
        g[1:] |= out[:-1]
        g[:-1] |= out[1:]
        g[:, 1:] |= out[:, :-1]
        g[:, :-1] |= out[:, 1:]
        out = g
    return out.reshape(-1)


class Trace:
    def __init__(self, model, opt):
        self.model, self.opt = model, opt
        self.tie = near_ties(model)
        self.edge = model.is_edge.reshape(-1)
        self.pid = model.piece_id.reshape(-1)
        self.names = [p.name for p in model.pieces]
        self.path = None
        self.xprev = None
        self.integ = None
        self.snaps, self.snap_t = [], []
        self.w0 = None  # (x, t, lam) at the window start
        self.rows = []

    def chunk(self, s):
        if s.stage != "drape":
            self.path, self.xprev = None, None
            return
        if self.xprev is None:
            self.path = np.zeros(len(s.x))
            self.xprev = s.x.copy()
            self.w0 = (s.x.copy(), s.t, s.lam_pair.copy())
            return
        d = s.x - self.xprev
        self.path += np.sqrt(np.einsum("ij,ij->i", d, d))
        self.xprev[:] = s.x
        if not self.snap_t or s.t - self.snap_t[-1] >= 0.1 - 1e-9:
            self.snaps.append(s.x.copy())
            self.snap_t.append(s.t)
        x0, t0, lam0 = self.w0
        if s.t - t0 < self.opt.eq_window * (1 - 1e-9):
            return
        T = s.t - t0
        d = s.x - x0
        sp = np.sqrt(np.einsum("ij,ij->i", d, d)) / T
        free = self.integ.free
        spf = sp[free]
        q = float(np.quantile(spf, self.opt.eq_quantile))
        fast = free & (sp > self.opt.eq_speed)
        coh = (sp * T)[fast] / np.maximum(self.path[fast], 1e-12)
        contact = self.integ.contact.astype(bool)
        dlam = np.abs(s.lam_pair - lam0).max() / T if len(lam0) else 0.0
        pieces = np.bincount(self.pid[fast], minlength=len(self.names)) if fast.any() else np.zeros(len(self.names), int)
        top = np.argsort(pieces)[::-1][:3]
        where = ", ".join(f"{self.names[i]}:{pieces[i]}" for i in top if pieces[i] > 0)
        imax = int(np.argmax(np.where(free, sp, -1)))
        row = dict(t=s.t, q99=q, max=float(spf.max()), nfast=int(fast.sum()),
                   nmax=int((free & (sp > self.opt.eq_speed_max)).sum()),
                   contact=float(contact[fast].mean()) if fast.any() else 0,
                   edge=float(self.edge[fast].mean()) if fast.any() else 0, tie=float(self.tie[fast].mean()) if fast.any() else 0,
                   coh=float(np.median(coh)) if fast.any() else 0, dlam=float(dlam), where=where,
                   imax=imax, imax_piece=self.names[self.pid[imax]], imax_contact=int(contact[imax]),
                   imax_edge=int(self.edge[imax]), imax_tie=int(self.tie[imax]),
                   vmean=float(np.sqrt((s.v[free] ** 2).sum(1)).mean()))
        if len(lam0):
            dl = np.sqrt(((s.lam_pair - lam0) ** 2).sum(1)) / T
            xe = self.integ.embedded(s)
            pts = self.model.pts
            gap = np.sqrt(((xe[pts.pair_a] - xe[pts.pair_b]) ** 2).sum(1))
            lam = np.sqrt((s.lam_pair ** 2).sum(1))
            lcap = self.integ.seam_group[6]
            per = np.bincount(pts.pair_seam, weights=dl, minlength=len(self.model.seam_names))
            top = np.argsort(per)[::-1][:3]
            row["seams"] = "; ".join(
                f"{self.model.seam_names[k]} sum {per[k]:.2g} N/s gapmax {gap[pts.pair_seam == k].max() * 1e3:.2f} mm "
                f"lam/cap max {(lam / lcap)[pts.pair_seam == k].max():.2f}" for k in top)
            tp = np.argsort(dl)[::-1][:3]
            row["pairs"] = "; ".join(f"p{k} {self.model.seam_names[pts.pair_seam[k]]} dl {dl[k]:.2g} N/s gap "
                                     f"{gap[k] * 1e3:.2f} mm lam {lam[k]:.3g} N /cap {lam[k] / lcap[k]:.2f} w{int(s.welded[k])}"
                                     for k in tp)
        self.rows.append(row)
        print(f"t {row['t']:.3f} q99 {q * 100:6.2f} max {row['max'] * 100:6.2f} cm/s n>1 {row['nfast']:5d} "
              f"n>max {row['nmax']:4d} "
              f"contact {row['contact']:.2f} edge {row['edge']:.2f} tie {row['tie']:.2f} coh {row['coh']:.2f} "
              f"dlam {dlam:8.3g} N/s | {where} | max@{imax} {row['imax_piece']} c{row['imax_contact']}"
              f"e{row['imax_edge']}t{row['imax_tie']} vmean {row['vmean'] * 100:.2f} || {row.get('seams', '')} ||| {row.get('pairs', '')}", flush=True)
        self.w0 = (s.x.copy(), s.t, s.lam_pair.copy())
        self.path[:] = 0


def contact_report(model, integ, x, v, tr) -> None:
    """At the end: the self-contact pairs within reach (by piece pair), and where the fastest
    particles (instantaneous speed) are: in a self-contact pair, on the body, elsewhere."""
    sc = integ.self_contact
    n = max(sc.n_inner, 0)
    pr = sc.ipairs[:n]
    speed = np.sqrt((v ** 2).sum(1))
    free = integ.free
    print(f"speed (instantaneous) over free: mean {speed[free].mean() * 100:.2f} p50 {np.median(speed[free]) * 100:.2f} "
          f"p99 {np.quantile(speed[free], 0.99) * 100:.2f} max {speed[free].max() * 100:.2f} cm/s")
    if n:
        d = np.sqrt(((x[pr[:, 0]] - x[pr[:, 1]]) ** 2).sum(1))
        close = d < sc.r + sc.margin
        pr = pr[close]
        inpair = np.zeros(len(x), bool)
        inpair[pr.reshape(-1)] = True
        pa, pb = tr.pid[pr[:, 0]], tr.pid[pr[:, 1]]
        keys, cnt = np.unique(np.stack([np.minimum(pa, pb), np.maximum(pa, pb)], 1), axis=0, return_counts=True)
        print(f"self-contact pairs within r + margin: {len(pr)} (r {sc.r * 1e3:.1f} mm); by pieces: "
              + ", ".join(f"{tr.names[a]}-{tr.names[b]}:{c}" for (a, b), c in sorted(zip(map(tuple, keys), cnt),
                                                                                     key=lambda z: -z[1])[:8]))
        for name, m in (("in a self-contact pair", inpair & free), ("not", ~inpair & free)):
            if m.any():
                print(f"  {name}: {m.sum()} particles, speed mean {speed[m].mean() * 100:.2f} "
                      f"p99 {np.quantile(speed[m], 0.99) * 100:.2f} cm/s")
    contact = integ.contact.astype(bool)
    for name, m in (("on the body", contact & free), ("off the body", ~contact & free)):
        if m.any():
            print(f"  {name}: {m.sum()} particles, speed mean {speed[m].mean() * 100:.2f} "
                  f"p99 {np.quantile(speed[m], 0.99) * 100:.2f} cm/s")
    fastest = np.argsort(np.where(free, speed, -1))[::-1][:10]
    print("fastest:", ", ".join(f"{i} {tr.names[tr.pid[i]]} {speed[i] * 100:.1f}cm/s c{int(contact[i])}"
                                f"e{int(tr.edge[i])}t{int(tr.tie[i])}" for i in fastest))


def sim_options(pairs: list[str], **extra) -> SimOptions:
    """SimOptions from the tools' `--set name=value` overrides (engine.options.parse_setting: the
    field's type, its bounds; bools take 1/true, Optionals none), then `extra`."""
    try:
        over = dict(parse_setting(kv) for kv in pairs)
    except ValueError as e:
        raise SystemExit(str(e))
    over.update(extra)
    return SimOptions(**over)


def run_hooked(model, body, opt: SimOptions, cap: float, on_chunk):
    """simulate() with on_chunk(integrator, state, stats) after every chunk, stopped at `cap` CPU
    seconds; prints the END line the tools share and returns the SimResult (the CPU seconds in
    result.cpu_s)."""
    orig_step = simmod.Integrator.step

    def step(self, state, n, ctrl):
        st = orig_step(self, state, n, ctrl)
        on_chunk(self, state, st)
        return st

    simmod.Integrator.step = step
    try:
        c0 = time.process_time()
        r = simmod.simulate(model, body, opt, state=model.state(), out_of_time=CpuCap(cap))
        r.cpu_s = time.process_time() - c0
    finally:
        simmod.Integrator.step = orig_step
    print(f"END {r.stop_reason} steps {r.steps} t {r.sim_time:.3f} sew_end {r.sew_end} sew_time {r.sew_time:.3f} "
          f"h {r.dt * 1e6:.1f} us gap {r.seam_gap_max * 1e3:.3f} mm cpu {r.cpu_s:.1f}")
    return r


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("design")
    ap.add_argument("--cap", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/drape_trace"))
    ap.add_argument("--body", default=str(GARMENTCODE_BODY))
    ap.add_argument("--set", nargs="*", default=[], help="SimOptions overrides name=value")
    a = ap.parse_args()
    opt = sim_options(a.set)
    model, body = prepare(find(a.design), AssembleOptions(body=a.body))
    tr = Trace(model, opt)

    def chunk(integ, state, st):
        tr.integ = integ
        tr.chunk(state)

    r = run_hooked(model, body, opt, a.cap, chunk)
    contact_report(model, tr.integ, r.x, r.v, tr)
    a.out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out / "trace.npz", v=r.v, snaps=np.array(tr.snaps), snap_t=np.array(tr.snap_t), x=r.x,
                        free=tr.integ.free, pid=tr.pid, edge=tr.edge, tie=tr.tie,
                        contact=tr.integ.contact.copy(),
                        rows=np.array([[r_[k] for k in ("t", "q99", "max", "nfast")] for r_ in tr.rows]))


if __name__ == "__main__":
    main()
