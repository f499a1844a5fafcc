"""One garment mesh: the two sides of every closed seam share their vertices (welded).

engine.export builds one mesh per piece (`pieces` topology). A welded topology zips each chosen
seam: along the seam both sides' mesh boundaries are chains of vertices, and each vertex gets a
seam parameter t in [0, 1] (t = n / (N_s - 1) at bonding particle n, linear in the rest chord
length between bonding particles, so the parameter is the one the bonding pairs sew together).
- Vertices of the two sides at the same t (within MATCH_TOL of the smaller cell, mutual nearest)
  become one vertex. In the usual case these are exactly the bonding pairs.
- A vertex of one side with no partner on the other (a seam along a grid line with bonding
  spacing R != b: the mesh boundary there is the cells' edges, whose grid particles are not
  bonding particles) is given one: a new vertex on the other side's boundary edge at that t,
  the edge's face split there (ear clipping in the piece plane keeps the faces' orientation and
  avoids zero-area triangles). The seam ends (t = 0, 1) always have a vertex on both sides.
- Corners where several seams meet (an armpit) merge every vertex there (union-find).
A welded vertex is the average of its members (each a grid particle, an embedded point, or the
interpolation of two on a split edge), so a sewn pair is drawn at its midpoint; colours and
strain average the same way. Faces that collapse (two corners in one vertex: a dart's tip) are
dropped, and so are duplicates. A pattern whose pieces' outsides disagree across a seam gives a
manifold mesh whose face orientation flips there (it is the pattern's: the GLB material is
double-sided).

UVs: the meshes carry positions, normals and colours, no texture coordinates. Welded is one
primitive with shared seam vertices. A per-piece UV (the pattern plane) would give a seam vertex
two UVs, which glTF cannot hold on one vertex: whoever needs UVs takes the `pieces` export, whose
seam vertices are separate.
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
import shapely

MATCH_TOL = 0.05  # of the smaller cell: chain vertices this close along the seam are one vertex
CLOSED_GAP = 0.25  # of the smaller cell: a seam is welded when its widest pair gap is within this

def closed_seams(model, xe: np.ndarray, frac: float = CLOSED_GAP) -> tuple[int, ...]:
    """Seams whose every bonding pair is within frac x (smaller cell) at embedded positions xe."""
    pts = model.pts
    if not len(pts.pair_a):
        return ()
    xe = np.asarray(xe, dtype=np.float64).reshape(-1, 3)
    gap = np.linalg.norm(xe[pts.pair_a] - xe[pts.pair_b], axis=1)
    worst = np.zeros(len(model.seam_names))
    np.maximum.at(worst, pts.pair_seam, gap)
    out = []
    for s, (a, b) in enumerate(model.seam_pieces):
        if (pts.pair_seam == s).any() and worst[s] <= frac * min(model.pieces[a].grid.cell, model.pieces[b].grid.cell):
            out.append(s)
    return tuple(out)


def welded_topology(model, seams: Optional[Sequence[int]] = None):
    """The MeshTopology with the given seams (default: all) welded; built once per model and seam set
    (kept on the Model: Model.welded_topology)."""
    return model.welded_topology(range(len(model.seam_names)) if seams is None else seams)


# ------------------------------------------------------------------------------------------------
# seam chains


def _rest_uv(model, topo, emb_uv: np.ndarray) -> np.ndarray:
    """Rest position in its piece plane of every vertex of a (pieces) topology."""
    uv = np.empty((topo.n_vertices, 2))
    vp, ve = topo.vertex_particle, topo.vertex_embedded
    uv[vp >= 0] = model.uv.reshape(-1, 2)[vp[vp >= 0]]
    uv[ve >= 0] = emb_uv[ve[ve >= 0]]
    return uv


def _edge_keys(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(low, high, face) of every face edge, three per face."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return e.min(axis=1), e.max(axis=1), np.tile(np.arange(len(faces)), 3)


def _boundary(faces: np.ndarray) -> dict[tuple[int, int], int]:
    """Edges (low, high) used by exactly one face, with that face's index."""
    lo, hi, fid = _edge_keys(faces)
    key = lo * (int(faces.max()) + 1) + hi
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    one = cnt[inv] == 1
    return {(int(a), int(b)): int(f) for a, b, f in zip(lo[one], hi[one], fid[one])}


class _Ring:
    """A piece's outline loop (rest chords between its embedded points) and where its mesh
    boundary vertices lie along it (chord length from the loop's start)."""

    def __init__(self, model, p: int, uv: np.ndarray, emb_uv: np.ndarray, bverts: np.ndarray):
        self.emb_uv = emb_uv
        loop = np.asarray(model.pieces[p].loop, dtype=np.int64)
        self.ok = len(loop) >= 3 and len(bverts) > 0
        if not self.ok:
            return
        ring_xy = self.emb_uv[loop]
        self.ring = shapely.LineString(np.vstack([ring_xy, ring_xy[:1]]))
        self.P = self.ring.length
        self.bverts = bverts
        self.cv = shapely.line_locate_point(self.ring, shapely.points(uv[bverts]))

    def t_of(self, bond: np.ndarray) -> np.ndarray:
        """Seam parameter of every boundary vertex for the side whose bonding particles (in seam
        order) are `bond`: linear in chord length between them, extrapolated past the ends."""
        P = self.P
        cb = shapely.line_locate_point(self.ring, shapely.points(self.emb_uv[bond]))
        n = len(bond)
        d = 1.0 if ((cb[1] - cb[0]) % P) < P / 2 else -1.0
        ub = np.mod(d * (cb - cb[0]), P)
        if n > 2 and ub[-1] < ub[-2]:  # a seam all around the outline: its end is its start
            ub[-1] += P
        ub = np.maximum.accumulate(ub)
        mid = ub[-1] / 2
        u = np.mod(d * (self.cv - cb[0]) - mid + P / 2, P) - P / 2 + mid
        tb = np.arange(n) / (n - 1)
        t = np.interp(u, ub, tb)
        lo, hi = u < ub[0], u > ub[-1]
        t[lo] = (u[lo] - ub[0]) * (tb[1] - tb[0]) / max(ub[1] - ub[0], 1e-12)
        t[hi] = 1.0 + (u[hi] - ub[-1]) * (tb[-1] - tb[-2]) / max(ub[-1] - ub[-2], 1e-12)
        return t


def _chain(model, s: int, side: int, ring: _Ring, bset: dict, tol_t: float
           ) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """(vertices, t) of a piece's mesh boundary along one side of seam s, from the last vertex at
    or before t = 0 to the first at or after t = 1; None if the boundary there is not one chain."""
    pts = model.pts
    sel = pts.side_points(s, side)
    if len(sel) < 2 or not ring.ok:
        return None
    t = ring.t_of(sel)
    o = np.argsort(t, kind="stable")
    vs, ts = ring.bverts[o], t[o]
    i0 = np.nonzero(ts <= tol_t)[0]
    i1 = np.nonzero(ts >= 1 - tol_t)[0]
    if not len(i0) or not len(i1):
        return None
    a, b = int(i0[-1]), int(i1[0])
    if b <= a:
        return None
    vs, ts = vs[a:b + 1], ts[a:b + 1]
    for u, w in zip(vs[:-1], vs[1:]):
        if (min(u, w), max(u, w)) not in bset:
            return None
    return vs, ts


def _match(ta: np.ndarray, tb: np.ndarray, tol: float) -> list[tuple[int, int]]:
    """Mutual-nearest pairs (i, j) with |ta[i] - tb[j]| <= tol (both sorted)."""
    if not len(ta) or not len(tb):
        return []
    ja = np.clip(np.searchsorted(tb, ta), 1, len(tb) - 1) if len(tb) > 1 else np.zeros(len(ta), int)
    na = np.where(np.abs(tb[ja - 1] - ta) <= np.abs(tb[ja] - ta), ja - 1, ja) if len(tb) > 1 else ja
    ib = np.clip(np.searchsorted(ta, tb), 1, len(ta) - 1) if len(ta) > 1 else np.zeros(len(tb), int)
    nb = np.where(np.abs(ta[ib - 1] - tb) <= np.abs(ta[ib] - tb), ib - 1, ib) if len(ta) > 1 else ib
    return [(i, int(j)) for i, j in enumerate(na) if nb[j] == i and abs(ta[i] - tb[j]) <= tol]


# ------------------------------------------------------------------------------------------------
# the weld


class _Slots:
    """Vertices of the welded mesh before merging: the pieces' vertices, then new split vertices."""

    def __init__(self, n: int):
        self.n0 = n
        self.split: dict[tuple[int, int], list[list]] = {}  # edge (lo, hi) -> [[lam, slot], ...]
        self.mix: list[tuple[int, int, float]] = []  # (slot, lo, lam) of every new slot
        self.pairs: list[tuple[int, int]] = []

    def on_edge(self, u: int, w: int, lam_uw: float, tol: float) -> int:
        """The slot at fraction lam_uw along u -> w (a new one unless one is within tol)."""
        lo, hi = (u, w) if u < w else (w, u)
        lam = lam_uw if u < w else 1.0 - lam_uw
        lst = self.split.setdefault((lo, hi), [])
        for item in lst:
            if abs(item[0] - lam) <= tol:
                return item[1]
        slot = self.n0 + len(self.mix)
        self.mix.append((slot, lo, lam))
        lst.append([lam, slot])
        return slot

    def at(self, vs: np.ndarray, ts: np.ndarray, t: float, tol_t: float) -> int:
        """The slot of chain (vs, ts) at parameter t: its vertex within tol_t of t, else a split."""
        k = int(np.clip(np.searchsorted(ts, t), 1, len(ts) - 1))
        t0, t1 = ts[k - 1], ts[k]
        if abs(t - t0) <= tol_t and abs(t - t0) <= abs(t1 - t):
            return int(vs[k - 1])
        if abs(t1 - t) <= tol_t:
            return int(vs[k])
        lam = float(np.clip((t - t0) / (t1 - t0), 0.0, 1.0)) if t1 > t0 else 0.0
        return self.on_edge(int(vs[k - 1]), int(vs[k]), lam, 1e-9)


def _zip_seam(model, s: int, chains: list, slots: _Slots) -> None:
    """Pairs of slots (one per side) along seam s: mutual-nearest vertices, every other vertex with
    the other side's vertex within tolerance or a split there, and both ends."""
    (va, ta), (vb, tb) = chains
    pa, pb = model.seam_pieces[s]
    b = min(model.pieces[pa].grid.cell, model.pieces[pb].grid.cell)
    ls = float(model.pts.seam_ls[s])
    tol = MATCH_TOL * b / max(ls, 1e-12)
    ina = (ta >= -tol) & (ta <= 1 + tol)
    inb = (tb >= -tol) & (tb <= 1 + tol)
    ia, ib = np.nonzero(ina)[0], np.nonzero(inb)[0]
    matched = _match(ta[ia], tb[ib], tol)
    done_a, done_b = set(), set()
    for i, j in matched:
        slots.pairs.append((int(va[ia[i]]), int(vb[ib[j]])))
        done_a.add(i)
        done_b.add(j)
    for i in range(len(ia)):
        if i not in done_a:
            t = float(np.clip(ta[ia[i]], 0, 1))
            slots.pairs.append((int(va[ia[i]]), slots.at(vb, tb, t, tol)))
    for j in range(len(ib)):
        if j not in done_b:
            t = float(np.clip(tb[ib[j]], 0, 1))
            slots.pairs.append((slots.at(va, ta, t, tol), int(vb[ib[j]])))
    for t in (0.0, 1.0):  # the seam's ends on both sides
        slots.pairs.append((slots.at(va, ta, t, tol), slots.at(vb, tb, t, tol)))


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))


def _ear_clip(poly: list[int], xy: dict[int, np.ndarray]) -> list[tuple[int, int, int]]:
    """Triangles of a convex polygon (counter-clockwise, collinear points allowed), none degenerate.
    An ear is valid when no other vertex lies in it or on its chord; the widest valid ear goes first."""
    idx = list(poly)
    out = []
    while len(idx) >= 3:
        best, area_best = None, 0.0
        for k in range(len(idx)):
            a, c, d = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            area = _cross(xy[a], xy[c], xy[d])
            if area <= area_best:
                continue
            eps = 1e-9 * area
            inside = any(_cross(xy[a], xy[c], xy[q]) >= -eps and _cross(xy[c], xy[d], xy[q]) >= -eps
                         and _cross(xy[d], xy[a], xy[q]) >= -eps for q in idx if q not in (a, c, d))
            if not inside:
                best, area_best = k, area
        if best is None:
            break
        k = best
        out.append((idx[k - 1], idx[k], idx[(k + 1) % len(idx)]))
        idx.pop(k)
    return out


def _split_faces(topo, slots: _Slots, uv_slot: np.ndarray, bound: dict) -> tuple[np.ndarray, np.ndarray, int]:
    """Faces with every split vertex in place (faces whose edges were split are re-triangulated).
    Order kept: cell faces (re-triangulated ones after them), then band faces; returns the count
    of the first kind."""
    F = topo.faces
    touched = {bound[e] for e in slots.split}  # split edges are boundary edges: one face each
    keep = np.ones(len(F), dtype=bool)
    new = {True: ([], []), False: ([], [])}  # from a cell face?
    for f in sorted(touched):
        keep[f] = False
        poly = []
        for k in range(3):
            u, w = int(F[f, k]), int(F[f, (k + 1) % 3])
            poly.append(u)
            lst = slots.split.get((min(u, w), max(u, w)), [])
            poly += [sl for _, sl in sorted((lam if u < w else 1 - lam, sl) for lam, sl in lst)]
        tris = _ear_clip(poly, {v: uv_slot[v] for v in poly})
        tgt = new[f < topo.n_cell_faces]
        tgt[0].extend(tris)
        tgt[1].extend([int(topo.face_piece[f])] * len(tris))
    cell = np.arange(len(F)) < topo.n_cell_faces
    as_f = lambda x: np.asarray(x, dtype=np.int64).reshape(-1, 3)  # noqa: E731
    as_p = lambda x: np.asarray(x, dtype=np.int64)  # noqa: E731
    faces = np.concatenate([F[keep & cell], as_f(new[True][0]), F[keep & ~cell], as_f(new[False][0])])
    fp = np.concatenate([topo.face_piece[keep & cell], as_p(new[True][1]), topo.face_piece[keep & ~cell],
                         as_p(new[False][1])])
    return faces, fp, int((keep & cell).sum()) + len(new[True][0])


def _zip_all(model, topo, seams: Sequence[int], uv: np.ndarray, emb_uv: np.ndarray, bound: dict,
             warnings: list[str]) -> tuple[_Slots, list[int]]:
    """Slot pairs of every seam that has one boundary chain on both sides; the seams zipped."""
    slots = _Slots(topo.n_vertices)
    bsets: dict[int, dict] = {}
    for e, f in bound.items():
        bsets.setdefault(int(topo.face_piece[f]), {})[e] = f
    rings: dict[int, _Ring] = {}
    zipped = []
    for s in seams:
        chains = []
        for side, p in enumerate(model.seam_pieces[s]):
            bset = bsets.get(int(p), {})
            if p not in rings:
                bverts = np.unique(np.array(list(bset.keys()), dtype=np.int64).reshape(-1))
                rings[p] = _Ring(model, p, uv, emb_uv, bverts)
            tol_t = MATCH_TOL * model.pieces[p].grid.cell / max(float(model.pts.seam_ls[s]), 1e-12)
            c = _chain(model, s, side, rings[p], bset, tol_t)
            if c is None:
                break
            chains.append(c)
        if len(chains) < 2:
            warnings.append(f"seam {model.seam_names[s]!r}: its mesh boundary is not one chain on both sides; "
                            f"left unwelded")
            continue
        _zip_seam(model, s, chains, slots)
        zipped.append(int(s))
    return slots, zipped


def _roots(n: int, pairs: list[tuple[int, int]]) -> np.ndarray:
    """Union-find: the smallest member of every slot's group."""
    par = np.arange(n)

    def find(i: int) -> int:
        while par[i] != i:
            par[i] = par[par[i]]
            i = par[i]
        return i

    for a, b in pairs:
        ra, rb = find(a), find(b)
        if ra != rb:
            par[max(ra, rb)] = min(ra, rb)
    return np.array([find(i) for i in range(n)], dtype=np.int64)


def _group_terms(topo, slots: _Slots, hi_of: dict, root: np.ndarray, used: np.ndarray, N: int):
    """Per (group, point): the weight of the point in the group's vertex (the mean of its used
    members, each a point or the interpolation of two); (gp (T, 2), weights (T,))."""
    vpt = np.where(topo.vertex_particle >= 0, topo.vertex_particle, N + topo.vertex_embedded)
    ts_, tp_, tw_ = [np.arange(slots.n0)], [vpt], [np.ones(slots.n0)]
    for sl, lo, lam in slots.mix:
        ts_.append(np.array([sl, sl]))
        tp_.append(np.array([vpt[lo], vpt[hi_of[sl]]]))
        tw_.append(np.array([1 - lam, lam]))
    ts, tp, tw = np.concatenate(ts_), np.concatenate(tp_), np.concatenate(tw_)
    members = np.bincount(root[used], minlength=len(root))
    ok = used[ts]
    g_of, pt, w = root[ts][ok], tp[ok], (tw / np.maximum(members[root[ts]], 1))[ok]
    npt = int(tp.max()) + 1 if len(tp) else 1
    uk, inv = np.unique(g_of * npt + pt, return_inverse=True)
    return np.stack([uk // npt, uk % npt], axis=1), np.bincount(inv.reshape(-1), weights=w, minlength=len(uk))


def _clean_faces(F: np.ndarray) -> np.ndarray:
    """Faces that did not collapse (three distinct vertices) and are not repeats."""
    good = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    Fs = np.sort(F, axis=1)
    nv = int(F.max()) + 2 if len(F) else 1
    _, first = np.unique((Fs[:, 0] * nv + Fs[:, 1]) * nv + Fs[:, 2], return_index=True)
    uniq = np.zeros(len(F), dtype=bool)
    uniq[first] = True
    return good & uniq


def weld(model, topo, seams: Sequence[int]):
    """A new MeshTopology from the pieces topology `topo` with the listed seams zipped."""
    from .topology import MeshTopology, _rest_uv_embedded
    N = model.H * model.W
    warnings: list[str] = list(topo.warnings)
    emb_uv = _rest_uv_embedded(model)
    uv = _rest_uv(model, topo, emb_uv)
    bound = _boundary(topo.faces)  # a piece's vertices are its own: no edge is shared by two pieces
    slots, zipped = _zip_all(model, topo, seams, uv, emb_uv, bound, warnings)
    # rest positions of all slots (new ones on their edge), then the faces with splits in place
    n_slot = slots.n0 + len(slots.mix)
    uv_slot = np.zeros((n_slot, 2))
    uv_slot[:slots.n0] = uv
    hi_of = {sl: hi for (lo, hi), lst in slots.split.items() for _, sl in lst}
    for sl, lo, lam in slots.mix:
        uv_slot[sl] = (1 - lam) * uv[lo] + lam * uv[hi_of[sl]]
    faces, face_piece, n_cell = _split_faces(topo, slots, uv_slot, bound)
    root = _roots(n_slot, slots.pairs)
    used = np.zeros(n_slot, dtype=bool)  # a split vertex on an edge no face kept is left out
    used[faces.reshape(-1)] = True
    gp, wsum = _group_terms(topo, slots, hi_of, root, used, N)
    # vertices: one per used group, ordered by their first point (particles first, as in `pieces`)
    groups = np.unique(root[used])
    primary = np.full(n_slot, np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(primary, gp[:, 0], gp[:, 1])
    groups = groups[np.lexsort((groups, primary[groups]))]
    vid = np.full(n_slot, -1, dtype=np.int64)
    vid[groups] = np.arange(len(groups))
    F = vid[root[faces]]
    keepf = _clean_faces(F)
    n_cell = int(keepf[:n_cell].sum())
    F, face_piece = F[keepf], face_piece[keepf]
    prim = primary[groups]
    gv = vid[gp[:, 0]]
    mixed = np.bincount(gv, minlength=len(groups))[gv] > 1
    pv = np.full(N, -1, dtype=np.int64)  # where every point is drawn (-1: nowhere)
    ev = np.full(len(model.pts.uv), -1, dtype=np.int64)
    okp, oke = topo.particle_vertex >= 0, topo.embedded_vertex >= 0
    pv[okp] = vid[root[topo.particle_vertex[okp]]]
    ev[oke] = vid[root[topo.embedded_vertex[oke]]]
    return MeshTopology(faces=F, face_piece=face_piece, vertex_particle=np.where(prim < N, prim, -1),
                        vertex_embedded=np.where(prim >= N, prim - N, -1), particle_vertex=pv,
                        embedded_vertex=ev, n_cell_faces=n_cell, n_band_faces=len(F) - n_cell, warnings=warnings,
                        mix_vertex=gv[mixed], mix_point=gp[:, 1][mixed], mix_weight=wsum[mixed],
                        welded_seams=tuple(zipped), welded_slots=int(n_slot - len(groups)))
