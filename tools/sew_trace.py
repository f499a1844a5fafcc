"""What keeps a sew open: every --every s of sewing, the seams with the widest gaps, their pulls and pieces.

    python tools/sew_trace.py DESIGN [--cap CPU_S] [--every S] [--set name=value ...] [--out DIR]

DESIGN: a file, or a design name prefix under tests/data/garmentcode/sampled (or tests/data/garmentcode).
Runs the design as the corpus does (GarmentCode's mean body). Each report line: t, the largest gap,
open pairs, routed pairs, and for the --top widest seams: name, max gap (mm), how much it closed
since the last report, its open pairs' pull cap / strain cap (max), and the share of its open pairs'
bonding particles in contact with the body. With --out: DIR/x.npz, the start and end positions and
one snapshot per report, to see where the pieces went.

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

from bench.realpatterns import GARMENTCODE_BODY  # noqa: E402
from tools.drape_trace import find, run_hooked, sim_options  # noqa: E402
from engine.assemble import AssembleOptions, prepare  # noqa: E402


class SewTrace:
    def __init__(self, model, every: float, top: int):
        self.model, self.every, self.top = model, every, top
        self.next_t = 0.0
        self.prev = None
        self.integ = None
        self.snaps, self.snap_t = [], []

    def chunk(self, s) -> None:
        if s.t + 1e-12 < self.next_t:
            return
        self.next_t = s.t + self.every
        self.snaps.append(s.x.astype(np.float32))
        self.snap_t.append(s.t)
        integ, pts, names = self.integ, self.model.pts, self.model.seam_names
        xe = integ.embedded(s)
        gap = np.sqrt(((xe[pts.pair_a] - xe[pts.pair_b]) ** 2).sum(1))
        S = len(names)
        open_ = s.welded == 0
        gmax = np.zeros(S)
        np.maximum.at(gmax, pts.pair_seam, gap)
        frac = integ.cap / np.maximum(integ.seams.cap_max, 1e-30)
        fmax = np.zeros(S)
        np.maximum.at(fmax, pts.pair_seam[open_], frac[open_])
        contact = integ.contact.astype(bool)
        # a bonding point is "in contact" where any of its tie particles is
        idx = self.model.emb.idx
        ca = (contact[np.maximum(idx[pts.pair_a], 0)] & (idx[pts.pair_a] >= 0)).any(1)
        cb = (contact[np.maximum(idx[pts.pair_b], 0)] & (idx[pts.pair_b] >= 0)).any(1)
        inc = np.bincount(pts.pair_seam[open_], weights=(ca | cb)[open_], minlength=S)
        nop = np.bincount(pts.pair_seam[open_], minlength=S)
        order = np.argsort(gmax)[::-1][:self.top]
        parts = []
        for k in order:
            if gmax[k] < 1e-3:
                break
            d = "" if self.prev is None else f" d{(gmax[k] - self.prev[k]) * 1e3:+.0f}"
            parts.append(f"{names[k]} {gmax[k] * 1e3:.0f}{d} mm open {nop[k]} cap {fmax[k]:.2f} "
                         f"body {inc[k] / max(nop[k], 1):.2f}")
        self.prev = gmax
        print(f"{s.stage} t {s.t:.3f} gap {gap.max() * 1e3:6.1f} mm open {int(open_.sum())}/{len(open_)} "
              f"routed {int(integ.routed.sum())} | " + " ; ".join(parts), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("design")
    ap.add_argument("--cap", type=float, default=60.0)
    ap.add_argument("--every", type=float, default=0.1)
    ap.add_argument("--top", type=int, default=4)
    ap.add_argument("--drape", action="store_true", help="go on reporting while draping")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--body", default=str(GARMENTCODE_BODY))
    ap.add_argument("--set", nargs="*", default=[], help="SimOptions overrides name=value")
    a = ap.parse_args()
    opt = sim_options(a.set)
    model, body = prepare(find(a.design), AssembleOptions(body=a.body))
    tr = SewTrace(model, a.every, a.top)
    x0 = model.state().x.copy()

    def chunk(integ, state, st):
        tr.integ = integ
        if state.stage == "sew" or a.drape:
            tr.chunk(state)

    r = run_hooked(model, body, opt, a.cap, chunk)
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(a.out / "x.npz", x=r.x, x0=x0, snaps=np.array(tr.snaps), snap_t=np.array(tr.snap_t), pid=model.piece_id.reshape(-1),
                            names=np.array([p.name for p in model.pieces]))


if __name__ == "__main__":
    main()
