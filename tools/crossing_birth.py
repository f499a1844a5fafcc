"""Where a piece's crossings of itself are born: fine snapshots over a window of simulated time, and for
every crossing (welded mesh, edge and triangle on the same piece) the snapshots before it formed.

    NUMBA_NUM_THREADS=1 python tools/crossing_birth.py tests/data/garmentcode/sampled/s011_dress_specification.json \
        --tmin 0.45 --tmax 0.9 --every 0.005 --piece ftorso

Prints per snapshot the seam gap, the largest speed and the same-piece crossings (new ones); then for
the first --show crossings to form: each snapshot's heights of the edge's two ends over the
triangle's plane and their distances to its nearest corner (in contact radii r), and, where an end
is a seam point (the outline band's corner, engine/bandcontact.py), its seam partner's height over
that plane. Read: a crossing whose particles never came within r (nearest corner >= 1.00) was not
the particle contact failing; a seam point whose partner lies beyond the layer (heights of opposite
sign to the edge's particle) is pulled through it by its seam. Not part of the package: a
developer's tool (issue 10's crossings; session 15 found s011's cause with it: engine/bandcontact.py).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def snapshots(pattern: Path, body: str, tmin: float, tmax: float, every: float):
    """(model, times, stages, positions (S, N, 3), info (t, gap mm, max speed) per progress report)."""
    import numpy as np
    from engine.assemble import AssembleOptions, prepare
    from engine.simulate import SimOptions, simulate
    opt = AssembleOptions(body=body, sim=SimOptions())
    model, body_ = prepare(pattern, opt)
    ts, stages, xs, info = [], [], [], []

    def progress(p):
        info.append((p.t, p.seam_gap_max_mm, p.max_speed))
        if p.t >= tmin and (not ts or p.t >= ts[-1] + every):
            ts.append(p.t)
            stages.append(p.stage)
            xs.append(p.x.copy())

    t0 = time.process_time()
    res = simulate(model, body_, opt.sim, progress=progress, progress_every_s=0.0, state=model.state(opt.seed),
                   out_of_time=lambda: f"--tmax {tmax}" if info and info[-1][0] >= tmax else "")
    print(f"{pattern.name}: {res.steps} steps to t = {res.sim_time:.3f} s, CPU {time.process_time() - t0:.1f} s")
    return model, np.array(ts), stages, np.array(xs), np.array(info)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pattern", type=Path)
    ap.add_argument("--body", default=str(ROOT / "tests/data/bodies/garmentcode_mean_all.obj"))
    ap.add_argument("--tmin", type=float, default=0.0, help="first snapshot at this simulated time, s")
    ap.add_argument("--tmax", type=float, default=1.0, help="stop at this simulated time, s")
    ap.add_argument("--every", type=float, default=0.005, help="s of simulated time between snapshots")
    ap.add_argument("--piece", default="", help="only pieces whose name contains this")
    ap.add_argument("--show", type=int, default=6, help="crossings to follow back")
    a = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    sys.path.insert(0, str(ROOT))
    import numpy as np
    from engine import kernels
    from engine.crossings import crossing_edges
    from engine.export import export_topology
    from engine.selfcontact import SelfContact
    model, T, stages, X, info = snapshots(a.pattern, a.body, a.tmin, a.tmax, a.every)
    r = SelfContact(model).r
    pid, names = model.piece_id.reshape(-1), [p.name for p in model.pieces]
    partner = dict(zip(model.pts.pair_a.tolist(), model.pts.pair_b.tolist()))
    partner.update({b: a_ for a_, b in partner.items()})
    xe = np.zeros((len(model.pts.uv), 3))
    kernels.embedded_positions(X[0], model.emb.idx, model.emb.w, xe)
    topo = export_topology(model, xe, "welded")
    vpiece = np.array([pid[g] if g >= 0 else model.pts.piece[e] for g, e in
                       zip(topo.vertex_particle, topo.vertex_embedded)])
    born: dict[tuple[int, int, int], int] = {}
    prev: set = set()
    for k, x in enumerate(X):
        kernels.embedded_positions(x, model.emb.idx, model.emb.w, xe)
        edges, hit = crossing_edges(topo.positions(x, xe), topo.faces)
        cur = {(int(edges[e, 0]), int(edges[e, 1]), int(hit[e])) for e in np.nonzero(hit >= 0)[0]
               if vpiece[edges[e, 0]] == vpiece[edges[e, 1]] == topo.face_piece[hit[e]]
               and a.piece in names[topo.face_piece[hit[e]]]}
        for c in cur - prev:
            born.setdefault(c, k)
        print(f"{T[k]:.3f} {stages[k]}  gap {np.interp(T[k], info[:, 0], info[:, 1]):6.2f} mm  "
              f"vmax {np.interp(T[k], info[:, 0], info[:, 2]):5.2f} m/s  same-piece {len(cur):4d}  new {len(cur - prev)}")
        prev = cur
    for (p, q, f), k0 in sorted(born.items(), key=lambda z: z[1])[:a.show]:
        tri = topo.faces[f]
        print(f"edge {p}-{q} x triangle {tri.tolist()} [{names[topo.face_piece[f]]}], formed by {T[k0]:.3f} s")
        for k in list(range(max(0, k0 - 6), min(len(T), k0 + 2))) + [len(T) - 1]:
            kernels.embedded_positions(X[k], model.emb.idx, model.emb.w, xe)
            P = topo.positions(X[k], xe)
            n = np.cross(P[tri[1]] - P[tri[0]], P[tri[2]] - P[tri[0]])
            n /= np.linalg.norm(n)
            hs = [float(np.dot(P[v] - P[tri[0]], n)) / r for v in (p, q)]
            near = [min(float(np.linalg.norm(P[v] - P[t])) for t in tri) / r for v in (p, q)]
            line = f"   {T[k]:.3f}  heights {hs[0]:+.2f} {hs[1]:+.2f} r  nearest corner {near[0]:.2f} {near[1]:.2f} r"
            for v in (p, q):
                e = int(topo.vertex_embedded[v])
                if topo.vertex_particle[v] < 0 and e in partner:
                    line += f"  seam point {e}: partner {float(np.dot(xe[partner[e]] - P[tri[0]], n)) / r:+.2f} r"
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
