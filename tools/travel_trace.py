"""How much of a drape is the garment travelling (falling, sliding as a whole) and how much settling.

    python tools/travel_trace.py DESIGN [--cap CPU_S] [--out DIR] [--set name=value ...]

DESIGN as tools/drape_trace.py (a file or a design prefix). Runs it as the corpus does and prints:
- the garment's mass-weighted centre (y: height) and vertical extent at the start, at the end of
  sewing and at the end of the run;
- every drape window (eq_window): the centre's speed over the window (|dc| / window, cm/s), the drift
  q99 as the equilibrium test measures it (tot), with the window's mean translation taken out (trans)
  and with the best-fit rigid motion taken out (rigid, engine.drift.rigid_fit);
- a summary: drape windows failing the test's q99, and of those how many would pass with the mean
  translation out (the garment travelling, nothing else) or with the rigid motion out (travelling or
  swinging as a whole); the centre's path in the drape.
Writes DIR/travel.npz (the window rows; the positions at the start, at sew end and at the end).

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
sys.path.insert(0, str(ROOT / "tools"))

import numpy as np  # noqa: E402

from bench.realpatterns import GARMENTCODE_BODY  # noqa: E402
from drape_trace import find, run_hooked, sim_options  # noqa: E402
import engine.simulate  # noqa: E402,F401
simmod = sys.modules["engine.simulate"]
from engine.assemble import AssembleOptions, prepare  # noqa: E402
from engine.drift import rigid_fit  # noqa: E402


def q99(a: np.ndarray, q: float) -> float:
    return float(np.quantile(a, q)) if len(a) else 0.0


class Travel:
    def __init__(self, model, opt):
        self.opt = opt
        self.m = model.mass.reshape(-1)
        self.live = self.m > 0
        self.w = self.m[self.live]
        self.x_sew = None
        self.t_sew = None
        self.w0 = None
        self.rows = []
        self.free = None
        self.pid = np.where(self.live, model.piece_id.reshape(-1), 0)
        self.np_ = len(model.pieces)
        self.Mp = np.bincount(self.pid, weights=self.m, minlength=self.np_)
        self.t_print = -1.0

    def centre(self, x):
        return (self.w @ x[self.live]) / self.w.sum()

    def chunk(self, s, free, gap=0.0):
        if s.stage != "drape":
            if self.pid is not None and s.t - self.t_print >= 0.05:
                self.t_print = s.t
                yc = np.bincount(self.pid, weights=self.m * s.x[:, 1], minlength=self.np_) / np.maximum(self.Mp, 1e-12)
                vc = np.bincount(self.pid, weights=self.m * s.v[:, 1], minlength=self.np_) / np.maximum(self.Mp, 1e-12)
                print(f"sew t {s.t:.3f} gap {gap * 1e3:6.1f} mm | centre y (cm) " +
                      " ".join(f"{c * 100:.0f}" for c in yc) + " | vy (cm/s) " + " ".join(f"{c * 100:.0f}" for c in vc),
                      flush=True)
            return
        if self.x_sew is None:
            self.x_sew, self.t_sew = s.x.copy(), s.t
            self.w0 = (s.x.copy(), s.t)
            return
        x0, t0 = self.w0
        T = s.t - t0
        if T < self.opt.eq_window * (1 - 1e-9):
            return
        sel = free & self.live
        a, b = x0[sel], s.x[sel]
        d = b - a
        tot = np.sqrt((d * d).sum(1)) / T
        dm = d - (self.m[sel] @ d) / self.m[sel].sum()
        trans = np.sqrt((dm * dm).sum(1)) / T
        dr = b - rigid_fit(a, b, self.m[sel])
        rig = np.sqrt((dr * dr).sum(1)) / T
        c0, c1 = self.centre(x0), self.centre(s.x)
        q = self.opt.eq_quantile
        row = (s.t, float(np.linalg.norm(c1 - c0) / T), (c1 - c0)[1] / T, q99(tot, q), q99(trans, q), q99(rig, q),
               float(tot.max()), c1[1])
        self.rows.append(row)
        print(f"t {row[0]:.3f} centre {row[1] * 100:6.2f} (vy {row[2] * 100:6.2f}) cm/s | q99 tot {row[3] * 100:6.2f} "
              f"trans {row[4] * 100:6.2f} rigid {row[5] * 100:6.2f} max {row[6] * 100:6.1f} cm/s | cy {row[7]:.3f}",
              flush=True)
        self.w0 = (s.x.copy(), s.t)


def extent(tr: Travel, x) -> str:
    y = x[tr.live, 1]
    c = tr.centre(x)
    return f"centre ({c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}) m, y {y.min():.3f}-{y.max():.3f} m"


def pieces(model, tr: Travel, x_start, x_end) -> None:
    """Per piece: its height range, its centre's height and distance from the vertical axis, at
    the start, at sew end and at the end."""
    pid = model.piece_id.reshape(-1)
    for k, p in enumerate(model.pieces):
        s = tr.live & (pid == k)
        cols = []
        for name, x in (("start", x_start), ("sewn", tr.x_sew), ("end", x_end)):
            if x is None:
                continue
            y, r = x[s, 1], np.hypot(x[s, 0], x[s, 2])
            w = tr.m[s] / tr.m[s].sum()
            cols.append(f"{name} y {y.min():.2f}-{y.max():.2f} c {w @ y:.3f} r {w @ r:.2f}")
        print(f"  {p.name:18s} {tr.m[s].sum() * 1e3:6.1f} g | " + " | ".join(cols))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("design")
    ap.add_argument("--cap", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path("/tmp/travel_trace"))
    ap.add_argument("--body", default=str(GARMENTCODE_BODY), help="a body file, or 'default' (the mannequin)")
    ap.add_argument("--sew-only", action="store_true", help="stop once sewing ends")
    ap.add_argument("--set", nargs="*", default=[], help="SimOptions overrides name=value")
    a = ap.parse_args()
    simmod.warm_up()  # compiled (or loaded) before the run: the CPU cap counts the run only
    opt = sim_options(a.set, **(dict(drape_time_max=1e-4, drape_time_min=0.0) if a.sew_only else {}))
    model, body = prepare(find(a.design), AssembleOptions() if a.body == "default" else AssembleOptions(body=a.body))
    tr = Travel(model, opt)
    x_start = model.state().x.copy()
    r = run_hooked(model, body, opt, a.cap, lambda integ, state, st: tr.chunk(state, integ.free, st.gap_max))
    print("start:", extent(tr, x_start))
    if tr.x_sew is not None:
        print("sewn: ", extent(tr, tr.x_sew), f"at t {tr.t_sew:.3f}")
        dd = np.sqrt(((r.x - tr.x_sew)[tr.live] ** 2).sum(1))
        print("end:  ", extent(tr, r.x), f"| from sewn: particles moved mean {dd.mean() * 100:.1f} "
              f"p95 {np.quantile(dd, 0.95) * 100:.1f} cm, centre {np.linalg.norm(tr.centre(r.x) - tr.centre(tr.x_sew)) * 100:.1f} cm")
    pieces(model, tr, x_start, r.x)
    rows = np.array(tr.rows) if tr.rows else np.zeros((0, 8))
    if len(rows):
        fail = rows[:, 3] >= opt.eq_speed
        print(f"drape windows {len(rows)}: q99 fails {int(fail.sum())}; of those pass with the translation out "
              f"{int((fail & (rows[:, 4] < opt.eq_speed)).sum())}, with the rigid motion out "
              f"{int((fail & (rows[:, 5] < opt.eq_speed)).sum())}; centre over 1 cm/s in "
              f"{int((rows[:, 1] >= opt.eq_speed).sum())}; centre path {np.sum(rows[:, 1] * opt.eq_window) * 100:.1f} cm")
    a.out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out / "travel.npz", rows=rows, x_start=x_start, x_sew=tr.x_sew if tr.x_sew is not None
                        else np.zeros((0, 3)), x=r.x, live=tr.live)


if __name__ == "__main__":
    main()
