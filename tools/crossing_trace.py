"""Where a garment's self-crossings come from: one assembly, snapshots on the way, each crossing classified.

    NUMBA_NUM_THREADS=1 python tools/crossing_trace.py trousers --cap 120
    NUMBA_NUM_THREADS=1 python tools/crossing_trace.py tests/data/garmentcode/sampled/s003_specification.json \
        --body tests/data/bodies/garmentcode_mean_all.obj --cap 120

Prints, for snapshots every --every s of simulated time, the welded mesh's self-crossings (the
metric) and the pieces mesh's crossings split into same-piece and different-piece pairs; at the
end every crossing of the welded mesh with the pieces of its edge and triangle, their fabric
(grid) distance on a shared piece, whether the triangle's particles are self-contact-excluded from
the edge's, the distance of the edge to the nearest seam line, and whether edge and triangle are
grid cells' (all corners particles) or the outline band's (a corner on an outline point: a
crossing the mesh may draw where no particle passed, engine/topology.py's SLIVER_REL), and whether
those outline points are hem points or bonding particles (seam). Not part
of the package: a developer's tool (issue 10's crossings).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _points_of(topo, model, verts):
    """Per mesh vertex: (piece, grid particle or -1) of its first point."""
    import numpy as np
    out = []
    for v in verts:
        g = int(topo.vertex_particle[v])
        if g >= 0:
            out.append((int(model.piece_id.reshape(-1)[g]), g))
        else:
            e = int(topo.vertex_embedded[v])
            out.append((int(model.pts.piece[e]), int(model.emb.idx[e][0])))
    return out


def _kind(topo, model, verts) -> str:
    """"grid" when every vertex is a particle, else "band" and which embedded points draw it: hem
    points (no force: their ties are engine/seams.py's HEM_RADIUS) or bonding particles (seam)."""
    emb = [int(topo.vertex_embedded[v]) for v in verts if topo.vertex_particle[v] < 0]
    if not emb:
        return "grid"
    seam = [bool(model.pts.seam[e] >= 0) if e >= 0 else True for e in emb]  # (-1: a welded pair's vertex)
    return "band(" + "+".join(sorted({"seam" if s else "hem" for s in seam})) + ")"


def classify(model, sc, x, xe, limit: int = 40) -> list[str]:
    """One line per crossing of the welded mesh (the first `limit`)."""
    import numpy as np
    from engine.crossings import crossing_edges
    from engine.export import export_topology
    from engine.selfcontact import _excluded
    topo = export_topology(model, xe, "welded")
    P = topo.positions(x, xe)
    edges, hit = crossing_edges(P, topo.faces)
    W = model.W
    names = [p.name for p in model.pieces]
    seam_pts = xe[model.pts.seam >= 0] if (model.pts.seam >= 0).any() else np.zeros((0, 3))
    lines = []
    for e in np.nonzero(hit >= 0)[0][:limit]:
        p, q = edges[e]
        tri = topo.faces[hit[e]]
        ep = _points_of(topo, model, (p, q))
        tp = _points_of(topo, model, tri)
        gdist, excl = [], []
        for pe, ge in ep:
            for pt, gt in tp:
                if pe == pt and ge >= 0 and gt >= 0:
                    gdist.append(max(abs(ge // W - gt // W), abs(ge % W - gt % W)))
                if ge >= 0 and gt >= 0:
                    excl.append(bool(_excluded(ge, gt, sc.ex_ptr, sc.ex_nbr)))
        kind = _kind(topo, model, [p, q]) + " edge x " + _kind(topo, model, tri) + " tri"
        mid = 0.5 * (P[p] + P[q])
        dseam = float(np.linalg.norm(seam_pts - mid, axis=1).min()) if len(seam_pts) else float("nan")
        lines.append(f"edge {p}-{q} [{'/'.join(sorted({names[a] for a, _ in ep}))}] x tri "
                     f"[{'/'.join(sorted({names[a] for a, _ in tp}))}]  grid dist {min(gdist) if gdist else '-'}  "
                     f"excluded {sum(excl)}/{len(excl)}  seam {dseam * 1e3:.1f} mm  {kind}  at {np.round(mid, 3)}")
    return lines


def summary(lines: list[str]) -> list[tuple[int, str]]:
    """classify's lines counted by (edge's pieces, triangle's pieces, kind, any pair excluded), most first."""
    import re
    from collections import Counter
    c: Counter = Counter()
    pat = re.compile(r"edge \S+ \[(.*?)\] x tri \[(.*?)\]  grid dist \S+  excluded (\d+)/\d+  seam \S+ mm  (.*?)  at")
    for line in lines:
        m = pat.match(line)
        if m:
            ep, tp, ex, kind = m.groups()
            side = re.compile(r"\b(left|right)_")
            c[f"{side.sub('', ep)} x {side.sub('', tp)}: {kind}, {'excluded' if int(ex) else 'not excluded'}"] += 1
    return [(n, k) for k, n in c.most_common()]


def counts(model, x, xe) -> tuple[int, int, int]:
    """(welded crossings, pieces-mesh crossings on the same piece, on different pieces)."""
    import numpy as np
    from engine.crossings import crossing_edges
    from engine.export import export_topology
    wt = export_topology(model, xe, "welded")
    _, wh = crossing_edges(wt.positions(x, xe), wt.faces)
    pt = export_topology(model, xe, "pieces")
    pe, ph = crossing_edges(pt.positions(x, xe), pt.faces)
    sel = ph >= 0
    vp = np.full(pt.n_vertices, -1)
    for v in range(pt.n_vertices):
        g = pt.vertex_particle[v]
        vp[v] = model.piece_id.reshape(-1)[g] if g >= 0 else model.pts.piece[pt.vertex_embedded[v]]
    same = int((vp[pe[sel, 0]] == pt.face_piece[ph[sel]]).sum())
    return int((wh >= 0).sum()), same, int(sel.sum()) - same


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pattern")
    ap.add_argument("--body", default="default")
    ap.add_argument("--fit-body", action="store_true")
    ap.add_argument("--cap", type=float, default=120.0, help="CPU-time cap of the simulation, s")
    ap.add_argument("--every", type=float, default=0.1, help="s of simulated time between snapshots")
    ap.add_argument("--no-self-collision", action="store_true")
    ap.add_argument("--reach", type=float, help="self-contact exclusion reach, cells (an experiment)")
    ap.add_argument("--tmax", type=float, help="stop at this simulated time, s (capped runs compare)")
    ap.add_argument("--zone-slope", type=float, help="the seam zone's SEAM_FOLD_SLOPE (default 0: off; 0.1736 = sin 10 deg: as built, ZONE_SLOPE; an experiment)")
    ap.add_argument("--fold-gap", type=float, help="the fold guard's gap, cells (SimOptions.fold_guard; default 0: off)")
    ap.add_argument("--band", action="store_true", help="the outline band in the self-contact (self_contact_band)")
    ap.add_argument("--band-sew", action="store_true", help="with --band: only while sewing (self_contact_band_sew_only)")
    ap.add_argument("--band-velocity", action="store_true", help="with --band: velocity only (bandcontact.BAND_PUSH off)")
    ap.add_argument("--save", type=Path, help="write the final state here (npz: x, xe)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a SimOptions field for this run (engine.options.parse_setting), repeatable")
    a = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    sys.path.insert(0, str(ROOT))
    import numpy as np
    from engine import kernels
    from engine.assemble import AssembleOptions, prepare
    from engine.selfcontact import SelfContact
    from engine.simulate import SimOptions, simulate
    from bench.realpatterns import CpuCap
    if a.reach is not None:
        import engine.selfcontact
        engine.selfcontact.EXCLUDE_REACH = a.reach
    if a.band_velocity:
        import engine.bandcontact
        engine.bandcontact.BAND_PUSH = False
    if a.zone_slope is not None:
        import engine.selfcontact
        engine.selfcontact.SEAM_FOLD_SLOPE = a.zone_slope
    opt = AssembleOptions(body=a.body, fit_body=a.fit_body, sim=SimOptions(self_collision=not a.no_self_collision,
                                                                             self_contact_band=a.band,
                                                                             self_contact_band_sew_only=a.band_sew,
                                                                             fold_guard=a.fold_gap or 0.0))
    if a.set:
        import dataclasses
        from engine.options import parse_setting
        opt = dataclasses.replace(opt, sim=dataclasses.replace(opt.sim, **dict(parse_setting(s) for s in a.set)))
    model, body = prepare(Path(a.pattern), opt)
    snaps: list[tuple[float, str, np.ndarray]] = []

    now = [0.0]

    def progress(p):
        now[0] = p.t
        if not snaps or p.t >= snaps[-1][0] + a.every:
            snaps.append((p.t, p.stage, p.x.copy()))

    cap = CpuCap(a.cap)

    def out_of_time() -> str:
        return f"--tmax {a.tmax} s" if a.tmax is not None and now[0] >= a.tmax else cap()

    t0 = time.process_time()
    res = simulate(model, body, opt.sim, progress=progress, progress_every_s=0.0, state=model.state(opt.seed),
                   out_of_time=out_of_time)
    print(f"{a.pattern}: {res.steps} steps, t = {res.sim_time:.3f} s, {res.stop_reason}, sew end {res.sew_end} "
          f"at {res.sew_time:.3f} s, CPU {time.process_time() - t0:.1f} s, N live {int((model.inv_mass > 0).sum())}")
    snaps.append((res.sim_time, "end", res.x.copy()))
    xe = np.zeros((len(model.pts.uv), 3))
    print("t      stage  welded  pieces-same  pieces-diff")
    for t, stage, x in snaps:
        kernels.embedded_positions(x, model.emb.idx, model.emb.w, xe)
        w, s, d = counts(model, x, xe)
        print(f"{t:6.3f} {stage:5s} {w:7d} {s:12d} {d:12d}")
    sc = SelfContact(model)
    kernels.embedded_positions(res.x, model.emb.idx, model.emb.w, xe)
    if a.save:
        np.savez(a.save, x=res.x, xe=xe)
    lines = classify(model, sc, res.x, xe, limit=100000)
    for line in lines[:40]:
        print(line)
    print("by kind (pieces without left_/right_; excluded: some particle pair of edge and triangle is):")
    for n, key in summary(lines):
        print(f"{n:5d}  {key}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
