"""Untangling: cloth that has already passed through cloth is moved back (intersection contour minimization).

Why: self-contact (engine.selfcontact) keeps two layers apart only while they are on the right side
of each other; once a fold has passed through another layer (while sewing: a seam's fin between
excluded particles, a neckline rolling over itself), the same repulsion holds it on the wrong side,
and nothing in the step undoes an intersection. GarmentCode's designs that close every seam but fail
on self_crossings (engine.crossings) are such folds.

The method: Volino & Magnenat-Thalmann 2006, "Resolving surface collisions through intersection
contour minimization" (ICM). Two surfaces that intersect do so along a contour; every mesh edge that
crosses a triangle of the other surface is one point of it. The gradient of the contour's length with
respect to moving the edge relative to the triangle is, for the edge E crossing the triangle of unit
normal N, summed over the faces i adjacent to the edge (unit normal N_i):

    G = sum_i  R_i - 2 (E . R_i) / (E . N) N,     R_i = unit(N x N_i), pointing into face i

(R_i is the direction of the contour inside face i). Moving the edge's two vertices by +d G/|G|
and the triangle's three by -d G/|G| shortens the contour; repeated, the intersection shrinks to
nothing and the surfaces come apart with no knowledge of which side was "right" (no history).
Here d = step x the grid's cell (SimOptions.untangle_step), the passes repeat up to
SimOptions.untangle_iters times after every chunk of steps, each re-detecting the intersections, and
stop as soon as none is left. Displacements only (velocities are kept): a position correction.

The mesh: the grid cells of every piece (two triangles per cell, engine.topology's cell faces, all
corners particles); the outline band's triangles (corners on embedded points) are not moved here.
Detection is engine.crossings' exact test and grid broad phase, recording every crossing pair.
With SimOptions.untangle_band the exported mesh instead (band triangles too, closed seams welded; a
vertex's move spread over its particles by least norm, vertex_terms); with untangle_excluded off the
pairs the self-contact excludes are left alone.

Measured (session 15, GarmentCode's body, 60 s CPU cap, iters 20, step 0.05; README "Untangling"):
looking after every chunk, early crossings fall (s010 15 -> 3-9, s038 14 -> 7 at 1.9-2.3 s); every 4
chunks (the default) they do not (s010 37, s038 16 at 60 s), nor at the end (240 s cap: s010 38, s038
16; the default 14 and 14), and the bundled tube's seam never closes (its sides cross while
closing: 147,264 steps against 21,056); untangle_excluded off keeps the tube but is worse everywhere
(s010 33, s038 17, s027 38, s011 115); untangle_band blew up s010 and s038 while sewing. Local ICM also
stalls against a rigid layer (tests/test_untangle.py); the contour-global gradient (the paper's, summed
along each contour) and Baraff, Witkin & Kass 2003's flood-filled regions are the untried next steps.
So the option is off.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .exclusion import excluded
from .crossings import QUANTUM_M, _EXACT_SPAN, _bin_triangles, edge_hits, mesh_edges

HIT_CAP_PER_EDGE = 0.05  # the hit buffer's size / the mesh's edges (grown when a pass overflows)
CELL_FACTOR = 1.0  # the broad phase's grid cell / the mean edge (engine.crossings uses 2: a one-off count)
STALL_PASSES = 4  # a call stops after this many passes without a new lowest count (a stalled contour)
_NO_EDGES = np.zeros(0, np.int64)  # edge_hits' first-hit array, unused here (every hit kept)
REGULARIZE = 1.0  # the step is d |G| / sqrt(|G|^2 + REGULARIZE): small gradients move less (Chaos' form)


@njit(cache=True, nogil=True)
def quantize(X, faces, edges, P, tb, cell_factor):
    """P = X in quanta (engine.crossings), tb the triangles' boxes; returns (lo (3,), grid cell, dims (3,),
    whether every test is exact): the broad phase's grid, cell_factor x the mean edge (>= ~4 F cells)."""
    for v in range(X.shape[0]):
        for k in range(3):
            P[v, k] = np.int64(np.rint(X[v, k] / QUANTUM_M))
    lo = np.full(3, np.iinfo(np.int64).max, np.int64)
    hi = np.full(3, np.iinfo(np.int64).min, np.int64)
    text = 0
    for t in range(faces.shape[0]):
        for k in range(3):
            a, b, c = P[faces[t, 0], k], P[faces[t, 1], k], P[faces[t, 2], k]
            tb[t, k], tb[t, 3 + k] = min(a, min(b, c)), max(a, max(b, c))
            lo[k], hi[k] = min(lo[k], tb[t, k]), max(hi[k], tb[t, 3 + k])
            text = max(text, tb[t, 3 + k] - tb[t, k])
    esum, emax = 0.0, 0
    for e in range(edges.shape[0]):
        m = 0
        for k in range(3):
            m = max(m, abs(P[edges[e, 0], k] - P[edges[e, 1], k]))
        esum += m
        emax = max(emax, m)
    vol = 1.0
    for k in range(3):
        vol *= max(hi[k] - lo[k], 1)
    cell = max(cell_factor * esum / max(edges.shape[0], 1), 1.0, (vol / (4.0 * faces.shape[0])) ** (1.0 / 3.0))
    dims = np.empty(3, np.int64)
    for k in range(3):
        dims[k] = np.int64(max(hi[k] - lo[k], 1) // cell) + 1
    return lo, cell, dims, emax + text <= _EXACT_SPAN


@njit(cache=True, nogil=True, inline="always")
def _unit_normal(x, a, b, c):
    ux, uy, uz = x[b, 0] - x[a, 0], x[b, 1] - x[a, 1], x[b, 2] - x[a, 2]
    vx, vy, vz = x[c, 0] - x[a, 0], x[c, 1] - x[a, 1], x[c, 2] - x[a, 2]
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    n = np.sqrt(nx * nx + ny * ny + nz * nz)
    if n <= 0.0:
        return 0.0, 0.0, 0.0, False
    return nx / n, ny / n, nz / n, True


@njit(cache=True, nogil=True)
def icm_gradient(x, p, q, opp, a, b, c):
    """The contour-length gradient G (3,) of edge (p, q), its adjacent faces' third vertices opp (2,)
    (-1: none), crossing triangle (a, b, c) (module docstring); zeros where undefined."""
    g = np.zeros(3)
    nx, ny, nz, ok = _unit_normal(x, a, b, c)
    if not ok:
        return g
    ex, ey, ez = x[q, 0] - x[p, 0], x[q, 1] - x[p, 1], x[q, 2] - x[p, 2]
    en = ex * nx + ey * ny + ez * nz
    if abs(en) < 1e-12 * (abs(ex) + abs(ey) + abs(ez)) or en == 0.0:
        return g
    e2 = ex * ex + ey * ey + ez * ez
    for k in range(2):
        o = opp[k]
        if o < 0:
            continue
        mx, my, mz, ok2 = _unit_normal(x, p, q, o)
        if not ok2:
            continue
        rx, ry, rz = ny * mz - nz * my, nz * mx - nx * mz, nx * my - ny * mx  # N x N_i
        rn = np.sqrt(rx * rx + ry * ry + rz * rz)
        if rn <= 1e-12:
            continue
        rx, ry, rz = rx / rn, ry / rn, rz / rn
        # into face i: along the part of (o - p) square to the edge
        ox, oy, oz = x[o, 0] - x[p, 0], x[o, 1] - x[p, 1], x[o, 2] - x[p, 2]
        t = (ox * ex + oy * ey + oz * ez) / e2
        sx, sy, sz = ox - t * ex, oy - t * ey, oz - t * ez
        if rx * sx + ry * sy + rz * sz < 0.0:
            rx, ry, rz = -rx, -ry, -rz
        f = 2.0 * (ex * rx + ey * ry + ez * rz) / en
        g[0] += rx - f * nx
        g[1] += ry - f * ny
        g[2] += rz - f * nz
    return g


@njit(cache=True, nogil=True)
def depth_apply(X, im, edges, faces, hits, n, d, disp, x, inv_mass, ptr, pid, pw):
    """The shallow-end push of every hit of hits[:n]: the edge's end nearer the triangle's plane is
    taken as the one that went through and moved back across it (at most d, plus d / 4 beyond the
    plane), the triangle the other way, split by inverse mass; summed in disp, then added to x."""
    for k in range(n):
        e, t = hits[k, 0], hits[k, 1]
        p, q = edges[e, 0], edges[e, 1]
        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
        nx, ny, nz, ok = _unit_normal(X, a, b, c)
        if not ok:
            continue
        dp = (X[p, 0] - X[a, 0]) * nx + (X[p, 1] - X[a, 1]) * ny + (X[p, 2] - X[a, 2]) * nz
        dq = (X[q, 0] - X[a, 0]) * nx + (X[q, 1] - X[a, 1]) * ny + (X[q, 2] - X[a, 2]) * nz
        u, du = (p, dp) if abs(dp) < abs(dq) else (q, dq)
        wu = im[u]
        wt = (im[a] + im[b] + im[c]) / 3.0
        if wu + wt <= 0.0:
            continue
        m = min(abs(du) + 0.25 * d, d) * (-1.0 if du > 0.0 else 1.0)  # along N: u to the other side
        su, st = m * wu / (wu + wt), m * wt / (wu + wt)
        disp[u, 0] += su * nx
        disp[u, 1] += su * ny
        disp[u, 2] += su * nz
        for v_ in (a, b, c):
            disp[v_, 0] -= st * nx
            disp[v_, 1] -= st * ny
            disp[v_, 2] -= st * nz
    return _add(x, inv_mass, disp, ptr, pid, pw)


@njit(cache=True, nogil=True)
def _add(x, inv_mass, disp, ptr, pid, pw):
    """Each mesh vertex's displacement disp[v] onto its particles (vertex v = sum pw x[pid] over
    ptr[v]:ptr[v + 1]): the least-norm particle moves that give it, over the particles that move;
    disp zeroed. Returns how many vertices moved."""
    moved = 0
    for v in range(disp.shape[0]):
        if disp[v, 0] != 0.0 or disp[v, 1] != 0.0 or disp[v, 2] != 0.0:
            s2 = 0.0
            for k in range(ptr[v], ptr[v + 1]):
                if inv_mass[pid[k]] > 0.0:
                    s2 += pw[k] * pw[k]
            if s2 > 0.0:
                moved += 1
                for k in range(ptr[v], ptr[v + 1]):
                    g = pid[k]
                    if inv_mass[g] > 0.0:
                        f = pw[k] / s2
                        for i in range(3):
                            x[g, i] += f * disp[v, i]
            disp[v, 0] = 0.0
            disp[v, 1] = 0.0
            disp[v, 2] = 0.0
    return moved


@njit(cache=True, nogil=True)
def gather(x, ptr, pid, pw, out):
    """out[v] = sum pw x[pid] over ptr[v]:ptr[v + 1] (the mesh vertices' positions)."""
    for v in range(out.shape[0]):
        a0 = a1 = a2 = 0.0
        for k in range(ptr[v], ptr[v + 1]):
            g = pid[k]
            a0 += pw[k] * x[g, 0]
            a1 += pw[k] * x[g, 1]
            a2 += pw[k] * x[g, 2]
        out[v, 0] = a0
        out[v, 1] = a1
        out[v, 2] = a2


@njit(cache=True, nogil=True)
def icm_apply(X, im, edges, opp, faces, hits, n, d, disp, x, inv_mass, ptr, pid, pw, ex_ptr, ex_nbr):
    """One ICM displacement of every hit (edge, triangle) of hits[:n], d (m) the step: summed in
    disp (N, 3) (zeroed here) then added to x, so the result does not depend on the hits' order
    within a pass. Returns the number of particles moved."""
    for k in range(n):
        e, t = hits[k, 0], hits[k, 1]
        p, q = edges[e, 0], edges[e, 1]
        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
        if ex_ptr.shape[0] > 1 and (excluded(p, a, ex_ptr, ex_nbr) or excluded(q, a, ex_ptr, ex_nbr)):
            continue  # (SimOptions.untangle_excluded off: near each other in the fabric or across a seam)
        g = icm_gradient(X, p, q, opp[e], a, b, c)
        gl = np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
        if gl <= 0.0:
            continue
        s = d / np.sqrt(gl * gl + REGULARIZE)  # d |G| / sqrt(|G|^2 + eps) along G / |G|
        we = 0.5 * (im[p] + im[q])
        wt = (im[a] + im[b] + im[c]) / 3.0
        if we + wt <= 0.0:
            continue
        se, st = s * 2.0 * we / (we + wt), s * 2.0 * wt / (we + wt)  # the lighter side moves more
        for i in range(3):
            disp[p, i] += se * g[i]
            disp[q, i] += se * g[i]
            disp[a, i] -= st * g[i]
            disp[b, i] -= st * g[i]
            disp[c, i] -= st * g[i]
    return _add(x, inv_mass, disp, ptr, pid, pw)


@njit(cache=True, nogil=True)
def edge_opposites(edges, faces):
    """Per edge (low, high) the third vertices of its (at most two) faces, -1 where none; edges sorted."""
    opp = np.full((edges.shape[0], 2), -1, np.int64)
    n = edges.shape[0]
    for t in range(faces.shape[0]):
        for k in range(3):
            u, v, o = faces[t, k], faces[t, (k + 1) % 3], faces[t, (k + 2) % 3]
            lo_, hi_ = min(u, v), max(u, v)
            a, b = 0, n  # bisection on the sorted (low, high) list
            while a < b:
                m = (a + b) // 2
                if edges[m, 0] < lo_ or (edges[m, 0] == lo_ and edges[m, 1] < hi_):
                    a = m + 1
                else:
                    b = m
            if a < n and edges[a, 0] == lo_ and edges[a, 1] == hi_:
                if opp[a, 0] < 0:
                    opp[a, 0] = o
                elif opp[a, 1] < 0:
                    opp[a, 1] = o
    return opp


def cell_faces(model) -> np.ndarray:
    """The grid cells' triangles of every piece as particle ids (F, 3) (engine.topology's cell faces)."""
    topo = model.topology
    f = topo.faces[:topo.n_cell_faces]
    return np.ascontiguousarray(topo.vertex_particle[f].astype(np.int64))


def vertex_terms(model, topo) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(ptr, pid, pw): mesh vertex v of topo (engine.topology.MeshTopology, welded or not) is
    sum pw[k] x[pid[k]] over k in ptr[v]:ptr[v + 1], expanded to grid particles (an embedded point is
    its ties' affine weights, a welded vertex its mix of points)."""
    N = model.H * model.W
    V = topo.n_vertices
    if len(topo.mix_vertex):
        mixed = np.zeros(V, bool)
        mixed[topo.mix_vertex] = True
        plain = np.nonzero(~mixed)[0]
        vv = np.concatenate([plain, topo.mix_vertex])
        pt = np.concatenate([np.where(topo.vertex_particle[plain] >= 0, topo.vertex_particle[plain],
                                      N + topo.vertex_embedded[plain]), topo.mix_point])
        ww = np.concatenate([np.ones(len(plain)), topo.mix_weight])
    else:
        vv = np.arange(V)
        pt = np.where(topo.vertex_particle >= 0, topo.vertex_particle, N + topo.vertex_embedded)
        ww = np.ones(V)
    emb = pt >= N
    e = pt[emb] - N
    idx, w = model.emb.idx[e], model.emb.w[e]
    ok = idx >= 0
    v_all = np.concatenate([vv[~emb], np.repeat(vv[emb], ok.sum(axis=1))])
    p_all = np.concatenate([pt[~emb], idx[ok]])
    w_all = np.concatenate([ww[~emb], (ww[emb][:, None] * w)[ok]])
    order = np.argsort(v_all, kind="stable")
    ptr = np.zeros(V + 1, np.int64)
    np.add.at(ptr, v_all + 1, 1)
    return np.cumsum(ptr), np.ascontiguousarray(p_all[order].astype(np.int64)), np.ascontiguousarray(w_all[order])


def band_faces(model, topo, closed: tuple[int, ...]) -> np.ndarray:
    """topo's faces without those with a corner on a bonding point of a seam not closed yet (its band
    meets the other side's while the seam closes: no crossing of the garment, and a push there fights
    the seam)."""
    F = topo.faces
    e = np.where(topo.vertex_particle < 0, topo.vertex_embedded, -1)
    seam = np.where(e >= 0, model.pts.seam[np.maximum(e, 0)], -1)
    bad = (seam >= 0) & ~np.isin(seam, np.asarray(closed, np.int64))
    if len(topo.mix_vertex):
        bad[topo.mix_vertex] = False  # a welded vertex: its seam is closed
    return np.ascontiguousarray(F[~bad[F].any(axis=1)])


class Untangle:
    """The passes over one triangle mesh (module docstring), buffers allocated once.

    faces (F, 3): mesh vertex ids; vertex v = sum pw x[pid] over ptr[v]:ptr[v + 1] (vertex_terms; None:
    vertex v is particle v); inv_mass (N,): particles with 0 never move. untangle(x, iters, d) runs up to
    iters passes on x (N, 3) in place and returns (crossings before, crossings after)."""

    def __init__(self, faces: np.ndarray, inv_mass: np.ndarray, terms: tuple | None = None,
                 skip: tuple | None = None):
        self.faces = np.ascontiguousarray(np.asarray(faces, np.int64).reshape(-1, 3))
        self.inv_mass = np.ascontiguousarray(inv_mass, dtype=np.float64)
        if terms is None:
            n = len(self.inv_mass)
            terms = (np.arange(n + 1, dtype=np.int64), np.arange(n, dtype=np.int64), np.ones(n))
        self.ptr, self.pid, self.pw = terms
        # (ex_ptr, ex_nbr): crossings between these particle pairs are left alone (a vertex id is a particle's)
        self.skip = skip if skip is not None else (np.zeros(1, np.int64), np.zeros(0, np.int64))
        V = len(self.ptr) - 1
        im = np.zeros(V)  # a vertex's inverse mass: its particles', by weight
        np.add.at(im, np.repeat(np.arange(V), np.diff(self.ptr)), np.abs(self.pw) * self.inv_mass[self.pid])
        self.im = im
        self.X = np.zeros((V, 3))
        self.P = np.zeros((V, 3), np.int64)
        self.tb = np.zeros((len(self.faces), 6), np.int64)
        self.edges = np.ascontiguousarray(mesh_edges(self.faces))
        self.opp = edge_opposites(self.edges, self.faces)
        self.hits = np.zeros((max(64, int(HIT_CAP_PER_EDGE * len(self.edges))), 2), np.int64)
        self.disp = np.zeros((V, 3))
        self.passes = 0  # statistics over the run
        self.found = 0  # crossings seen at the start of each call, summed
        self.left = 0  # crossings left at the end of each call, summed

    def detect(self, x: np.ndarray) -> int:
        """Crossing (edge, triangle) pairs at particle positions x into self.hits; returns their number."""
        F, E = self.faces, self.edges
        if not len(F) or not len(E):
            return 0
        gather(x, self.ptr, self.pid, self.pw, self.X)
        if not np.isfinite(self.X).all():
            return 0
        lo, cell, dims, exact_all = quantize(self.X, F, E, self.P, self.tb, CELL_FACTOR)
        start, lst = _bin_triangles(self.P, F, lo, 1.0 / cell, dims)
        n = edge_hits(self.P, F, E, lo, 1.0 / cell, dims, start, lst, self.tb, exact_all, False, _NO_EDGES,
                      self.hits)
        if n > len(self.hits):
            self.hits = np.zeros((2 * n, 2), np.int64)
            n = edge_hits(self.P, F, E, lo, 1.0 / cell, dims, start, lst, self.tb, exact_all, False, _NO_EDGES,
                          self.hits)
        return int(n)

    def untangle(self, x: np.ndarray, iters: int, d: float, mode: str = "icm",
                 stall: int = STALL_PASSES) -> tuple[int, int]:
        """Up to iters passes of step d (m) on x in place, mode "icm" or "depth", ending early after
        `stall` passes without a new lowest count (the count wanders while a contour shrinks: within a
        run the next chunk goes on); (crossings before, after)."""
        n0 = n = best = self.detect(x)
        args = (x, self.inv_mass, self.ptr, self.pid, self.pw)
        since = 0  # passes since the count last fell to a new low
        for _ in range(iters):
            if n == 0 or since >= stall:
                break
            if mode == "depth":
                depth_apply(self.X, self.im, self.edges, self.faces, self.hits, n, float(d), self.disp, *args)
            else:
                icm_apply(self.X, self.im, self.edges, self.opp, self.faces, self.hits, n, float(d), self.disp, *args,
                          *self.skip)
            self.passes += 1
            n = self.detect(x)
            since = 0 if n < best else since + 1
            best = min(best, n)
        self.found += n0
        self.left += n
        return n0, n
