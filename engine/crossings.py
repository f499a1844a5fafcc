"""Cloth self-crossings: mesh edges that pass through a non-adjacent triangle of the same mesh.

The measure GarmentCode's quality gate uses: an edge (segment) counts once if it crosses at least
one triangle that shares no vertex with it. On the welded garment mesh (engine.export) the two
sides of a seam are one surface, so a crossing there is counted once and the two sides are
adjacent (never a crossing).

What counts (exact, deterministic):
- Positions are rounded to QUANTUM_M (1 um) and every predicate is an exact integer determinant
  (orient3d), so the answer does not depend on rounding inside the test. Inputs whose five
  points span more than 2^20 quanta (~1 m) on an axis, where int64 could overflow, fall back to
  the same predicates in float64 (only a broken mesh has such edges).
- A crossing is transversal: the segment's end points lie on opposite sides of the triangle's
  plane and its line passes through the triangle. Zero determinants (an end point on the plane, the
  line through an edge or a vertex of the triangle) are decided by a symbolic perturbation that
  depends only on vertex numbers: an end point on the plane counts as lying on the positive side
  of the triangle taken in ascending vertex order; the line through an edge (u, v) counts as
  passing on the positive side of (min(u, v), max(u, v)). So a path of edges through a surface is
  seen once, not twice or never: a segment through the common edge of two triangles crosses
  exactly one of them, and of two edges meeting at a vertex that lies on a triangle exactly one
  crosses it.
- Hence: touching, grazing and coplanar overlap are not crossings (a coplanar segment has both
  end points "on the positive side"); a degenerate (zero-area) triangle or a zero-length edge never
  crosses; an edge that shares a vertex with the triangle is never tested.

Broad phase: a uniform grid over the triangles' bounding boxes (cell ~ twice the mean edge
length, at most ~4 cells per triangle), triangles counting-sorted by cell (CSR); each edge visits
the cells its bounding box overlaps, each candidate triangle once (a stamp per triangle). Cost
O(E + F) for a mesh without large overlaps of many layers.
"""

from __future__ import annotations

import numpy as np
from numba import njit

QUANTUM_M = 1e-6  # positions are rounded to this before the exact predicates
_EXACT_SPAN = 1 << 20  # |coordinate difference| bound in quanta for exact int64 determinants


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of a triangle list, each as (low, high) vertex id."""
    F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    lo, hi = e.min(axis=1), e.max(axis=1)
    keep = lo != hi
    lo, hi = lo[keep], hi[keep]
    if not len(lo):
        return np.zeros((0, 2), np.int64)
    n = int(hi.max()) + 1
    key = np.unique(lo * n + hi)  # sorted by (low, high)
    return np.stack([key // n, key % n], axis=1)


@njit(cache=True, nogil=True, inline="always")
def _orient_i(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """Sign of det[b - a, c - a, d - a] in exact int64 arithmetic (differences <= 2^20)."""
    ux, uy, uz = bx - ax, by - ay, bz - az
    vx, vy, vz = cx - ax, cy - ay, cz - az
    wx, wy, wz = dx - ax, dy - ay, dz - az
    d = ux * (vy * wz - vz * wy) - uy * (vx * wz - vz * wx) + uz * (vx * wy - vy * wx)
    return (d > 0) - (d < 0)


@njit(cache=True, nogil=True, inline="always")
def _orient_f(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):
    """The same sign in float64 (fallback for spans beyond exact int64)."""
    ux, uy, uz = float(bx - ax), float(by - ay), float(bz - az)
    vx, vy, vz = float(cx - ax), float(cy - ay), float(cz - az)
    wx, wy, wz = float(dx - ax), float(dy - ay), float(dz - az)
    d = ux * (vy * wz - vz * wy) - uy * (vx * wz - vz * wx) + uz * (vx * wy - vy * wx)
    return (d > 0.0) - (d < 0.0)


@njit(cache=True, nogil=True)
def _orient(P, a, b, c, d, exact):
    if exact:
        return _orient_i(P[a, 0], P[a, 1], P[a, 2], P[b, 0], P[b, 1], P[b, 2], P[c, 0], P[c, 1], P[c, 2],
                         P[d, 0], P[d, 1], P[d, 2])
    return _orient_f(P[a, 0], P[a, 1], P[a, 2], P[b, 0], P[b, 1], P[b, 2], P[c, 0], P[c, 1], P[c, 2],
                     P[d, 0], P[d, 1], P[d, 2])


@njit(cache=True, nogil=True)
def _side_of_plane(P, a, b, c, p, exact):
    """Side of p w.r.t. triangle (a, b, c) taken in ascending vertex order; on the plane: +1."""
    # sort a < b < c (an even permutation keeps the sign, so sort and track parity)
    s = _orient(P, a, b, c, p, exact)
    flip = False
    if a > b:
        a, b = b, a
        flip = not flip
    if b > c:
        b, c = c, b
        flip = not flip
    if a > b:
        a, b = b, a
        flip = not flip
    if s == 0:
        return 1
    return -s if flip else s


@njit(cache=True, nogil=True)
def _line_edge_side(P, p, q, u, v, exact):
    """Side of segment line p -> q (p < q) w.r.t. triangle edge u -> v: sign of orient3d(p, q, u, v);
    zero perturbed to the sign (min, max) order would get, +1."""
    s = _orient(P, p, q, u, v, exact)
    if s != 0:
        return s
    return 1 if u < v else -1


@njit(cache=True, nogil=True)
def segment_crosses_triangle(P, p, q, a, b, c, exact):
    """True if segment (p, q) crosses triangle (a, b, c) (vertex ids into integer positions P),
    under the module docstring's rules. The caller excludes shared vertices."""
    if p > q:
        p, q = q, p
    sp = _side_of_plane(P, a, b, c, p, exact)
    sq = _side_of_plane(P, a, b, c, q, exact)
    if sp == sq:
        return False
    s1 = _line_edge_side(P, p, q, a, b, exact)
    s2 = _line_edge_side(P, p, q, b, c, exact)
    if s1 != s2:
        return False
    s3 = _line_edge_side(P, p, q, c, a, exact)
    return s1 == s3


@njit(cache=True, nogil=True)
def edge_hits(P, faces, edges, lo, inv_cell, dims, tri_start, tri_list, tb, exact_all, first_only, first_hit, out):
    """The mesh's crossing (edge, triangle) pairs by the broad phase's grid (_bin_triangles); tb (F, 6):
    the triangles' boxes (min, max). first_only (the metric): each edge's first crossed triangle in
    first_hit[e] (-1: none), returns how many edges cross; else (engine.untangle) every pair into out
    (cap, 2), returns how many pairs (more than cap: only cap stored)."""
    nf = faces.shape[0]
    stamp = np.full(nf, -1, np.int64)
    ny, nz = dims[1], dims[2]
    cap = out.shape[0]
    count = 0
    c0 = np.empty(3, np.int64)
    c1 = np.empty(3, np.int64)
    smn = np.empty(3, np.int64)
    smx = np.empty(3, np.int64)
    for e in range(edges.shape[0]):
        p, q = edges[e, 0], edges[e, 1]
        for k in range(3):
            smn[k], smx[k] = min(P[p, k], P[q, k]), max(P[p, k], P[q, k])
            c0[k] = max(0, min(dims[k] - 1, int((smn[k] - lo[k]) * inv_cell)))
            c1[k] = max(0, min(dims[k] - 1, int((smx[k] - lo[k]) * inv_cell)))
        hit = -1
        for ix in range(c0[0], c1[0] + 1):
            for iy in range(c0[1], c1[1] + 1):
                for iz in range(c0[2], c1[2] + 1):
                    cell = (ix * ny + iy) * nz + iz
                    for s in range(tri_start[cell], tri_start[cell + 1]):
                        t = tri_list[s]
                        if stamp[t] == e:
                            continue
                        stamp[t] = e
                        if (smx[0] < tb[t, 0] or tb[t, 3] < smn[0] or smx[1] < tb[t, 1] or tb[t, 4] < smn[1]
                                or smx[2] < tb[t, 2] or tb[t, 5] < smn[2]):
                            continue  # the boxes do not overlap
                        a, b, c = faces[t, 0], faces[t, 1], faces[t, 2]
                        if a == p or a == q or b == p or b == q or c == p or c == q:
                            continue
                        span = 0
                        for k in range(3):
                            span = max(span, max(smx[k], tb[t, 3 + k]) - min(smn[k], tb[t, k]))
                        if segment_crosses_triangle(P, p, q, a, b, c, exact_all or span <= _EXACT_SPAN):
                            if first_only:
                                hit = t
                                break
                            if count < cap:
                                out[count, 0] = e
                                out[count, 1] = t
                            count += 1
                    if hit >= 0:
                        break
                if hit >= 0:
                    break
            if hit >= 0:
                break
        if first_only:
            first_hit[e] = hit
            if hit >= 0:
                count += 1
    return count


@njit(cache=True, nogil=True)
def _bin_triangles(P, faces, lo, inv_cell, dims):
    """CSR of the grid cells each triangle's bounding box overlaps."""
    nf = faces.shape[0]
    ny, nz = dims[1], dims[2]
    ncell = dims[0] * dims[1] * dims[2]
    cnt = np.zeros(ncell + 1, np.int64)
    rng = np.empty((nf, 6), np.int64)
    for t in range(nf):
        for k in range(3):
            a, b, c = P[faces[t, 0], k], P[faces[t, 1], k], P[faces[t, 2], k]
            mn, mx = min(a, min(b, c)), max(a, max(b, c))
            rng[t, k] = max(0, min(dims[k] - 1, int((mn - lo[k]) * inv_cell)))
            rng[t, 3 + k] = max(0, min(dims[k] - 1, int((mx - lo[k]) * inv_cell)))
        for ix in range(rng[t, 0], rng[t, 3] + 1):
            for iy in range(rng[t, 1], rng[t, 4] + 1):
                for iz in range(rng[t, 2], rng[t, 5] + 1):
                    cnt[(ix * ny + iy) * nz + iz + 1] += 1
    for i in range(ncell):
        cnt[i + 1] += cnt[i]
    fill = cnt[:-1].copy()
    lst = np.empty(cnt[ncell], np.int64)
    for t in range(nf):
        for ix in range(rng[t, 0], rng[t, 3] + 1):
            for iy in range(rng[t, 1], rng[t, 4] + 1):
                for iz in range(rng[t, 2], rng[t, 5] + 1):
                    cell = (ix * ny + iy) * nz + iz
                    lst[fill[cell]] = t
                    fill[cell] += 1
    return cnt, lst


def crossing_edges(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(edges (E, 2), first crossed triangle per edge (E,), -1 where none) of a triangle mesh."""
    V = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    F = np.ascontiguousarray(np.asarray(faces, dtype=np.int64).reshape(-1, 3))
    edges = np.ascontiguousarray(mesh_edges(F))
    hit = np.full(len(edges), -1, np.int64)
    if not len(edges) or not len(F):
        return edges, hit
    if not np.isfinite(V).all():
        raise ValueError("self-crossings: mesh has non-finite vertex positions")
    P = np.rint(V / QUANTUM_M).astype(np.int64)
    lo = P.min(axis=0)
    ext = np.maximum(P.max(axis=0) - lo, 1)
    elen = np.abs(P[edges[:, 0]] - P[edges[:, 1]]).max(axis=1)
    cell = max(2.0 * float(elen.mean()), 1.0)
    cell = max(cell, float(np.prod(ext.astype(np.float64)) / (4.0 * len(F))) ** (1.0 / 3.0))  # <= ~4 F cells
    dims = (ext // cell).astype(np.int64) + 1
    inv = 1.0 / cell
    tri_start, tri_list = _bin_triangles(P, F, lo, inv, dims)
    tb = np.ascontiguousarray(np.concatenate([np.min(P[F], axis=1), np.max(P[F], axis=1)], axis=1))
    tri_ext = (tb[:, 3:] - tb[:, :3]).max()
    exact_all = bool(int(elen.max()) + int(tri_ext) <= _EXACT_SPAN)
    edge_hits(P, F, edges, lo, inv, dims, tri_start, tri_list, tb, exact_all, True, hit, np.zeros((0, 2), np.int64))
    return edges, hit


def self_crossings(vertices: np.ndarray, faces: np.ndarray) -> int:
    """Number of mesh edges that cross a triangle sharing no vertex with them (module docstring)."""
    _, hit = crossing_edges(vertices, faces)
    return int((hit >= 0).sum())
